"""Why trajectory-following policies do not visit all 4 via points: where their end effector spends the episode.

For each checkpoint, runs evaluation episodes (the evaluation protocol's env and seeds, deterministic policy) and
records per agent step the number of via points visited and the distance from the end effector to the current one.
Prints per checkpoint: the visit-count histogram at episode end, the share of agent steps spent 5–10 cm from the
current via point (just outside the 5 cm reach radius), the median distance, and the return of hovering there
against that of completing the task under the task's reward (VICES's values, envs/traj_env.py).

    python scripts/traj_completion.py results/b367/traj/rmp_vices/seed0 results/b367/traj/vices/seed0 --episodes 20

Last line: one JSON object with those numbers per checkpoint.
"""

from __future__ import annotations

import numpy as np
from protocol_rollout import protocol_rollout, report_checkpoints

from envs.scene_spec import PAPER_SCENE, SceneSpec
from envs.traj import N_VIA


def traj_trace(path: str, episodes: int, seed: int = 12345, scene: SceneSpec = PAPER_SCENE) -> dict[str, np.ndarray]:
    """``visited [E, T]`` and ``distance [E, T]`` (m) per agent step, and ``alive [E, T]``."""
    visited = distance = alive = None
    for t, base, running in protocol_rollout(path, episodes, seed, scene):
        if t < 0:
            steps = base.max_ticks // base.ticks_per_agent_step
            visited, distance, alive = (np.zeros((episodes, steps)) for _ in range(3))
            continue
        visited[:, t] = base.visited.sum(1)
        distance[:, t] = base.distance_to_current()
        alive[:, t] = running
    return {"visited": visited, "distance": distance, "alive": alive.astype(bool)}


def summarise(trace: dict[str, np.ndarray], reach: float = 0.05) -> dict[str, float | list[int]]:
    alive, dist, visited = trace["alive"], trace["distance"], trace["visited"]
    last = alive.sum(1) - 1
    final = visited[np.arange(len(last)), last].astype(int)
    hover = (dist >= reach) & (dist < 2 * reach) & alive
    return {
        "visits_histogram": np.bincount(final, minlength=N_VIA + 1).tolist(),
        "completed_share": float((final == N_VIA).mean()),
        "hover_5_10cm_share": float(hover.sum() / alive.sum()),
        "median_distance_m": float(np.median(dist[alive])),
    }


def hover_and_complete_returns(steps: int = 1024, scale: float = 30.0, gain: float = 5.0, reach: float = 0.05) -> dict[str, float]:
    """Undiscounted returns under the task's reward: hovering just outside the reach radius of the first via point
    for the whole episode, against completing at agent step ``k`` (dense term ignored while travelling, the
    +100 per via point and the 25-per-step-left bonus)."""
    hover = steps * scale * (1 - np.tanh(gain * reach))
    return {
        "hover_return": float(hover),
        **{f"complete_at_{k}_return": float(N_VIA * 100 + 25 * (steps - k)) for k in (50, 100, 200)},
        "dense_at_reach_per_step": float(scale * (1 - np.tanh(gain * reach))),
        "dense_at_next_10cm_per_step": float(scale * (1 - np.tanh(gain * 0.10))),
        "dense_at_next_30cm_per_step": float(scale * (1 - np.tanh(gain * 0.30))),
    }


def main() -> None:
    report_checkpoints(
        __doc__.splitlines()[0],
        lambda path, n, scene: summarise(traj_trace(path, n, scene=scene)),
        20,
        {"reward_arithmetic": hover_and_complete_returns()},
    )


if __name__ == "__main__":
    main()
