"""Agent steps per second of the trajectory env under the raw torque action, VICES and RMP-VICES.

All three run through :class:`rmp_torch.transforms.AgentRateTransform` at the default control rate
(the env default: 5 ticks of 10 ms per 20 Hz agent step), in the same run, alternating per repeat, best and median of
the repeats kept (noisy 2-core machine):

* ``raw`` — ``TransformedEnv(env, AgentRateTransform(ticks))`` with a zero joint torque held;
* ``vices`` / ``rmp_vices`` — ``controlled_env(env, kind)`` with a zero VICES action (hold the pose);
* ``rmp_vices_compiled`` — as ``rmp_vices`` with ``compile_tree=True`` (the trainer's default: the tree's
  phases through ``torch.compile``; compiled once per N before timing, the compile time is reported);
* ``rmp_vices_uncoupled`` — as ``rmp_vices`` (eager) with ``uncouple_pos_ori=True`` (the hand's share of ``q̈``
  executed with the uncoupled law: one more end-effector kinematics pass and three eigen-decompositions per tick).

Each repeat starts from a reset and runs ``--steps`` agent steps (the unpowered arm reaches the floor
after ~0.16 s, so ``raw`` stays about contact-free for 3 agent steps; episodes never end: termination
is off).  The controllers compute in the env's float32.

    python benchmarks/controllers.py [--quick] [--sizes 1,16,64,256] [--period 10] [--profile 64]

Last line: JSON with ``agent_steps_per_s_{kind}_n{N}``, ``rmp_over_vices_n{N}`` and ``rmp_over_raw_n{N}``
(the compiled tree, as trained), ``rmp_over_vices_n{N}_eager`` / ``rmp_over_raw_n{N}_eager`` (eager tree),
``vices_over_raw_n{N}``, ``uncoupled_over_rmp_n{N}_eager`` (wall-time ratios per agent step, best of the repeats),
the same ratios of process CPU time with the suffix ``_cpu`` (robust when other jobs share the cores), and
``compile_s_n{N}``.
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

import torch  # noqa: E402
from timing import Interleaved, wall_and_cpu  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402

from envs import TrajFollowEnv  # noqa: E402
from rmp_torch.transforms import AgentRateTransform, controlled_env  # noqa: E402

KINDS = ("raw", "vices", "rmp_vices", "rmp_vices_compiled", "rmp_vices_uncoupled")


def make(kind: str, n: int, period_ms: int) -> TransformedEnv:
    ticks = round(50 / period_ms)
    base = TrajFollowEnv(
        num_envs=n,
        seed=0,
        substeps=period_ms // 2,
        ticks_per_agent_step=ticks,
        terminate_on_collision=False,
        terminate_on_joint_limit=False,
    )
    if kind == "raw":
        return TransformedEnv(base, AgentRateTransform(ticks))
    if kind == "rmp_vices_compiled":
        return controlled_env(base, "rmp_vices", ticks=ticks, compile_tree=True)
    if kind == "rmp_vices_uncoupled":
        return controlled_env(base, "rmp_vices", ticks=ticks, uncouple_pos_ori=True)
    return controlled_env(base, kind, ticks=ticks)


def run(env: TransformedEnv, steps: int) -> tuple[float, float]:
    """Wall and process-CPU seconds (:func:`timing.wall_and_cpu`) for ``steps`` agent steps after a reset
    (the reset is not timed)."""
    action = torch.zeros(env.action_spec.shape, dtype=env.action_spec.dtype)
    td = env.reset()

    def steps_from_reset() -> None:
        nonlocal td
        for _ in range(steps):
            td = env.step(td.set("action", action))["next"]

    return wall_and_cpu(steps_from_reset)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="N = 1, 16, 64; 2 agent steps; 3 repeats (< 60 s)")
    parser.add_argument("--sizes", default="1,16,64,256")
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--period", type=int, default=10, choices=(2, 4, 10), help="control period, ms (default: the env's)")
    parser.add_argument("--profile", type=int, default=0, help="cProfile RMP-VICES at this N and print the top entries")
    args = parser.parse_args()
    if args.quick:
        args.sizes, args.steps, args.repeats = "1,16,64", 2, 3
    torch.set_num_threads(1)  # the env loop is single-threaded; intra-op threads only add wake-ups here
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.profile:
        env = make("rmp_vices", args.profile, args.period)
        run(env, 1)
        prof = cProfile.Profile()
        prof.enable()
        run(env, args.steps)
        prof.disable()
        pstats.Stats(prof).sort_stats("cumulative").print_stats(30)
    out: dict[str, object] = {}
    for n in sizes:
        envs = {kind: make(kind, n, args.period) for kind in KINDS}
        for kind, env in envs.items():
            start = time.perf_counter()
            run(env, 1)  # warm-up (first-call allocations, kinematics caches; compiles the compiled tree)
            if kind == "rmp_vices_compiled":
                out[f"compile_s_n{n}"] = round(time.perf_counter() - start, 1)
        timings = Interleaved(KINDS)
        for _ in range(args.repeats):
            for kind, env in envs.items():
                wall, used = run(env, args.steps)
                timings.add(kind, wall / args.steps, used / args.steps)
        best, median, best_cpu = timings.best(), timings.median(), timings.best_cpu()
        for kind in KINDS:
            out[f"agent_steps_per_s_{kind}_n{n}"] = round(n / best[kind], 1)
            out[f"agent_steps_per_s_{kind}_n{n}_median"] = round(n / median[kind], 1)
        out[f"rmp_over_vices_n{n}"] = round(best["rmp_vices_compiled"] / best["vices"], 3)
        out[f"rmp_over_raw_n{n}"] = round(best["rmp_vices_compiled"] / best["raw"], 3)
        out[f"rmp_over_vices_n{n}_eager"] = round(best["rmp_vices"] / best["vices"], 3)
        out[f"rmp_over_raw_n{n}_eager"] = round(best["rmp_vices"] / best["raw"], 3)
        out[f"vices_over_raw_n{n}"] = round(best["vices"] / best["raw"], 3)
        out[f"uncoupled_over_rmp_n{n}_eager"] = round(best["rmp_vices_uncoupled"] / best["rmp_vices"], 3)
        out[f"rmp_over_raw_n{n}_cpu"] = round(best_cpu["rmp_vices_compiled"] / best_cpu["raw"], 3)
        out[f"rmp_over_vices_n{n}_cpu"] = round(best_cpu["rmp_vices_compiled"] / best_cpu["vices"], 3)
        out[f"rmp_over_raw_n{n}_eager_cpu"] = round(best_cpu["rmp_vices"] / best_cpu["raw"], 3)
        out[f"rmp_over_vices_n{n}_eager_cpu"] = round(best_cpu["rmp_vices"] / best_cpu["vices"], 3)
        print(
            f"N={n:4d}  s/agent-step  raw {best['raw']:.4f}  vices {best['vices']:.4f}  rmp_vices {best['rmp_vices']:.4f}"
            f"  compiled {best['rmp_vices_compiled']:.4f}  (rmp/vices {out[f'rmp_over_vices_n{n}']}, rmp/raw {out[f'rmp_over_raw_n{n}']};"
            f" eager {out[f'rmp_over_vices_n{n}_eager']}, {out[f'rmp_over_raw_n{n}_eager']}; CPU-time rmp/raw"
            f" {out[f'rmp_over_raw_n{n}_cpu']}, eager {out[f'rmp_over_raw_n{n}_eager_cpu']})",
            flush=True,
        )
    out["control_period_ms"] = args.period
    out["machine"] = platform.processor() or platform.machine()
    out["torch_threads"] = torch.get_num_threads()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
