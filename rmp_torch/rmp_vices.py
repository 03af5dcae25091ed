"""The RMP-VICES tree of the paper (Fig. 2) for a serial robot.

Root (configuration space) →
  * ``fk`` (all link frames, one pytorch-kinematics pass) →
      * ``ee_position`` (R³) with ``ee_attractor`` (paper eq. 3, metric I),
      * ``ee_rotation`` (SO(3)) with ``ee_orientation`` (paper eq. 4–5, metric I),
      * ``control_points`` (spheres covering the collision capsules) →
          ``sphere_distances`` with ``sphere_damper`` and ``plane_distances`` with
          ``plane_damper`` (paper eq. 6);
  * ``joints`` (identity) with ``joint_limits`` (Cheng et al.) and optionally ``joint_damping``.

Context keys: ``goal_position [B,3]``, ``goal_rotation [B,3,3]``, ``stiffness_position [B,3]``,
``stiffness_rotation [B,3]``, ``sphere_centers [B,S,3]``, ``sphere_radii [B,S]``,
``sphere_mask [B,S]``, ``plane_points [B,L,3]``, ``plane_normals [B,L,3]``, ``plane_mask [B,L]``,
optional ``base_position [B,3]``, ``base_rotation [B,3,3]``; with ``learned_metric=True`` also the
optional ``metric_position [B,3,3]``, ``metric_rotation [B,3,3]`` (attractor metrics) and
``collision_metric_scale [B]`` (:mod:`rmp_torch.metric`); with ``hand_geoms`` the optional
``plane_hand_contact [B,L]``; with ``moving_planes=True`` the optional ``plane_velocities [B,L,3]`` and
``plane_angular_velocities [B,L,3]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from rmp_torch.leaves import CollisionDamper, ImpedanceAttractor, JointDamping, JointLimit, OrientationAttractor
from rmp_torch.maps import DistanceToPlanes, DistanceToSpheres, ForwardKinematics, JointSpace, LinkOrientation, LinkPoints
from rmp_torch.metric import COLLISION_SCALE_KEY, METRIC_POSITION_KEY, METRIC_ROTATION_KEY
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.tree import RMPTree


def build_rmp_vices_tree(
    robot: SerialRobot,
    spheres: bool = True,
    planes: bool = True,
    joint_limits: bool = True,
    joint_damping: bool = False,
    collision: dict[str, Any] | None = None,
    sphere_collision: dict[str, Any] | None = None,
    joint_limit: dict[str, Any] | None = None,
    damping: dict[str, Any] | None = None,
    learned_metric: bool = False,
    hand_geoms: Sequence[str] = (),
    contact_plane_collision: dict[str, Any] | None = None,
    moving_planes: bool = False,
    **tree_kwargs: Any,
) -> RMPTree:
    """Build the RMP-VICES tree for ``robot``.

    ``spheres=planes=joint_limits=False`` leaves the two attractors: the tree then reduces to
    VICES in task space (docs/maths.md §4).  ``collision``, ``joint_limit`` and ``damping`` are keyword
    arguments for :class:`CollisionDamper`, :class:`JointLimit` and :class:`JointDamping`;
    ``sphere_collision`` overrides ``collision`` for the sphere dampers only (e.g. a repulsion that the
    planes, among them the door panel the hand must approach, should not have);
    ``tree_kwargs`` go to :class:`RMPTree` (resolve settings).  ``learned_metric=True`` makes the
    attractors read their metrics from the optional context keys ``metric_position`` /
    ``metric_rotation`` and the collision dampers a scale from ``collision_metric_scale``
    (docs/maths.md §7); absent keys leave the paper's metrics.

    ``hand_geoms`` names robot geoms (e.g. ``["hand_geom"]``) whose control points the plane dampers do not
    guard from the planes the env flags in the optional context key ``plane_hand_contact [B, L]`` (the door
    panel, whose hand contacts the door env does not count as collisions).  The paper's tree models the
    door as a half-space that brakes every control point, the hand too, so the hand cannot take the grip;
    with ``hand_geoms`` the door plane guards the rest of the arm only (RESULTS.md, "The hand at the door").
    Default ``()``: every control point is guarded from every plane (the paper).
    ``contact_plane_collision`` (default ``None``: one damper for all planes) gives the flagged planes a damper of
    their own, ``collision`` updated with these options (e.g. ``{"cutoff": 0.1}``), in the leaf
    ``contact_plane_damper``; the other planes (the table) keep ``collision``'s ``plane_damper``.
    ``moving_planes=True`` makes the plane distances time-varying (:class:`DistanceToPlanes` ``moving``): the
    dampers then see the rate at which a moving plane (the opening door panel) closes in on a control point,
    read from the optional context keys ``plane_velocities`` / ``plane_angular_velocities``.  Default ``False``:
    the paper's static planes, which see only the arm's own motion.
    """
    metric_keys = (METRIC_POSITION_KEY, METRIC_ROTATION_KEY, COLLISION_SCALE_KEY) if learned_metric else (None, None, None)
    collision = {"scale_key": metric_keys[2], **(collision or {})}
    tree = RMPTree(robot.dof, **tree_kwargs)
    fk = tree.add_map("fk", ForwardKinematics(robot))
    ee = fk.add_map("ee_position", LinkPoints.on_frames(robot, [robot.ee_site], torch.zeros(1, 3)))
    ee.add_leaf("ee_attractor", ImpedanceAttractor(metric_key=metric_keys[0]))
    rot = fk.add_map("ee_rotation", LinkOrientation.of_frame(robot, robot.ee_site))
    rot.add_leaf("ee_orientation", OrientationAttractor(metric_key=metric_keys[1]))
    if spheres or planes:
        cp = robot.control_points
        points = fk.add_map(
            "control_points",
            LinkPoints(torch.as_tensor(cp.link_index), torch.as_tensor(cp.local_centers), torch.as_tensor(cp.radii)),
        )
        if spheres:
            sphere = CollisionDamper(**{**collision, **(sphere_collision or {})})
            points.add_map("sphere_distances", DistanceToSpheres()).add_leaf("sphere_damper", sphere)
        if planes:
            contact_points = _hand_points(cp.geom_names, hand_geoms) if hand_geoms else None
            split = contact_plane_collision is not None
            planes_map = DistanceToPlanes(contact_points=contact_points, select="ordinary" if split else "all", moving=moving_planes)
            points.add_map("plane_distances", planes_map).add_leaf("plane_damper", CollisionDamper(**collision))
            if split:
                contact_map = DistanceToPlanes(contact_points=contact_points, select="contact", moving=moving_planes)
                contact_damper = CollisionDamper(**{**collision, **contact_plane_collision})
                points.add_map("contact_plane_distances", contact_map).add_leaf("contact_plane_damper", contact_damper)
    if joint_limits or joint_damping:
        joints = tree.add_map("joints", JointSpace())
        if joint_limits:
            joints.add_leaf(
                "joint_limits",
                JointLimit(
                    torch.as_tensor(robot.joint_lower),
                    torch.as_tensor(robot.joint_upper),
                    torch.as_tensor(robot.limited),
                    **(joint_limit or {}),
                ),
            )
        if joint_damping:
            joints.add_leaf("joint_damping", JointDamping(**(damping or {})))
    return tree


def _hand_points(geom_names: Sequence[str], hand_geoms: Sequence[str]) -> torch.Tensor:
    """``[P]`` bool: the control points covering one of ``hand_geoms`` (each name must cover some point)."""
    if isinstance(hand_geoms, str):
        hand_geoms = [hand_geoms]
    hand = set(hand_geoms)
    unknown = sorted(hand - set(geom_names))
    if unknown:
        raise ValueError(f"hand_geoms: no control point covers {unknown}; geoms with control points: {sorted(set(geom_names))}")
    return torch.tensor([name in hand for name in geom_names], dtype=torch.bool)
