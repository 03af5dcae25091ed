"""Protocol evaluation's rollout rate against torch's intra-op threads, alone and beside a busy core.

The evaluation (``rmp-vices evaluate``) rolls a checkpoint's deterministic policy out in one batched MuJoCo env of
``--num-envs`` episodes (the protocol: 100 side by side, 1024 agent steps), with the RMP tree compiled.  This times
agent steps of that rollout on the same env, after the compile, with ``torch.set_num_threads(1)`` and ``(2)``
alternating per repeat, in two phases:

* ``alone``: nothing else running;
* ``neighbour``: a second process spins single-threaded torch work on one core the whole phase (what a training's
  collector worker or learner does to the machine), so a 2-thread OpenMP region has to wait for that core.

    python benchmarks/evaluate.py [--quick] [--checkpoint RUN] [--num-envs 100] [--steps 10] [--repeats 3]

Last line: JSON with ``steps_per_s_{alone,neighbour}_threads{1,2}`` (agent steps of all envs together per second:
``num_envs`` frames per step), ``threads1_over_threads2_{alone,neighbour}`` and ``protocol_min_{...}`` (the minutes
100 x 1024 agent steps take at that rate, compile excluded).  ``--quick``: 20 envs, 4 steps, 2 repeats.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import time

os.environ.setdefault("RL_WARNINGS", "0")

import torch  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp  # noqa: E402

from trainers.checkpoint import load_checkpoint  # noqa: E402
from trainers.evaluate import load_policy, protocol_env, seed_protocol_episodes  # noqa: E402

DEFAULT_CHECKPOINT = "results/b367_scale_floor/door/rmp_vices/seed3"  # a shipped door run: the slowest task's tree


def _spin(stop: mp.Event) -> None:
    """Single-threaded torch work until ``stop`` is set (the busy neighbour)."""
    torch.set_num_threads(1)
    x = torch.randn(64, 64)
    while not stop.is_set():
        for _ in range(200):
            x = torch.tanh(x @ x.T * 1e-2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="20 envs, 4 steps, 2 repeats")
    parser.add_argument("--checkpoint", default=DEFAULT_CHECKPOINT, help="a checkpoint file or run directory")
    parser.add_argument("--num-envs", type=int, default=100)
    parser.add_argument("--steps", type=int, default=10, help="agent steps per timed rollout")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.quick:
        args.num_envs, args.steps, args.repeats = 20, 4, 2

    state = load_checkpoint(args.checkpoint)
    cfg, actor = load_policy(state)
    env = protocol_env(cfg, state, args.num_envs, int(cfg.env.episode_steps))
    seed_protocol_episodes(env, 12345, 0)
    results: dict[str, object] = {"checkpoint": args.checkpoint, "task": cfg.task.name, "num_envs": args.num_envs}
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()

        def rollout(steps: int) -> float:
            nonlocal td
            start = time.perf_counter()
            roll = env.rollout(steps, actor, auto_reset=False, tensordict=td, break_when_any_done=False)
            elapsed = time.perf_counter() - start
            td = step_mdp(roll[..., -1])  # go on from the last state (the episode continues)
            return elapsed

        start = time.perf_counter()
        rollout(2)  # compiles the tree for this batch size
        results["compile_s"] = round(time.perf_counter() - start, 1)
        for phase in ("alone", "neighbour"):
            stop = mp.Event()
            spinner = mp.Process(target=_spin, args=(stop,), daemon=True) if phase == "neighbour" else None
            if spinner is not None:
                spinner.start()
                time.sleep(1.0)
            best = {1: float("inf"), 2: float("inf")}
            for _ in range(args.repeats):
                for threads in (1, 2):
                    torch.set_num_threads(threads)
                    rollout(1)  # the first step at a new thread count
                    best[threads] = min(best[threads], rollout(args.steps) / args.steps)
            if spinner is not None:
                stop.set()
                spinner.join()
            for threads, seconds in best.items():
                results[f"steps_per_s_{phase}_threads{threads}"] = round(1.0 / seconds, 3)
                results[f"protocol_min_{phase}_threads{threads}"] = round(seconds * 1024 * 100 / args.num_envs / 60, 1)
            results[f"threads1_over_threads2_{phase}"] = round(best[2] / best[1], 2)
    env.close()
    results["machine"] = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    print(json.dumps(results))


if __name__ == "__main__":
    main()
