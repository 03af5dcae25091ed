"""Trajectory following (VICES path-following task; RMP-VICES paper §IV-A-1): the pure numpy parts.

The via-point box, the observation layout, the samplers of via points and evaluation spheres and the
dense reward term.  The batched TorchRL env (``envs/traj_env.py``, :class:`envs.traj_env.TrajFollowEnv`)
owns the ``MjData`` and the episode logic (visited flags, reach rewards, completion bonus) and calls
these functions; nothing here needs torch or MuJoCo.
"""

from __future__ import annotations

import numpy as np

from envs import scene

#: Via-point box relative to the robot base, m (base frame: x forward, z up).
VIA_LOW = (0.3, -0.3, 0.15)
VIA_HIGH = (0.6, 0.3, 0.5)
N_VIA = 4

#: Layout of the observation (world frame): name → slice.
TRAJ_OBS_LAYOUT = {
    "ee_pos": slice(0, 3),  # m
    "ee_quat": slice(3, 7),  # w x y z
    "ee_linvel": slice(7, 10),  # m/s
    "ee_angvel": slice(10, 13),  # rad/s
    "via_points": slice(13, 13 + 3 * N_VIA),  # m, N_VIA × 3
    "visited": slice(13 + 3 * N_VIA, 13 + 4 * N_VIA),  # 0/1
}
TRAJ_OBS_DIM = 3 + 4 + 3 + 3 + 3 * N_VIA + N_VIA


def to_world(local: np.ndarray, base_position: np.ndarray, base_rotation: np.ndarray) -> np.ndarray:
    """Points ``[..., 3]`` in the base frame → world frame (base pose ``base_position [3]``, ``base_rotation [3, 3]``)."""
    return base_position + local @ base_rotation.T


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[K, G]`` distances (m) from points ``[K, 3]`` to segments ``a → b`` (``[G, 3]`` each)."""
    ab = b - a
    t = np.einsum("kgi,gi->kg", points[:, None] - a[None], ab) / np.maximum(np.einsum("gi,gi->g", ab, ab), 1e-12)
    closest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.linalg.norm(points[:, None] - closest, axis=-1)


def sample_via_points(
    rng: np.random.Generator,
    home_ee: np.ndarray,
    via_low: np.ndarray,
    via_high: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
    min_separation: float,
) -> np.ndarray:
    """``[4, 3]`` via points (world), uniform in the box ``via_low … via_high`` (base frame), each
    ``min_separation`` from its predecessor (the first: from the home EE position ``home_ee``)."""
    points: list[np.ndarray] = []
    previous = home_ee
    min_sq = min_separation**2
    while True:
        # candidates in batches (one draw and one frame change each), accepted in draw order
        for candidate in to_world(rng.uniform(via_low, via_high, size=(4 * N_VIA, 3)), base_position, base_rotation):
            gap = candidate - previous
            if gap @ gap >= min_sq:
                points.append(candidate)
                previous = candidate
                if len(points) == N_VIA:
                    return np.stack(points)


def sample_spheres(
    rng: np.random.Generator,
    via: np.ndarray,
    via_low: np.ndarray,
    via_high: np.ndarray,
    base_position: np.ndarray,
    base_rotation: np.ndarray,
    arm_capsules: tuple[np.ndarray, np.ndarray, np.ndarray],
    n_spheres: int,
    reach_threshold: float,
    obstacle_margin: float,
    arm_clearance: float,
    tries: int = 64,
    radii: float | np.ndarray = scene.OBSTACLE_RADIUS,
    sphere_clearance: float = 0.0,
) -> np.ndarray | None:
    """``[n_spheres, 3]`` sphere centres (world; radius ``radii``: one or ``[n_spheres]``, default
    ``scene.OBSTACLE_RADIUS``) in the box ``via_low … via_high`` (base frame), or ``None`` if the via points
    ``via [4, 3]`` leave no room (the caller then draws new via points).

    Sphere ``k`` keeps ``r_k + reach_threshold + obstacle_margin`` from every via point, ``arm_clearance`` from the
    arm's capsules at home (``arm_capsules``: end points ``a, b [G, 3]`` and radii ``[G]``, world) and
    ``sphere_clearance`` from the spheres before it (default 0: they may touch, not overlap).
    """
    if n_spheres == 0:
        return np.zeros((0, 3))
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n_spheres,))
    arm_a, arm_b, arm_radius = arm_capsules
    centers: list[np.ndarray] = []
    for k in range(n_spheres):
        radius = float(radii[k])
        keep_out = radius + reach_threshold + obstacle_margin
        # a batch of candidates at once; the first valid one (in draw order) is taken
        candidates = to_world(rng.uniform(via_low, via_high, size=(tries, 3)), base_position, base_rotation)
        ok = (np.linalg.norm(candidates[:, None] - via[None], axis=-1) >= keep_out).all(axis=1)
        ok &= (segment_distance(candidates, arm_a, arm_b) >= arm_radius + radius + arm_clearance).all(axis=1)
        for j, other in enumerate(centers):
            gap = radii[j] + radius
            ok &= np.linalg.norm(candidates - other, axis=-1) >= (gap + sphere_clearance if sphere_clearance else gap)
        valid = np.flatnonzero(ok)
        if len(valid) == 0:
            return None
        centers.append(candidates[valid[0]])
    return np.stack(centers)


def dense_reward(distance: np.ndarray, scale: float, gain: float, ticks_per_agent_step: int) -> np.ndarray:
    """``[N]`` dense term per control tick, ``scale · (1 − tanh(gain · d)) / T``: VICES's per-agent-step value
    spread over the agent step's ``T`` ticks (``distance [N]``: EE → current via point, m)."""
    return (scale / ticks_per_agent_step) * (1.0 - np.tanh(gain * distance))
