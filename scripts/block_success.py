"""Where block-pushing policies leave the block: its distance to the goal over the evaluation episodes.

For each checkpoint, runs evaluation episodes (the evaluation protocol's env and seeds, deterministic policy) and
records per agent step the block → goal distance, the hand → block distance and how far the block has moved from
its start. Prints per checkpoint:

* ``success_share``: episodes whose block centre is within :data:`envs.block.GOAL_TOLERANCE` of the goal at the
  episode's last step (an episode ended early by a safety event counts where it ended);
* ``ever_at_goal_share``: episodes whose block was within the tolerance at some step;
* ``moved_share``: episodes whose block moved more than 2 cm from its start;
* ``early_end_share``: episodes ended before the time limit (collisions and joint-limit events; success too when the
  run's task terminates on it);
* ``push_alignment_median``: over the moved blocks, the median cosine between the block's displacement and the
  start → goal direction (1: straight at the goal, 0: sideways);
* ``final_c2g_m`` quartiles and ``start_c2g_m`` median;
* ``push_tilt_median_rad`` / ``push_wrist_margin_median_rad``: over the agent steps with the hand within
  :data:`PUSHING` of the block, the median angle between the hand's orientation and its orientation at the episode's
  start, and the median distance of the last joint (the wrist) to its nearer limit (a pivoted hand heads for it).

    python scripts/block_success.py results/b367_block_opts/block/rmp_vices/seed0 --episodes 100

Last line: one JSON object with those numbers per checkpoint.
"""

from __future__ import annotations

import numpy as np
from protocol_rollout import protocol_rollout, report_checkpoints

from envs.block import GOAL_TOLERANCE
from envs.safety import joint_limit_distances
from envs.scene_spec import PAPER_SCENE, SceneSpec

#: A block that moved less than this from its start was not pushed, m.
MOVED = 0.02
#: The hand counts as pushing within this distance of the block's centre, m.
PUSHING = 0.07


def block_trace(path: str, episodes: int, seed: int = 12345, scene: SceneSpec = PAPER_SCENE) -> dict[str, np.ndarray]:
    """``c2g [E, T]``, ``h2c [E, T]``, ``moved [E, T]`` (m), ``tilt [E, T]`` (rad, the hand against its start) and
    ``wrist [E, T]`` (rad, the last joint's distance to its limit) per agent step, ``alive [E, T]``, ``start_c2g [E]``
    and the block's displacement ``shift [E, 3]`` and the start → goal vector ``to_goal [E, 3]`` at each episode's
    end."""
    for t, base, running in protocol_rollout(path, episodes, seed, scene):
        if t < 0:
            steps = base.max_ticks // base.ticks_per_agent_step
            c2g, h2c, moved, alive, tilt, wrist = (np.zeros((episodes, steps)) for _ in range(6))
            start, start_quat = base.block_start.copy(), base.arm.ee_quat.copy()
            to_goal = base.goal_position - start
            shift_end = np.zeros_like(start)
            continue
        d_h2c, d_c2g = base.distances()
        offset = base.block_position - start
        turned = 2.0 * np.arccos(np.clip(np.abs(np.einsum("ni,ni->n", base.arm.ee_quat, start_quat)), 0.0, 1.0))
        margin = joint_limit_distances(base.arm.q, base.robot)[:, -1]
        # an env whose episode ended is reset by the next step: keep its last values
        for trace, now in ((c2g, d_c2g), (h2c, d_h2c), (moved, np.linalg.norm(offset, axis=1)), (tilt, turned), (wrist, margin)):
            trace[:, t] = np.where(running, now, trace[:, t - 1] if t else now)
        alive[:, t] = running
        shift_end[running] = offset[running]
    return {
        "c2g": c2g,
        "h2c": h2c,
        "moved": moved,
        "tilt": tilt,
        "wrist": wrist,
        "alive": alive.astype(bool),
        "start_c2g": np.linalg.norm(to_goal, axis=1),
        "shift": shift_end,
        "to_goal": to_goal,
    }


def summarise(trace: dict[str, np.ndarray], tolerance: float = GOAL_TOLERANCE) -> dict[str, float | list[float]]:
    """The shares and quartiles of the module docstring from :func:`block_trace`'s arrays."""
    alive, c2g, moved = trace["alive"], trace["c2g"], trace["moved"]
    last = alive.sum(1) - 1
    rows = np.arange(len(last))
    final = c2g[rows, last]
    ever = np.where(alive, c2g, np.inf).min(1) < tolerance
    shift, to_goal = trace["shift"][:, :2], trace["to_goal"][:, :2]  # on the table: x, y
    pushed = np.linalg.norm(shift, axis=1) > MOVED
    pushing = alive & (trace["h2c"] < PUSHING)
    cosine = np.einsum("ni,ni->n", shift, to_goal) / np.maximum(np.linalg.norm(shift, axis=1) * np.linalg.norm(to_goal, axis=1), 1e-12)
    return {
        "success_share": float((final < tolerance).mean()),
        "ever_at_goal_share": float(ever.mean()),
        "moved_share": float((np.where(alive, moved, 0.0).max(1) > MOVED).mean()),
        "early_end_share": float((last < alive.shape[1] - 1).mean()),
        "push_alignment_median": float(np.median(cosine[pushed])) if pushed.any() else float("nan"),
        "final_c2g_m": np.quantile(final, [0.25, 0.5, 0.75]).round(4).tolist(),
        "start_c2g_m": float(np.median(trace["start_c2g"])),
        "push_tilt_median_rad": float(np.median(trace["tilt"][pushing])) if pushing.any() else float("nan"),
        "push_wrist_margin_median_rad": float(np.median(trace["wrist"][pushing])) if pushing.any() else float("nan"),
    }


def main() -> None:
    report_checkpoints(__doc__.splitlines()[0], lambda path, n, scene: summarise(block_trace(path, n, scene=scene)), 100)


if __name__ == "__main__":
    main()
