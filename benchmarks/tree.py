"""Benchmark the full Jaco RMP-VICES tree (issue: foundation §5).

Tree: EE position + orientation attractors, every control point × 4 spheres + 2 planes,
joint limits.  For each batch size and dtype: wall time per call and per env, split into the
tree's phases (FK, task maps, leaves, pullback + resolve).  Baseline in the same run: the same
tree evaluated one state at a time in a Python loop.  Optional: ``torch.compile`` of the tree.

    python benchmarks/tree.py            # full: B = 1 … 4096, float32 and float64, + compile
    python benchmarks/tree.py --quick    # < 60 s: fewer sizes and repeats, no compile

The last line printed is one JSON object with the metrics.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch
from timing import time_call

from rmp_torch import build_rmp_vices_tree, robots
from rmp_torch.scenes import random_context


def phase_split(tree, q, qd, ctx, repeats: int) -> dict[str, float]:
    """Mean seconds per call of each tree phase."""
    timings: dict[str, float] = {}
    for _ in range(repeats):
        tree(q, qd, ctx, timings=timings)
    return {k: v / repeats for k, v in timings.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer sizes/repeats, no torch.compile (< 60 s)")
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile measurement")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    robot = robots.jaco2()
    tree = build_rmp_vices_tree(robot)
    sizes = [1, 64, 1024] if args.quick else [1, 16, 64, 256, 1024, 4096]
    dtypes = [torch.float32] if args.quick else [torch.float32, torch.float64]
    loop_states = 32 if args.quick else 256
    rows = []
    results: dict[str, float] = {}
    torch.set_grad_enabled(False)
    for dtype in dtypes:
        tag = "f32" if dtype == torch.float32 else "f64"
        for batch in sizes:
            q, qd, ctx = random_context(robot, batch, torch.Generator().manual_seed(args.seed), dtype, base_position=(0.1, -0.2, 0.3))
            repeats = max(3, min(50, 20000 // batch)) if not args.quick else max(3, min(20, 4000 // batch))
            seconds = time_call(lambda q=q, qd=qd, ctx=ctx: tree(q, qd, ctx), repeats)
            results[f"us_per_env_b{batch}_{tag}_min"] = round(
                time_call(lambda q=q, qd=qd, ctx=ctx: tree(q, qd, ctx), repeats, warmup=0, best=True) / batch * 1e6, 3
            )
            split = phase_split(tree, q, qd, ctx, max(2, repeats // 2))
            us_env = seconds / batch * 1e6
            results[f"us_per_env_b{batch}_{tag}"] = round(us_env, 3)
            rows.append((tag, batch, seconds * 1e3, us_env, split))
        if args.quick and dtype == torch.float32:
            q, qd, ctx = random_context(
                robot, 1024, torch.Generator().manual_seed(args.seed), torch.float64, base_position=(0.1, -0.2, 0.3)
            )
            results["us_per_env_b1024_f64"] = round(time_call(lambda q=q, qd=qd, ctx=ctx: tree(q, qd, ctx), 3) / 1024 * 1e6, 3)

    # baseline: the same tree, one state at a time, in a Python loop (per-env time)
    q, qd, ctx = random_context(robot, loop_states, torch.Generator().manual_seed(args.seed), torch.float32, base_position=(0.1, -0.2, 0.3))
    singles = [(q[i : i + 1], qd[i : i + 1], {k: v[i : i + 1] for k, v in ctx.items()}) for i in range(loop_states)]

    def loop() -> None:
        for qi, qdi, ci in singles:
            tree(qi, qdi, ci)

    loop_us_env = time_call(loop, 3, warmup=1) / loop_states * 1e6
    results["loop_us_per_env_f32_min"] = round(time_call(loop, 3, warmup=0, best=True) / loop_states * 1e6, 3)
    results["loop_us_per_env_f32"] = round(loop_us_env, 3)
    results["speedup_vs_loop_b1024"] = round(loop_us_env / results["us_per_env_b1024_f32"], 2)
    results["speedup_vs_loop_b1024_min"] = round(results["loop_us_per_env_f32_min"] / results["us_per_env_b1024_f32_min"], 2)

    if not args.quick and not args.no_compile:
        q, qd, ctx = random_context(robot, 1024, torch.Generator().manual_seed(args.seed), torch.float32, base_position=(0.1, -0.2, 0.3))
        compiled = torch.compile(tree)
        start = time.perf_counter()
        reference = tree(q, qd, ctx).qdd
        out = compiled(q, qd, ctx).qdd
        results["compile_seconds"] = round(time.perf_counter() - start, 1)
        results["us_per_env_b1024_f32_compiled"] = round(time_call(lambda: compiled(q, qd, ctx), 20) / 1024 * 1e6, 3)
        results["us_per_env_b1024_f32_compiled_min"] = round(time_call(lambda: compiled(q, qd, ctx), 20, best=True) / 1024 * 1e6, 3)
        results["us_per_env_b1024_f32_eager_same_phase"] = round(time_call(lambda: tree(q, qd, ctx), 20) / 1024 * 1e6, 3)
        results["compiled_max_rel_diff_f32"] = float((out - reference).norm(dim=-1).max() / reference.norm(dim=-1).max())

    print(f"{'dtype':5} {'B':>5} {'ms/call':>9} {'us/env':>9}   phases (ms/call)")
    for tag, batch, ms, us_env, split in rows:
        phases = "  ".join(f"{k} {v * 1e3:.2f}" for k, v in split.items())
        print(f"{tag:5} {batch:5d} {ms:9.3f} {us_env:9.2f}   {phases}")
    print(f"loop baseline (one state per call, f32): {loop_us_env:.1f} us/env")
    split_1024 = next(s for t, b, _, _, s in rows if t == "f32" and b == 1024)
    results.update({f"b1024_f32_ms_{k}": round(v * 1e3, 3) for k, v in split_1024.items()})
    results["n_control_points"] = len(robot.control_points)
    results["threads"] = torch.get_num_threads()
    results["torch"] = torch.__version__
    results["machine"] = f"{platform.machine()} {os.cpu_count()} cpu"
    print(json.dumps(results))


if __name__ == "__main__":
    main()
