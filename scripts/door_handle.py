"""What door policies do at the handle: where the hand spends its episodes, what it touches, how far the door opens.

For each checkpoint, runs evaluation episodes (the evaluation protocol's env and seeds, deterministic policy) and
records per agent step the end effector → grip distance ``d`` (the reach term's), the hinge angle, the hand capsule's
place in the door's frame, its clearance to the grip and its contacts with the panel, the stem and the grip. Prints
per checkpoint:

* ``early_end_share`` and ``early_end_kinds``: episodes ended before the time limit, and by what (``success``, a
  collision kind of :data:`envs.safety.COLLISION_KINDS`, ``joint_limit``);
* ``d_median_m``: the median of ``d`` over the alive steps; ``reach_share``: the share of alive steps with the end
  effector within :data:`AT_HANDLE` of the grip centre;
* ``offset_median_m``: the hand capsule centre's median place relative to the grip centre in the door's frame
  (:func:`envs.door.to_door_body_frame`: ``x`` towards the panel, ``y`` along it away from the hinge, ``z`` up);
* ``grip_clearance_median_m``: the median distance between the hand capsule and the grip bar;
* ``behind_grip_share``: the share of alive steps with the hand capsule's centre between the grip bar and the panel
  (:func:`behind_grip`), where a pull catches the bar; ``ever_behind_grip_share``: episodes with the hand there at
  some step;
* ``touch_share`` per door geom: episodes whose hand touched it at some step;
* ``max_angle_rad`` quartiles over episodes, and ``opened_share``: episodes whose door opened past
  :data:`OPENED` at some step.

    python scripts/door_handle.py results/b367_workers/door/rmp_vices/seed6/checkpoints/last.pt --episodes 8 --spheres 0

Last line: one JSON object with those numbers per checkpoint.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import mujoco
import numpy as np
from protocol_rollout import protocol_rollout, report_checkpoints

from envs import door, workcell
from envs.safety import COLLISION_KINDS
from envs.scene_spec import PAPER_SCENE, SceneSpec

#: The hand is at the handle within this distance of the grip centre, m (the reach term is 0.5 · 0.85 there).
AT_HANDLE = 0.05
#: A door turned past this has been moved by the hand, rad (≈ 6°).
OPENED = 0.1
#: Door geoms whose contacts with the hand are recorded.
DOOR_GEOMS = ("door_panel", "door_handle", "door_handle_grip")


#: The grip centre in the door's frame (:func:`envs.door.to_door_body_frame`), m.
GRIP_IN_DOOR = np.array([-door.HANDLE_STEM_LENGTH, door.HANDLE_OFFSET, door.HANDLE_Z])


def behind_grip(hand: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """``[N]`` bool: the hand (``[N, 3]`` world, m) lies behind the grip bar: between the bar and the panel's front face,
    in front of the panel.

    In the door's frame (:func:`envs.door.to_door_body_frame`) that is ``-HANDLE_STEM_LENGTH + HANDLE_RADIUS < x < 0``, ``0 < y <
    PANEL_WIDTH`` and the panel's height; from there a pull towards the robot meets the bar (from in front of it or
    above it, it does not).
    """
    x, y, z = door.to_door_body_frame(hand, angle).T
    depth_ok = (x > -door.HANDLE_STEM_LENGTH + door.HANDLE_RADIUS) & (x < 0.0)
    span_ok = (y > 0.0) & (y < door.PANEL_WIDTH)
    height_ok = (z > door.PANEL_BOTTOM_Z) & (z < door.PANEL_BOTTOM_Z + door.PANEL_HEIGHT)
    return depth_ok & span_ok & height_ok


def hand_centres(base, hand_id: int) -> np.ndarray:
    """``[N, 3]`` world position (m) of each env's hand capsule (``hand_id``) centre: where it meets the grip or not (the
    end-effector site lies on the capsule's axis 9 cm from its centre, inside its far cap)."""
    return np.stack([d.geom_xpos[hand_id] for d in base.datas])


def grip_clearance(base, hand_id: int, grip_id: int) -> np.ndarray:
    """``[N]`` MuJoCo's distance (m) between the hand capsule and the grip bar (capped at 0.5; negative: penetration)."""
    frame = np.zeros(6)
    return np.array([mujoco.mj_geomDistance(base.model, d, hand_id, grip_id, 0.5, frame) for d in base.datas])


def hand_touches(base, hand_ids: Collection[int], door_ids: Sequence[int]) -> np.ndarray:
    """``[N, len(DOOR_GEOMS)]`` bool: each env's hand has a contact with each door geom now."""
    out = np.zeros((base.num_envs, len(door_ids)), dtype=bool)
    for i, d in enumerate(base.datas):
        for k in range(d.ncon):
            g1, g2 = int(d.contact.geom1[k]), int(d.contact.geom2[k])
            for j, g in enumerate(door_ids):
                if (g1 in hand_ids and g2 == g) or (g2 in hand_ids and g1 == g):
                    out[i, j] = True
    return out


def door_trace(path: str, episodes: int, seed: int = 12345, scene: SceneSpec = PAPER_SCENE) -> dict[str, np.ndarray]:
    """Per agent step ``d [E, T]`` (m), ``angle [E, T]`` (rad), ``behind [E, T]``, ``offset [E, T, 3]`` (m, the hand
    capsule's centre from the grip centre in the door's frame), ``clearance [E, T]`` (m, hand capsule to grip bar),
    ``touch [E, T, 3]`` and ``alive [E, T]``; per episode ``end [E]`` (what ended it before the time limit, ``""`` for nothing)."""
    for t, base, running in protocol_rollout(path, episodes, seed, scene):
        if t < 0:
            steps = base.max_ticks // base.ticks_per_agent_step
            dist, angle = np.zeros((episodes, steps)), np.zeros((episodes, steps))
            behind, alive = np.zeros((episodes, steps), dtype=bool), np.zeros((episodes, steps), dtype=bool)
            touch = np.zeros((episodes, steps, len(DOOR_GEOMS)), dtype=bool)
            offset, clearance = np.zeros((episodes, steps, 3)), np.zeros((episodes, steps))
            end = np.array([""] * episodes, dtype=object)
            geom = mujoco.mjtObj.mjOBJ_GEOM
            (hand_id,) = (mujoco.mj_name2id(base.model, geom, name) for name in workcell.HAND_GEOMS)
            door_ids = [mujoco.mj_name2id(base.model, geom, name) for name in DOOR_GEOMS]
            continue
        dist[:, t] = base.handle_distance()
        angle[:, t] = base.hinge_angle
        centres = hand_centres(base, hand_id)
        behind[:, t] = behind_grip(centres, base.hinge_angle)
        offset[:, t] = door.to_door_body_frame(centres, base.hinge_angle) - GRIP_IN_DOOR
        clearance[:, t] = grip_clearance(base, hand_id, door_ids[DOOR_GEOMS.index("door_handle_grip")])
        touch[:, t] = hand_touches(base, {hand_id}, door_ids)
        alive[:, t] = running
        # the env keeps an ended episode's state until the next step resets it: its cause can be read now
        for i in np.flatnonzero(running):
            end[i] = _end_cause(base, i)
    # causes read at the last alive step of an episode that ran to the time limit are no end
    end[alive[:, -1]] = ""
    return {
        "d": dist,
        "angle": angle,
        "behind": behind,
        "touch": touch,
        "alive": alive,
        "end": end,
        "offset": offset,
        "clearance": clearance,
    }


def _end_cause(base, i: int) -> str:
    """What would end env ``i``'s episode now: a collision kind, ``joint_limit``, ``success`` or ``""`` (nothing)."""
    safety = base.safety
    counts = safety.collision_kind_counts[i]
    if counts.any():
        return COLLISION_KINDS[int(np.argmax(counts > 0))]
    if safety.joint_limit_count[i]:
        return "joint_limit"
    if door.door_success(base.hinge_angle[i : i + 1], base.hinge_velocity[i : i + 1], base.reward_config)[0]:
        return "success"
    return ""


def summarise(trace: dict[str, np.ndarray]) -> dict[str, object]:
    """The shares and quartiles of the module docstring from :func:`door_trace`'s arrays."""
    alive, end = trace["alive"], trace["end"]
    ended = end != ""
    kinds, counts = np.unique(end[ended], return_counts=True)
    max_angle = np.where(alive, trace["angle"], 0.0).max(1)
    return {
        "episodes": int(len(end)),
        "early_end_share": round(float(ended.mean()), 3),
        "early_end_kinds": {str(k): int(c) for k, c in zip(kinds, counts)},
        "d_median_m": round(float(np.median(trace["d"][alive])), 4),
        "reach_share": round(float((trace["d"][alive] < AT_HANDLE).mean()), 3),
        "offset_median_m": [round(float(v), 4) for v in np.median(trace["offset"][alive], axis=0)],
        "grip_clearance_median_m": round(float(np.median(trace["clearance"][alive])), 4),
        "behind_grip_share": round(float(trace["behind"][alive].mean()), 3),
        "ever_behind_grip_share": round(float((trace["behind"] & alive).any(1).mean()), 3),
        "touch_share": {name: round(float((trace["touch"][:, :, j] & alive).any(1).mean()), 3) for j, name in enumerate(DOOR_GEOMS)},
        "max_angle_rad": [round(float(q), 3) for q in np.quantile(max_angle, [0.25, 0.5, 0.75])],
        "opened_share": round(float((max_angle > OPENED).mean()), 3),
    }


def summarise_checkpoint(path: str, episodes: int, scene: SceneSpec) -> dict[str, object]:
    return summarise(door_trace(path, episodes, scene=scene))


if __name__ == "__main__":
    report_checkpoints(__doc__.splitlines()[0], summarise_checkpoint, default_episodes=20)
