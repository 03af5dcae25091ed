"""Control ticks per second of the batched trajectory-following env against a bare ``mj_step`` loop.

Both sides step the same N simulations (same model, same reset states, zero torque, ``substeps``
MuJoCo steps per tick) in the same run, alternating, and the best of several repeats is kept (this
2-core machine has noisy neighbours).  Each repeat starts from a reset and runs ``--ticks`` ticks
(default 80 ms of simulated time, half of the ~160 ms the unpowered arm takes to fall onto the
floor), so neither side pays for contacts or resets: the difference is the env's own work (torque copy and clipping, the
``mj_step2``/``mj_step1`` split, the state gather, safety events, reward, tensordict outputs and
TorchRL's ``step``).

    python benchmarks/env.py [--quick] [--substeps 5] [--profile 64]

Last line: JSON with ``ticks_per_s_n{N}``, ``raw_ticks_per_s_n{N}``, ``ratio_vs_raw_mujoco_n{N}`` for each N
(env throughput / raw MuJoCo throughput), including ``ratio_vs_raw_mujoco_n64`` and ``ticks_per_s_n64``.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import time

os.environ.setdefault("RL_WARNINGS", "0")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from envs import TrajFollowEnv  # noqa: E402
from envs.base import DEFAULT_SUBSTEPS  # noqa: E402


def env_run(env: TrajFollowEnv, ticks: int) -> float:
    """Seconds for ``ticks`` env steps at zero torque after a reset (the reset is not timed)."""
    zero = torch.zeros(env.num_envs, env.robot.dof)
    td = env.reset()
    td["action"] = zero
    start = time.perf_counter()
    for _ in range(ticks):
        td = env.step(td)["next"]
        td["action"] = zero
    return time.perf_counter() - start


def raw_run(model: mujoco.MjModel, datas: list[mujoco.MjData], env: TrajFollowEnv, ticks: int, substeps: int) -> float:
    """Seconds for ``ticks × substeps`` ``mj_step`` calls per data, from the env's current reset states."""
    for d, source in zip(datas, env.datas):
        mujoco.mj_resetData(model, d)
        d.qpos[:] = source.qpos
        d.mocap_pos[:] = source.mocap_pos
        mujoco.mj_forward(model, d)
    start = time.perf_counter()
    for _ in range(ticks):
        for d in datas:
            for _ in range(substeps):
                mujoco.mj_step(model, d)
    return time.perf_counter() - start


def measure(n: int, ticks: int, repeats: int, substeps: int) -> dict[str, float]:
    env = TrajFollowEnv(n, substeps=substeps, seed=0)
    datas = [mujoco.MjData(env.model) for _ in range(n)]
    env_best = raw_best = float("inf")
    for _ in range(repeats):
        env_best = min(env_best, env_run(env, ticks))
        raw_best = min(raw_best, raw_run(env.model, datas, env, ticks, substeps))
    env_rate, raw_rate = n * ticks / env_best, n * ticks / raw_best
    return {f"ticks_per_s_n{n}": env_rate, f"raw_ticks_per_s_n{n}": raw_rate, f"ratio_vs_raw_mujoco_n{n}": env_rate / raw_rate}


def profile(n: int, ticks: int, substeps: int) -> None:
    env = TrajFollowEnv(n, substeps=substeps, seed=0)
    env_run(env, ticks)
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(5):
        env_run(env, ticks)
    profiler.disable()
    pstats.Stats(profiler).sort_stats("tottime").print_stats(20)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (under a minute)")
    parser.add_argument("--substeps", type=int, default=DEFAULT_SUBSTEPS, help="MuJoCo steps per tick (default: the env's, 5)")
    parser.add_argument("--ticks", type=int, default=0, help="ticks per repeat (default: 80 ms simulated)")
    parser.add_argument("--profile", type=int, default=0, help="print a cProfile of the env at this N")
    args = parser.parse_args()
    args.ticks = args.ticks or max(1, 40 // args.substeps)
    torch.set_num_threads(1)  # as the trainer: intra-op threads stall on a shared 2-core machine
    sizes = [1, 8, 64, 256]
    repeats = {1: 20, 8: 15, 64: 10, 256: 5} if args.quick else {1: 60, 8: 40, 64: 25, 256: 12}
    results: dict[str, object] = {
        "substeps": args.substeps,
        "ticks_per_repeat": args.ticks,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "mujoco": mujoco.__version__,
        "torch_threads": torch.get_num_threads(),
    }
    torch.set_grad_enabled(False)
    start = time.perf_counter()
    for n in sizes:
        row = measure(n, args.ticks, repeats[n], args.substeps)
        results.update(row)
        print(
            f"N={n:4d}: env {row[f'ticks_per_s_n{n}']:10.0f} ticks/s   raw mj_step {row[f'raw_ticks_per_s_n{n}']:10.0f} ticks/s"
            f"   ratio {row[f'ratio_vs_raw_mujoco_n{n}']:.2f}"
        )
    results["seconds"] = time.perf_counter() - start
    if args.profile:
        profile(args.profile, args.ticks, args.substeps)
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in results.items()}))


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
