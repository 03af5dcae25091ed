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
``plane_angular_velocities [B,L,3]``; with ``moving_spheres=True`` the optional ``sphere_velocities [B,S,3]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from rmp_torch.leaves import CollisionDamper, ImpedanceAttractor, JointDamping, JointLimit, OrientationAttractor
from rmp_torch.maps import (
    DistanceToPlanes,
    DistanceToSpheres,
    ForwardKinematics,
    JointSpace,
    LinkOrientation,
    LinkPoints,
    SelfDistances,
    self_collision_pairs,
)
from rmp_torch.metric import COLLISION_SCALE_KEY, METRIC_POSITION_KEY, METRIC_ROTATION_KEY
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.tree import RMPTree
from rmp_torch.tree_config import RMPVICESTreeConfig


def build_rmp_vices_tree(robot: SerialRobot, config: RMPVICESTreeConfig | Mapping[str, Any] | None = None, **options: Any) -> RMPTree:
    """Build the RMP-VICES tree for ``robot`` as ``config`` says (default: the paper's tree).

    Args:
        robot: the arm (its kinematics, limits and control points).
        config: a :class:`rmp_torch.tree_config.RMPVICESTreeConfig`, or an option dict for its ``from_dict``.
        options: option-dict entries (``spheres=False``, ``joint_limit={"nu_b": 6000.0}``, ...) applied over a dict
            ``config`` (with a typed ``config``, use :meth:`RMPVICESTreeConfig.replace` instead).

    ``spheres=planes=joint_limits=False`` leaves the two attractors: the tree then reduces to VICES in task space
    (docs/maths.md §4).  ``learned_metric`` makes the attractors read their metrics from the optional context keys
    ``metric_position`` / ``metric_rotation`` and the collision dampers a scale from ``collision_metric_scale``
    (docs/maths.md §7); absent keys leave the paper's metrics.

    ``hand_geoms`` names robot geoms (e.g. ``["hand_geom"]``) whose control points the plane dampers do not guard from
    the planes the env flags in the optional context key ``plane_hand_contact [B, L]`` (the door panel, whose hand
    contacts the door env does not count as collisions).  The paper's tree models the door as a half-space that brakes
    every control point, the hand too, so the hand cannot take the grip.  ``contact_plane_collision`` gives the flagged
    planes a damper of their own (``contact_plane_damper``); the other planes (the table) keep ``plane_damper``.
    ``moving_planes`` makes the plane distances time-varying (:class:`DistanceToPlanes` ``moving``), read from the
    optional context keys ``plane_velocities`` / ``plane_angular_velocities``; ``moving_spheres`` likewise the sphere
    distances (:class:`DistanceToSpheres` ``moving``), read from the optional context key ``sphere_velocities``.
    """
    if isinstance(config, RMPVICESTreeConfig):
        if options:
            raise TypeError(f"build_rmp_vices_tree: options {sorted(options)} beside a typed config; use config.replace(...)")
    else:
        config = RMPVICESTreeConfig.from_dict({**dict(config or {}), **options})
    metric_keys = (METRIC_POSITION_KEY, METRIC_ROTATION_KEY, COLLISION_SCALE_KEY) if config.learned_metric else (None, None, None)
    tree = RMPTree(robot.dof, **config.resolve.kwargs())
    fk = tree.add_map("fk", ForwardKinematics(robot))
    ee = fk.add_map("ee_position", LinkPoints.on_frames(robot, [robot.ee_site], torch.zeros(1, 3)))
    ee.add_leaf("ee_attractor", ImpedanceAttractor(metric_key=metric_keys[0]))
    rot = fk.add_map("ee_rotation", LinkOrientation.of_frame(robot, robot.ee_site))
    rot.add_leaf("ee_orientation", OrientationAttractor(metric_key=metric_keys[1]))
    if config.spheres or config.planes:
        cp = robot.control_points
        points = fk.add_map(
            "control_points",
            LinkPoints(torch.as_tensor(cp.link_index), torch.as_tensor(cp.local_centers), torch.as_tensor(cp.radii)),
        )
        if config.spheres:
            sphere = CollisionDamper(**config.sphere_damper.kwargs(), scale_key=metric_keys[2])
            points.add_map("sphere_distances", DistanceToSpheres(moving=config.moving_spheres)).add_leaf("sphere_damper", sphere)
        if config.planes:
            contact_points = _hand_points(cp.geom_names, config.hand_geoms) if config.hand_geoms else None
            contact = config.contact_plane_damper
            select = "all" if contact is None else "ordinary"
            planes_map = DistanceToPlanes(contact_points=contact_points, select=select, moving=config.moving_planes)
            plane = CollisionDamper(**config.collision.kwargs(), scale_key=metric_keys[2])
            points.add_map("plane_distances", planes_map).add_leaf("plane_damper", plane)
            if contact is not None:
                contact_map = DistanceToPlanes(contact_points=contact_points, select="contact", moving=config.moving_planes)
                contact_damper = CollisionDamper(**contact.kwargs(), scale_key=metric_keys[2])
                points.add_map("contact_plane_distances", contact_map).add_leaf("contact_plane_damper", contact_damper)
    if config.self_collision:
        pairs = _self_collision_pairs(robot)
        points = next((node for node in fk.children_nodes if node.name == "control_points"), None)
        if points is None:  # no obstacle dampers: the control points are for the self-collision leaf alone
            cp = robot.control_points
            points = fk.add_map(
                "control_points",
                LinkPoints(torch.as_tensor(cp.link_index), torch.as_tensor(cp.local_centers), torch.as_tensor(cp.radii)),
            )
        damper = CollisionDamper(**config.collision.kwargs(), scale_key=metric_keys[2])
        points.add_map("self_distances", SelfDistances(pairs)).add_leaf("self_damper", damper)
    if config.joint_limits or config.joint_damping:
        joints = tree.add_map("joints", JointSpace())
        if config.joint_limits:
            lower, upper, limited = (torch.as_tensor(v) for v in (robot.joint_lower, robot.joint_upper, robot.limited))
            joints.add_leaf("joint_limits", JointLimit(lower, upper, limited, **config.joint_limit.kwargs()))
        if config.joint_damping:
            joints.add_leaf("joint_damping", JointDamping(**config.damping.kwargs()))
    return tree


def _self_collision_pairs(robot: SerialRobot) -> torch.Tensor:
    """The guarded control-point pairs (:func:`rmp_torch.maps.self_collision_pairs`) with the robot's home posture as
    the reference pose (world centres from MuJoCo's own forward kinematics)."""
    import mujoco
    import numpy as np

    model = robot.model
    data = mujoco.MjData(model)
    data.qpos[: robot.dof] = robot.home
    mujoco.mj_kinematics(model, data)
    cp = robot.control_points
    bodies = [model.body(name).id for name in robot.link_names]
    world = np.stack(
        [data.xpos[bodies[k]] + data.xmat[bodies[k]].reshape(3, 3) @ c for k, c in zip(cp.link_index, cp.local_centers, strict=True)]
    )
    return self_collision_pairs(torch.as_tensor(cp.link_index), torch.as_tensor(cp.radii), torch.as_tensor(world))


def _hand_points(geom_names: Sequence[str], hand_geoms: Sequence[str]) -> torch.Tensor:
    """``[P]`` bool: the control points covering one of ``hand_geoms`` (each name must cover some point)."""
    if isinstance(hand_geoms, str):
        hand_geoms = [hand_geoms]
    hand = set(hand_geoms)
    unknown = sorted(hand - set(geom_names))
    if unknown:
        raise ValueError(f"hand_geoms: no control point covers {unknown}; geoms with control points: {sorted(set(geom_names))}")
    return torch.tensor([name in hand for name in geom_names], dtype=torch.bool)
