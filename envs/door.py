"""Door opening with the Jaco 2 (paper §IV-A-2, VICES door task): the pure MuJoCo / numpy parts.

The scene, its RMP planes, the reward, the observation vector and the evaluation obstacles. The
batched TorchRL base env (``envs/base.py``) owns the ``MjData`` and the episode logic and calls
these functions; nothing here needs torch.

Layout (world frame, metres; the work cell of :mod:`envs.workcell`: the robot base at
:data:`envs.workcell.BASE_POS` = ``(0, 0, 0.80)``, unrotated, on a pedestal; the floor is the plane
``z = 0``)::

      +y                         |  door, closed: front face in the plane x = 0.65, y in [0.10, 0.50]
       ^                         |
       |                         o  hinge: vertical axis through (0.65, 0.10), post just below it
  base o----> +x
       table top z = 0.75, x in [0.15, 0.95], y in [-0.60, 0.60]

* The table top is 5 cm below the base; its front edge 15 cm in front of the base axis.
* The door is a 0.40 (wide) × 0.30 (high) × 0.02 m panel (2 kg), 1 cm above the table, hinged about
  a vertical axis through its front (robot-side) hinge edge. It **opens towards the robot**
  (positive hinge angle turns the free edge towards ``-x``), as a pull door: the paper places the
  obstacles "at a distance in front of the door to ensure that it can still swing open", and its
  RMP tree keeps the arm off the panel's front face, which only makes sense if the panel swings
  into the arm's workspace. The panel is low (a cabinet door) so that the forearm clears its top
  edge while the hand pulls: with a 0.50 m panel the scripted pull of the tests jams the forearm on
  the top edge at ≈ 0.66 rad, short of the 1.04 rad success angle.
* The hinge sits 10 cm to the side (+y) of the base axis. The RMP tree sees the panel as an
  infinite half-space, and the base's signed distance to it is ``0.65 cos θ + 0.10 sin θ``: positive
  (≥ 0.10 m) over the whole range. A hinge at ``y = -0.20`` (the door centred on the arm) would put
  the base behind the panel's plane from θ ≈ 1.27 rad on.
* The handle is a T: a horizontal stem sticking 16 cm out of the panel towards the robot, 32 cm
  from the hinge and 15 cm above the base, and a horizontal grip bar (20 cm, parallel to the panel)
  at its tip; both 1.2 cm in radius. The Jaco hand (a capsule of radius 4.5 cm pointing down at
  the home posture) hooks it by dropping into the 14.8 cm gap between grip and panel and pulling,
  or pushes the stem sideways towards the hinge.
* Hinge ``door_hinge``: range ``0 … π/2`` rad, damping 10 N·m·s/rad (VICES, docs/modelling.md, Tasks),
  friction loss 1 N·m (so the door stays where it is left), armature 0.01 kg·m², no spring: the
  closed door rests on its lower limit.
* The obstacle slots (the work cell's mocap spheres; two of 5 cm in the paper's scene), parked at ``z = -10`` when unused.

:func:`build_door_spec` builds the whole scene; :func:`add_door_task` adds only the pedestal, table
and door to a spec that already holds the robot (base at :data:`envs.workcell.BASE_POS`), floor and
obstacle slots, as the base env's ``_build_task_scene`` hook needs. The work-cell pieces shared with
:mod:`envs.block` (pedestal, table, obstacle slots, rejection sampler, geometry) are :mod:`envs.workcell`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs.scene_spec import SceneSpec
from envs.workcell import (
    BASE_Z,
    N_OBSTACLE_SLOTS,
    OBSTACLE_CLEARANCE,
    OBSTACLE_RADIUS,
    TABLE_EXTENT,
    TABLE_TOP_Z,
    add_table,
    box_distance,
    rejection_sample,
    segment_distance,
    task_scene_spec,
    workcell_obstacle_ok,
)
from envs.workcell import HAND_GEOMS as HAND_GEOMS  # the door's allowed pairs are HAND_GEOMS × DOOR_TASK_GEOMS
from rmp_torch.robots.serial_robot import SerialRobot

# ---- door geometry (world frame; see the module docstring) --------------------------------------

#: Hinge axis position (x, y), m; the axis is vertical and lies in the panel's front face.
HINGE_XY = (0.65, 0.10)
#: Panel width (along +y from the hinge when closed), thickness (behind the front face), height, m.
PANEL_WIDTH, PANEL_THICKNESS, PANEL_HEIGHT = 0.40, 0.02, 0.30
#: Panel bottom, m: 1 cm above the table so the swinging door never rubs on it.
PANEL_BOTTOM_Z = TABLE_TOP_Z + 0.01
#: Handle: stem offset along the panel from the hinge, stem length, grip half-length, bar radius (m), height (m, world).
HANDLE_OFFSET, HANDLE_STEM_LENGTH, HANDLE_GRIP_HALF, HANDLE_RADIUS = 0.32, 0.16, 0.10, 0.012
HANDLE_Z = BASE_Z + 0.15
#: Hinge joint range (rad), damping (N·m·s/rad), friction loss (N·m), armature (kg·m²).
HINGE_RANGE = (0.0, np.pi / 2)
HINGE_DAMPING, HINGE_FRICTIONLOSS, HINGE_ARMATURE = 10.0, 1.0, 0.01
#: Door panel mass, kg (the handle adds 0.2 kg).
PANEL_MASS = 2.0
#: Hinge post (door frame) centre (x, y) and radius, m: 3 cm to the -y side of the hinge axis,
#: where no part of the panel goes for any angle in the range.
POST_XY, POST_RADIUS = (HINGE_XY[0] + 0.01, HINGE_XY[1] - 0.03), 0.015

#: Geoms that the hand may touch without it being a collision (the task object).
DOOR_TASK_GEOMS = frozenset({"door_panel", "door_handle", "door_handle_grip"})


# ---- scene --------------------------------------------------------------------------------------


def add_door_task(spec: mujoco.MjSpec) -> None:
    """Add the pedestal, table and door to ``spec`` (which holds the robot with its base at :data:`envs.workcell.BASE_POS`).

    Names: joint ``door_hinge``; geoms ``door_panel``, ``door_handle`` (stem), ``door_handle_grip``,
    ``door_frame`` (the fixed post beside the hinge), ``pedestal``, ``table``; sites ``handle_site``
    (grip centre) and ``panel_site`` (on the hinge line, in the front face, at handle height).
    """
    add_table(spec)
    hx, hy = HINGE_XY
    top_z = PANEL_BOTTOM_Z + PANEL_HEIGHT
    spec.worldbody.add_geom(
        name="door_frame",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[POST_RADIUS, 0.5 * (top_z - TABLE_TOP_Z), 0],
        pos=[POST_XY[0], POST_XY[1], 0.5 * (top_z + TABLE_TOP_Z)],
        rgba=[0.3, 0.2, 0.1, 1],
    )
    # door frame: origin on the hinge axis at z = 0, x along the panel normal (away from the robot), y along the panel
    door = spec.worldbody.add_body(name="door", pos=[hx, hy, 0.0])
    door.add_joint(
        name="door_hinge",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 0, 1],
        range=list(HINGE_RANGE),
        damping=HINGE_DAMPING,
        frictionloss=HINGE_FRICTIONLOSS,
        armature=HINGE_ARMATURE,
    )
    door.add_geom(
        name="door_panel",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.5 * PANEL_THICKNESS, 0.5 * PANEL_WIDTH, 0.5 * PANEL_HEIGHT],
        pos=[0.5 * PANEL_THICKNESS, 0.5 * PANEL_WIDTH, PANEL_BOTTOM_Z + 0.5 * PANEL_HEIGHT],
        mass=PANEL_MASS,
        rgba=[0.55, 0.35, 0.2, 1],
    )
    grip_x = -HANDLE_STEM_LENGTH
    door.add_geom(
        name="door_handle",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0.0, HANDLE_OFFSET, HANDLE_Z, grip_x, HANDLE_OFFSET, HANDLE_Z],
        size=[HANDLE_RADIUS, 0, 0],
        mass=0.1,
        rgba=[0.8, 0.8, 0.1, 1],
    )
    door.add_geom(
        name="door_handle_grip",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[grip_x, HANDLE_OFFSET - HANDLE_GRIP_HALF, HANDLE_Z, grip_x, HANDLE_OFFSET + HANDLE_GRIP_HALF, HANDLE_Z],
        size=[HANDLE_RADIUS, 0, 0],
        mass=0.1,
        rgba=[0.8, 0.8, 0.1, 1],
    )
    door.add_site(name="handle_site", pos=[grip_x, HANDLE_OFFSET, HANDLE_Z], size=[0.01, 0, 0])
    door.add_site(name="panel_site", pos=[0.0, 0.0, HANDLE_Z], size=[0.01, 0, 0])


def build_door_spec(robot: SerialRobot | None = None, scene_spec: SceneSpec | None = None) -> mujoco.MjSpec:
    """The door-opening scene: the arm (base at :data:`envs.workcell.BASE_POS`), floor, pedestal, table, door, the obstacle
    slots of ``scene_spec`` (default :data:`envs.scene_spec.PAPER_SCENE`: 2 spheres of 5 cm).

    Names as in :func:`add_door_task`, plus geom ``floor`` and the mocap bodies
    :data:`envs.workcell.OBSTACLE_BODIES` (geoms :data:`envs.workcell.OBSTACLE_GEOMS`). The robot comes
    first, so its ``qpos``/``qvel`` are ``[0:7]`` and the hinge's is ``[7]``. Time step 2 ms (VICES).
    Compile with ``spec.compile()``.
    """
    return task_scene_spec(robot, add_door_task, scene_spec)


def door_planes_from_angle(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The RMP tree's two half-spaces for the door task (table top, door front face), world frame:
    ``angle [N]`` (hinge, rad) → ``points [N, 2, 3]`` (m) and unit ``normals [N, 2, 3]``.

    Row 0 is the table top (a point on the top surface, normal ``+z``); row 1 is the door panel's
    front face: a point on the hinge line (which lies in the front face), normal
    ``R_z(θ) · (−1, 0, 0) = (−cos θ, −sin θ, 0)``, pointing into free space towards the robot.
    """
    angle = np.asarray(angle, dtype=np.float64).reshape(-1)
    n = len(angle)
    points = np.empty((n, 2, 3))
    points[:, 0] = [0.5 * (TABLE_EXTENT[0] + TABLE_EXTENT[1]), 0.0, TABLE_TOP_Z]
    points[:, 1] = [HINGE_XY[0], HINGE_XY[1], HANDLE_Z]
    normals = np.zeros((n, 2, 3))
    normals[:, 0, 2] = 1.0
    normals[:, 1, 0] = -np.cos(angle)
    normals[:, 1, 1] = -np.sin(angle)
    return points, normals


# ---- reward and observation ---------------------------------------------------------------------


@dataclass(frozen=True)
class DoorReward:
    """Door reward terms (VICES door task, docs/modelling.md, Tasks), per control tick.

    ``r = reach · (1 − tanh(reach_scale · d)) + progress · clip(θ / θ_open, 0, 1) − speed · |θ̇|
    + success · [θ ≥ θ_open and |θ̇| < still_speed]``

    ``d`` is the end effector's distance to the reach target (:func:`reach_target`): the grip's centre (VICES), or
    with ``reach_depth > 0`` a point that far behind it, between the grip and the panel, where a pull catches the
    grip (the default target is blind to the grip's side, and policies parked in front of it never learn the pull:
    RESULTS.md, "The parked hands").

    Attributes:
        reach: handle-approach weight (0.5).
        reach_scale: 1/m inside the tanh (3).
        progress: weight of the opening progress, the fraction of the target angle reached (30).
        speed: weight of the hinge speed penalty, per rad/s (10): discourages slamming the door.
        success: bonus while the door is open and still (500).
        open_angle: target angle, rad (1.04 ≈ 60°, VICES "≈1.04 rad").
        still_speed: "still" threshold on |θ̇|, rad/s (0.05; our choice, the source gives none).
        reach_depth: how far behind the grip's centre the reach term's target lies, m, along the panel's normal
            towards the panel (0: the grip's centre, VICES; at most the stem's length, the panel's face).
    """

    reach: float = 0.5
    reach_scale: float = 3.0
    progress: float = 30.0
    speed: float = 10.0
    success: float = 500.0
    open_angle: float = 1.04
    still_speed: float = 0.05
    reach_depth: float = 0.0

    def __post_init__(self) -> None:
        for name in ("reach", "reach_scale", "progress", "speed", "success", "open_angle", "still_speed", "reach_depth"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"DoorReward.{name} must be finite and >= 0, got {value}")
        if self.open_angle > HINGE_RANGE[1]:
            raise ValueError(f"DoorReward.open_angle {self.open_angle} rad is beyond the hinge range {HINGE_RANGE}")
        if self.reach_depth > HANDLE_STEM_LENGTH:
            raise ValueError(
                f"DoorReward.reach_depth {self.reach_depth} m puts the reach target behind the panel's face "
                f"(the grip is {HANDLE_STEM_LENGTH} m in front of it)"
            )


def reach_target(handle_position: np.ndarray, angle: np.ndarray, depth: float) -> np.ndarray:
    """``[N, 3]`` the reach term's target (m, world): the grip's centre ``handle_position [N, 3]`` moved ``depth`` (m)
    towards the panel along its normal, which turns with the hinge angle ``angle [N]`` (rad): ``(cos θ, sin θ, 0)``."""
    if not depth:
        return np.asarray(handle_position, dtype=np.float64)  # the default: no copy on the per-tick path
    target = np.array(handle_position, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    target[:, 0] += depth * np.cos(angle)
    target[:, 1] += depth * np.sin(angle)
    return target


def door_success(angle: np.ndarray, angular_velocity: np.ndarray, config: DoorReward = DoorReward()) -> np.ndarray:
    """``[N]`` bool: the door is open (``θ ≥ open_angle``) and still (``|θ̇| < still_speed``)."""
    angle, angular_velocity = np.asarray(angle, dtype=np.float64), np.asarray(angular_velocity, dtype=np.float64)
    return (angle >= config.open_angle) & (np.abs(angular_velocity) < config.still_speed)


def door_reward(
    angle: np.ndarray, angular_velocity: np.ndarray, hand_handle_distance: np.ndarray, config: DoorReward = DoorReward()
) -> np.ndarray:
    """Per-tick door reward (:class:`DoorReward`), vectorised over envs.

    Args:
        angle: ``[N]`` hinge angle θ, rad (0 closed).
        angular_velocity: ``[N]`` hinge velocity θ̇, rad/s.
        hand_handle_distance: ``[N]`` distance end-effector site → the reach target (:func:`reach_target`), m.
        config: the weights.

    Returns:
        ``[N]`` reward. Safety penalties (collision, joint limit) are the base env's.
    """
    angle = np.asarray(angle, dtype=np.float64)
    angular_velocity = np.asarray(angular_velocity, dtype=np.float64)
    d = np.asarray(hand_handle_distance, dtype=np.float64)
    reach = config.reach * (1.0 - np.tanh(config.reach_scale * d))
    progress = config.progress * np.clip(angle / config.open_angle, 0.0, 1.0)
    speed = config.speed * np.abs(angular_velocity)
    return reach + progress - speed + config.success * door_success(angle, angular_velocity, config)


#: Layout of :func:`door_observation` (world frame): name → slice.
DOOR_OBS_LAYOUT = {
    "ee_pos": slice(0, 3),  # m
    "ee_quat": slice(3, 7),  # w x y z
    "ee_linvel": slice(7, 10),  # m/s
    "ee_angvel": slice(10, 13),  # rad/s
    "handle_pos": slice(13, 16),  # m, handle_site (grip centre)
    "hinge_angle": slice(16, 17),  # rad
    "hinge_velocity": slice(17, 18),  # rad/s
}
DOOR_OBS_DIM = 18


def door_observation(
    ee_pos: np.ndarray,
    ee_quat: np.ndarray,
    ee_linvel: np.ndarray,
    ee_angvel: np.ndarray,
    handle_pos: np.ndarray,
    angle: np.ndarray,
    angular_velocity: np.ndarray,
) -> np.ndarray:
    """``[N, 18]`` agent observation (layout :data:`DOOR_OBS_LAYOUT`), from ``[N, k]`` arrays (world frame).

    ``ee_pos [N,3]``, ``ee_quat [N,4]`` (w x y z), ``ee_linvel [N,3]``, ``ee_angvel [N,3]``,
    ``handle_pos [N,3]``, ``angle [N]``, ``angular_velocity [N]``.
    """
    parts = [ee_pos, ee_quat, ee_linvel, ee_angvel, handle_pos, np.asarray(angle)[..., None], np.asarray(angular_velocity)[..., None]]
    return np.concatenate([np.asarray(p, dtype=np.float64) for p in parts], axis=-1)


# ---- evaluation obstacles -----------------------------------------------------------------------

#: Bounding volume of the door task's obstacle centres ``[[x0, y0, z0], [x1, y1, z1]]`` (world, m):
#: the space between the arm and the door that the arm crosses to reach and pull the handle.
#: Rejection sampling removes the door's swing, the handle's path, the table and the arm at home.
DOOR_OBSTACLE_VOLUME = np.array([[0.15, -0.50, TABLE_TOP_Z + 0.08], [0.60, 0.50, BASE_Z + 0.60]])
#: Extra clearance around the handle's path, m: room for the hand (capsule radius 4.5 cm) riding on it.
HANDLE_PATH_CLEARANCE = 0.045 + 0.03
#: Angle step (rad) of the discretised swing. A door point at radius R from the axis is at most
#: ``R · step / 2`` from a sampled pose: < 2.5 mm for the grip's far end (R ≈ 0.47 m), inside the clearance.
_SWING_STEP = 0.01


def to_door_body_frame(points: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``points [..., 3]`` (world, m) in the door body's frame at hinge angle ``angle`` (rad, broadcast against
    ``points[..., 0]``): origin on the hinge line at ``z = 0``, ``x`` along the panel's normal away from the robot,
    ``y`` along the panel, ``z`` up; the points rotated about the hinge by ``−θ``."""
    points = np.asarray(points, dtype=np.float64)
    rel = points[..., :2] - np.asarray(HINGE_XY)
    c, s = np.cos(angle), np.sin(angle)
    x, y = c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]
    return np.stack([x, y, np.broadcast_to(points[..., 2], x.shape)], -1)


def door_swing_distance(points: np.ndarray, max_angle: float = HINGE_RANGE[1]) -> np.ndarray:
    """Distance ``[M]`` (m) of ``points [M, 3]`` (world) to the volume swept by the door (panel and handle)
    over hinge angles ``0 … max_angle`` (discretised every 0.01 rad; see :data:`_SWING_STEP`).

    Each point is rotated into the door frame by ``−θ`` for every sampled θ and its distance to the
    panel box and the two handle capsules is taken; the minimum over θ is returned.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    thetas = np.arange(0.0, max_angle + _SWING_STEP, _SWING_STEP)
    thetas[-1] = min(thetas[-1], max_angle)
    local = to_door_body_frame(points[None], thetas[:, None])  # [T, M, 3]: each point in the door body frame at each angle
    panel_c = np.array([0.5 * PANEL_THICKNESS, 0.5 * PANEL_WIDTH, PANEL_BOTTOM_Z + 0.5 * PANEL_HEIGHT])
    panel_h = np.array([0.5 * PANEL_THICKNESS, 0.5 * PANEL_WIDTH, 0.5 * PANEL_HEIGHT])
    d_panel = box_distance(local, panel_c, panel_h)
    stem_a, stem_b = np.array([0.0, HANDLE_OFFSET, HANDLE_Z]), np.array([-HANDLE_STEM_LENGTH, HANDLE_OFFSET, HANDLE_Z])
    grip_a = np.array([-HANDLE_STEM_LENGTH, HANDLE_OFFSET - HANDLE_GRIP_HALF, HANDLE_Z])
    grip_b = np.array([-HANDLE_STEM_LENGTH, HANDLE_OFFSET + HANDLE_GRIP_HALF, HANDLE_Z])
    d_handle = np.minimum(segment_distance(local, stem_a, stem_b), segment_distance(local, grip_a, grip_b)) - HANDLE_RADIUS
    return np.maximum(np.minimum(d_panel, d_handle), 0.0).min(axis=0)


def handle_path(max_angle: float = HINGE_RANGE[1], num: int = 64) -> np.ndarray:
    """``[num, 3]`` positions (world, m) of ``handle_site`` for hinge angles ``0 … max_angle``."""
    thetas = np.linspace(0.0, max_angle, num)
    r = np.array([-HANDLE_STEM_LENGTH, HANDLE_OFFSET])
    c, s = np.cos(thetas), np.sin(thetas)
    xy = np.asarray(HINGE_XY) + np.stack([c * r[0] - s * r[1], s * r[0] + c * r[1]], -1)
    return np.concatenate([xy, np.full((num, 1), HANDLE_Z)], -1)


def handle_path_distance(points: np.ndarray, max_angle: float = HINGE_RANGE[1]) -> np.ndarray:
    """Distance ``[M]`` (m) of ``points [M, 3]`` to the handle's path (a polyline through :func:`handle_path`)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    path = handle_path(max_angle, 128)
    return segment_distance(points[:, None, :], path[None, :-1], path[None, 1:]).min(axis=1)


def door_obstacle_ok(
    centres: np.ndarray, radius: float = OBSTACLE_RADIUS, clearance: float = OBSTACLE_CLEARANCE, robot: SerialRobot | None = None
) -> np.ndarray:
    """``[M]`` bool: sphere centres ``[M, 3]`` (radius ``radius``, m) that keep clear of the swept door, the table, the hinge
    post and the arm (``robot``, default the Jaco) at home by ``clearance`` and of the handle's path by
    :data:`HANDLE_PATH_CLEARANCE`."""
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    r = radius
    ok = door_swing_distance(centres) >= r + clearance
    ok &= handle_path_distance(centres) >= r + HANDLE_PATH_CLEARANCE
    ok &= workcell_obstacle_ok(centres, r, clearance, robot)
    ok &= np.linalg.norm(centres[:, :2] - np.asarray(POST_XY), axis=-1) >= POST_RADIUS + r + clearance
    return ok


def sample_door_obstacles(
    rng: np.random.Generator,
    n: int = N_OBSTACLE_SLOTS,
    radii: float | np.ndarray = OBSTACLE_RADIUS,
    volume: np.ndarray = DOOR_OBSTACLE_VOLUME,
    clearance: float = OBSTACLE_CLEARANCE,
    robot: SerialRobot | None = None,
) -> np.ndarray:
    """``[n, 3]`` obstacle centres (world, m; radius ``radii``: one or ``[n]``) for the door task's evaluation scenes.

    Uniform in ``volume`` (default :data:`DOOR_OBSTACLE_VOLUME`), rejecting centres that fail :func:`door_obstacle_ok`
    (with ``clearance``) or overlap another obstacle: the door can swing through its whole range and the hand can
    follow the handle. The same ``rng`` state gives the same centres. ``robot``: the arm kept clear of (default the Jaco).
    """
    keep = lambda c, r: door_obstacle_ok(c, r, clearance, robot)  # noqa: E731
    return rejection_sample(rng, volume, n, keep, radii=radii, clearance=clearance)
