"""Block pushing with the Jaco 2 (paper §IV-A-3): the pure MuJoCo / numpy parts.

Scene, reward (paper eq. 7), observation vector, task and obstacle sampling. The batched TorchRL
base env (``envs/base.py``) owns the ``MjData`` and calls these; nothing here needs torch.

Layout (world frame, metres): the work cell of :mod:`envs.workcell` (floor ``z = 0``, the robot base at
:data:`envs.workcell.BASE_POS` = ``(0, 0, 0.80)`` on a pedestal, table top at ``z = 0.75`` spanning
``x ∈ [0.15, 0.95]``, ``y ∈ [-0.6, 0.6]``), a 5 cm cube (0.3 kg, free joint) on the table, a goal
marker (a mocap body carrying a non-colliding site) and the mocap obstacle slots (2 in the paper's scene) parked at ``z = -10``.
The table top is the RMP tree's plane (:func:`block_planes`).

:func:`build_block_spec` builds the whole scene; :func:`add_block_task` adds only the pedestal, table,
block and goal to a spec that already holds the robot, floor and obstacle slots (the base env's
``_build_task_scene`` hook).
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
    rejection_sample,
    segment_distance,
    task_scene_spec,
    workcell_obstacle_ok,
)
from rmp_torch.robots.serial_robot import SerialRobot

#: Block half edge (m), mass (kg), friction (sliding, torsional, rolling). With the table's 0.6,
#: pushing needs about 0.6 · 0.3 kg · 9.81 m/s² ≈ 1.8 N.
BLOCK_HALF, BLOCK_MASS, BLOCK_FRICTION = 0.025, 0.3, (0.6, 0.005, 0.0001)
#: Block centre height when resting on the table, m.
BLOCK_Z = TABLE_TOP_Z + BLOCK_HALF
#: Success radius around the goal, m (radius of the goal marker).
GOAL_TOLERANCE = 0.03

#: Region of block start positions ``(x_min, x_max, y_min, y_max)`` on the table, m, and of goals:
#: inside the arm's comfortable reach with the hand pointing down (checked by the scripted push test).
BLOCK_START_REGION = (0.35, 0.55, -0.20, 0.20)
GOAL_REGION = (0.30, 0.65, -0.30, 0.30)
#: Start → goal distance range, m (at least ~10 cm, so a push is a real push).
GOAL_DISTANCE = (0.10, 0.20)

#: Geoms that the hand may touch without it being a collision (the block it pushes).
BLOCK_TASK_GEOMS = frozenset({"block_geom"})


def block_obstacle_volume(radius: float = OBSTACLE_RADIUS) -> np.ndarray:
    """Bounding volume of the block task's obstacle centres ``[[x0, y0, z0], [x1, y1, z1]]``, m, for spheres of ``radius``
    (the smallest, for several): above the table around the push region, where the arm passes, from one radius above
    the table top. Rejection removes the push corridor, the table and the arm at home."""
    return np.array([[0.20, -0.45, TABLE_TOP_Z + radius], [0.75, 0.45, BASE_Z + 0.40]])


#: :func:`block_obstacle_volume` of the paper's 5 cm spheres.
BLOCK_OBSTACLE_VOLUME = block_obstacle_volume(OBSTACLE_RADIUS)
#: Radius of the corridor kept free around the block's path, m: the larger of the block's
#: circumradius (√3 · 2.5 cm ≈ 4.3 cm) and the hand's capsule radius (4.5 cm), plus 3 cm margin.
BLOCK_PATH_RADIUS = max(np.sqrt(3.0) * BLOCK_HALF, 0.045) + 0.03
#: The corridor starts this far behind the block (m), where the hand stands to push, and rises
#: from there to :data:`APPROACH_TOP_Z` (the hand comes down from the home height).
PUSH_BACKOFF = BLOCK_HALF + 0.045 + 0.03
APPROACH_TOP_Z = BASE_Z + 0.15


def add_block_task(spec: mujoco.MjSpec) -> None:
    """Add the pedestal, table, block and goal marker to ``spec`` (which holds the robot, base at :data:`envs.workcell.BASE_POS`).

    Names: body ``block`` with free joint ``block_joint``, geom ``block_geom`` and site ``block_site``
    (centre); mocap body ``goal`` with site ``goal_site`` (a sphere of radius :data:`GOAL_TOLERANCE`,
    non-colliding: sites never collide). The block starts at ``(0.45, 0, BLOCK_Z)``, the goal at
    ``(0.60, 0, BLOCK_Z)``; :func:`set_block_task` moves them.
    """
    add_table(spec)
    block = spec.worldbody.add_body(name="block", pos=[0.45, 0.0, BLOCK_Z])
    block.add_freejoint(name="block_joint")
    block.add_geom(
        name="block_geom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[BLOCK_HALF] * 3,
        mass=BLOCK_MASS,
        friction=list(BLOCK_FRICTION),
        rgba=[0.1, 0.4, 0.9, 1],
    )
    block.add_site(name="block_site", size=[0.005, 0, 0])
    goal = spec.worldbody.add_body(name="goal", mocap=True, pos=[0.60, 0.0, BLOCK_Z])
    goal.add_site(name="goal_site", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[GOAL_TOLERANCE, 0, 0], rgba=[0.1, 0.9, 0.1, 0.4])


def build_block_spec(robot: SerialRobot | None = None, scene_spec: SceneSpec | None = None) -> mujoco.MjSpec:
    """The block-pushing scene: the arm (base at :data:`envs.workcell.BASE_POS`), floor, pedestal, table, block, goal, and
    the obstacle slots of ``scene_spec`` (default :data:`envs.scene_spec.PAPER_SCENE`: 2 spheres of 5 cm).

    Names as in :func:`add_block_task`, plus geom ``floor`` and the mocap bodies ``obstacle_{k}``
    (geoms ``obstacle_{k}_geom``). The robot comes first (``qpos[0:7]``); the block's free joint
    follows (``qpos[7:14]``, ``qvel[7:13]``). Time step 2 ms. Compile with ``spec.compile()``.
    """
    return task_scene_spec(robot, add_block_task, scene_spec)


def block_planes() -> tuple[np.ndarray, np.ndarray]:
    """The RMP tree's half-space for the block task: the table top, ``points [1, 3]``, unit ``normals [1, 3]`` (world, m)."""
    x0, x1, _, _ = TABLE_EXTENT
    return np.array([[0.5 * (x0 + x1), 0.0, TABLE_TOP_Z]]), np.array([[0.0, 0.0, 1.0]])


def set_block_task(model: mujoco.MjModel, data: mujoco.MjData, block_pos: np.ndarray, goal_pos: np.ndarray) -> None:
    """Put the block at rest at ``block_pos [3]`` (unrotated) and the goal marker at ``goal_pos [3]`` (world, m).

    Writes ``qpos``/``qvel`` of the free joint and the goal's mocap position of one ``data``; call
    ``mj_forward`` afterwards.
    """
    jid = model.joint("block_joint").id
    adr, dof = model.jnt_qposadr[jid], model.jnt_dofadr[jid]
    data.qpos[adr : adr + 7] = [*np.asarray(block_pos, dtype=np.float64), 1.0, 0.0, 0.0, 0.0]
    data.qvel[dof : dof + 6] = 0.0
    data.mocap_pos[model.body_mocapid[model.body("goal").id]] = goal_pos


# ---- reward and observation ---------------------------------------------------------------------


@dataclass(frozen=True)
class BlockReward:
    """Paper eq. 7 weights: ``r = r_h2c (1 − tanh(scale · d_h2c)) + r_c2g (1 − tanh(scale · d_c2g))``.

    Attributes:
        r_h2c: maximal hand → cube reward (1): the small shaping term that brings the hand to the block.
        r_c2g: maximal cube → goal reward (5): the task term; must exceed ``r_h2c`` (paper) so that
            moving the block to the goal pays more than hovering at the block.
        scale: 1/m inside the tanh (20, paper eq. 7): the terms fall to half at ≈ 2.7 cm.
        h2c_scale: 1/m inside the hand → cube term's tanh (``None``: ``scale``, the paper's).  At 20 the term is
            ≈ 0.002 at the reset's hand-to-block distance (14–27 cm): no gradient towards the block; 5 keeps it
            ≈ 0.13–0.4 there (``BlockEnv(h2c_scale=5)``).
        c2g_scale: 1/m inside the cube → goal term's tanh (``None``: ``scale``, the paper's).  At 20 the term is
            ≤ 0.18 of its 5 beyond 10 cm, and the task's goals lie 10–20 cm from the start: a push the wrong way
            costs nothing measurable until the block is near the goal.  5 keeps a slope over the whole push
            (≈ 2.0 at 14 cm, 4.3 at the 3 cm tolerance; ``BlockEnv(c2g_scale=5)``).
        c2g_progress: reward per metre the block comes nearer the goal (0: none, the paper's).  A shaping term
            ``w (d_c2g(t−1) − d_c2g(t))`` per control tick: it sums over an episode to ``w`` times the distance
            gained, pays nothing to an idle arm and charges a push the wrong way, where eq. 7's terms are flat
            (a potential-based shaping, Ng, Harada & Russell 1999, with the discount taken as 1 inside an episode).
        joint_band_penalty: reward taken per agent step and limited joint at its limit (0: none, the paper's).  The
            charge per agent step is ``joint_band_penalty · Σ_j max(0, 1 − d_j / joint_band)`` over the limited joints'
            distances ``d_j`` to their nearer limit (rad): it rises linearly from 0 at ``joint_band`` to the full
            charge at the limit.  Why: a joint-limit leaf stops a joint short of the env's joint-limit event, so a
            policy behind an RMP tree is never charged for leaning on its limits (VICES's is, by the event), and
            pushes on against the leaf; this term charges both controllers the same way.
        joint_band: the width of that band inside each limit, rad (0.3: twice the default tree's 0.15 rad soft
            margin, so that the charge starts before the leaf acts).
    """

    r_h2c: float = 1.0
    r_c2g: float = 5.0
    scale: float = 20.0
    h2c_scale: float | None = None
    c2g_scale: float | None = None
    c2g_progress: float = 0.0
    joint_band_penalty: float = 0.0
    joint_band: float = 0.3

    def __post_init__(self) -> None:
        validate_block_weights(self.r_h2c, self.r_c2g, self.scale)
        for name in ("c2g_progress", "joint_band_penalty"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if isinstance(self.joint_band, bool) or not (np.isfinite(self.joint_band) and self.joint_band > 0):
            raise ValueError(f"joint_band must be finite and > 0 (rad), got {self.joint_band!r}")
        for name in ("h2c_scale", "c2g_scale"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")

    @property
    def hand_scale(self) -> float:
        """The hand → cube term's scale, 1/m: ``h2c_scale``, else ``scale``."""
        return self.scale if self.h2c_scale is None else self.h2c_scale

    @property
    def goal_scale(self) -> float:
        """The cube → goal term's scale, 1/m: ``c2g_scale``, else ``scale``."""
        return self.scale if self.c2g_scale is None else self.c2g_scale


def validate_block_weights(r_h2c: float, r_c2g: float, scale: float = 20.0) -> None:
    """Raise ``ValueError`` naming the field if a weight is not finite and positive or ``r_c2g <= r_h2c``."""
    for name, value in (("r_h2c", r_h2c), ("r_c2g", r_c2g), ("scale", scale)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be finite and > 0, got {value}")
    if not r_c2g > r_h2c:
        raise ValueError(f"r_c2g ({r_c2g}) must be greater than r_h2c ({r_h2c}) (paper eq. 7)")


def block_reward(
    d_h2c: np.ndarray,
    d_c2g: np.ndarray,
    r_h2c: float = 1.0,
    r_c2g: float = 5.0,
    scale: float = 20.0,
    h2c_scale: float | None = None,
    c2g_scale: float | None = None,
) -> np.ndarray:
    """Per-tick block reward (paper eq. 7), vectorised over envs.

    Args:
        d_h2c: ``[N]`` distance end-effector site → block centre, m.
        d_c2g: ``[N]`` distance block centre → goal, m.
        r_h2c, r_c2g, scale, h2c_scale, c2g_scale: see :class:`BlockReward` (validated: ``r_c2g > r_h2c > 0``).

    Returns:
        ``[N]`` reward in ``[0, r_h2c + r_c2g]``.
    """
    validate_block_weights(r_h2c, r_c2g, scale)
    hand = scale if h2c_scale is None else h2c_scale
    goal = scale if c2g_scale is None else c2g_scale
    validate_block_weights(r_h2c, r_c2g, hand)
    validate_block_weights(r_h2c, r_c2g, goal)
    d_h2c = np.asarray(d_h2c, dtype=np.float64)
    d_c2g = np.asarray(d_c2g, dtype=np.float64)
    return r_h2c * (1.0 - np.tanh(hand * d_h2c)) + r_c2g * (1.0 - np.tanh(goal * d_c2g))


def joint_band_charge(distances, band: float):  # noqa: ANN001, ANN201 - a numpy array or a torch tensor
    """``[N]`` the joint-band term's depth ``Σ_j max(0, 1 − d_j / band)`` of ``distances [N, L]`` (rad, each limited
    joint's distance to its nearer limit, :func:`envs.safety.joint_limit_distances`); a joint past its limit
    (``d_j < 0``) counts more than 1, so the charge keeps rising.  A torch tensor stays one (its dtype and device: the
    MuJoCo Warp env's charge), anything else is taken as a float64 numpy array."""
    if not hasattr(distances, "clip"):
        distances = np.asarray(distances, dtype=np.float64)
    return (1.0 - distances / band).clip(min=0.0).sum(-1)


def block_success(d_c2g: np.ndarray) -> np.ndarray:
    """``[N]`` bool: the block centre is within :data:`GOAL_TOLERANCE` of the goal."""
    return np.asarray(d_c2g) < GOAL_TOLERANCE


#: Layout of :func:`block_observation` (world frame): name → slice.
BLOCK_OBS_LAYOUT = {
    "ee_pos": slice(0, 3),  # m
    "ee_quat": slice(3, 7),  # w x y z
    "hand_to_block": slice(7, 10),  # block centre − EE site, m
    "block_to_goal": slice(10, 13),  # goal − block centre, m
}
BLOCK_OBS_DIM = 13


def block_observation(ee_pos: np.ndarray, ee_quat: np.ndarray, block_pos: np.ndarray, goal_pos: np.ndarray) -> np.ndarray:
    """``[N, 13]`` agent observation (layout :data:`BLOCK_OBS_LAYOUT`) from ``ee_pos [N,3]``, ``ee_quat [N,4]``
    (w x y z), ``block_pos [N,3]`` and ``goal_pos [N,3]`` (world, m)."""
    ee_pos, block_pos, goal_pos = (np.asarray(a, dtype=np.float64) for a in (ee_pos, block_pos, goal_pos))
    return np.concatenate([ee_pos, np.asarray(ee_quat, dtype=np.float64), block_pos - ee_pos, goal_pos - block_pos], axis=-1)


# ---- task and obstacle sampling -----------------------------------------------------------------


def sample_block_task(rng: np.random.Generator, max_tries: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """Block start and goal ``[3]`` each (world, m, at the resting height :data:`BLOCK_Z`).

    The start is uniform in :data:`BLOCK_START_REGION`; the goal lies at a distance uniform in
    :data:`GOAL_DISTANCE` in a uniform direction, redrawn until it is inside :data:`GOAL_REGION`.
    The same ``rng`` state gives the same task.
    """
    x0, x1, y0, y1 = BLOCK_START_REGION
    gx0, gx1, gy0, gy1 = GOAL_REGION
    for _ in range(max_tries):
        start = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), BLOCK_Z])
        dist, phi = rng.uniform(*GOAL_DISTANCE), rng.uniform(-np.pi, np.pi)
        goal = start + dist * np.array([np.cos(phi), np.sin(phi), 0.0])
        if gx0 <= goal[0] <= gx1 and gy0 <= goal[1] <= gy1:
            return start, goal
    raise RuntimeError("sample_block_task: no goal inside GOAL_REGION; check the regions")


def block_path_segments(block: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corridor kept free of obstacles, as segments ``a, b [2, 3]`` (world, m), radius :data:`BLOCK_PATH_RADIUS`.

    Segment 0 runs from the pushing stance (:data:`PUSH_BACKOFF` behind the block, opposite the goal)
    through the block to the goal; segment 1 rises from the stance to :data:`APPROACH_TOP_Z`, where the
    hand comes down.
    """
    block, goal = np.asarray(block, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    direction = goal - block
    direction[2] = 0.0
    direction /= max(np.linalg.norm(direction), 1e-9)
    stance = block - PUSH_BACKOFF * direction
    top = np.array([stance[0], stance[1], APPROACH_TOP_Z])
    return np.stack([stance, stance]), np.stack([goal, top])


def block_obstacle_ok(
    centres: np.ndarray,
    block: np.ndarray,
    goal: np.ndarray,
    radius: float = OBSTACLE_RADIUS,
    clearance: float = OBSTACLE_CLEARANCE,
    robot: SerialRobot | None = None,
) -> np.ndarray:
    """``[M]`` bool: sphere centres ``[M, 3]`` (radius ``radius``, m) that keep clear of the block's corridor
    (:func:`block_path_segments`, by :data:`BLOCK_PATH_RADIUS`), the table and the arm (``robot``, default the Jaco) at
    home (:func:`envs.workcell.workcell_obstacle_ok`, by ``clearance``)."""
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    r = radius
    a, b = block_path_segments(block, goal)
    d_path = segment_distance(centres[:, None, :], a[None], b[None]).min(axis=1)
    ok = d_path >= r + BLOCK_PATH_RADIUS
    ok &= workcell_obstacle_ok(centres, r, clearance, robot)
    return ok


def sample_block_obstacles(
    rng: np.random.Generator,
    block: np.ndarray,
    goal: np.ndarray,
    n: int = N_OBSTACLE_SLOTS,
    radii: float | np.ndarray = OBSTACLE_RADIUS,
    volume: np.ndarray | None = None,
    clearance: float = OBSTACLE_CLEARANCE,
    robot: SerialRobot | None = None,
) -> np.ndarray:
    """``[n, 3]`` obstacle centres (world, m; radius ``radii``: one or ``[n]``) for the block task's evaluation scenes.

    Uniform in ``volume`` (default :func:`block_obstacle_volume` of the smallest radius), rejecting centres that fail
    :func:`block_obstacle_ok` (with ``clearance``) or overlap another obstacle. The same ``rng`` state (and task)
    gives the same centres. ``robot``: the arm kept clear of (default the Jaco).
    """
    if volume is None:
        volume = block_obstacle_volume(float(np.min(radii)) if n else OBSTACLE_RADIUS)
    keep = lambda c, r: block_obstacle_ok(c, block, goal, r, clearance, robot)  # noqa: E731
    return rejection_sample(rng, volume, n, keep, radii=radii, clearance=clearance)
