"""Adversarial sweep of the RMP-VICES tree: NaN/inf outputs, cap violations, float32 against float64.

Random states and scenes (``rmp_torch.scenes.random_context``) pushed to extremes, in equal shares per batch:
ordinary states; joints beyond their limits (by up to 1 rad); joint speeds of 1e3–1e20 rad/s; obstacle spheres
centred on control points; goals 10 m away; all of these at once.  Each batch is evaluated by the default tree
(``build_rmp_vices_tree`` with ``rmp_torch.transforms.DEFAULT_TREE_OPTIONS``) and the paper's tree in float32.

* ``nan_count``: states whose ``q̈`` has a NaN or inf entry (target 0);
* ``cap_violations``: states whose ``‖q̈‖`` exceeds the tree's cap (1000 rad/s²) by more than float rounding (target 0);
* ``f32_f64_task_accel_rel_p99``: on the ordinary states, the 99th percentile over states of the relative difference
  between float32 and float64 end-effector accelerations ``[ẍ; ω̇] = J q̈ + J̇ q̇`` (target ≤ 1e-3), per tree.

    python benchmarks/robustness.py [--quick] [--states 1000000] [--batch 4096]

Last line: JSON with ``states``, ``nan_count``, ``cap_violations``, ``f32_f64_task_accel_rel_p99`` (the worse tree)
and per tree ``f32_f64_task_accel_rel_p99_{paper,default}`` / ``..._p50_...``.  ``--quick``: 20 000 states.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from rmp_torch.rmp_vices import build_rmp_vices_tree
from rmp_torch.robots.jaco2 import jaco2
from rmp_torch.scenes import random_context
from rmp_torch.tree_config import DEFAULT_TREE_OPTIONS

CAP = 1e3
KINDS = ("ordinary", "beyond_limits", "fast", "obstacle_on_point", "far_goal", "all")


def adversarial(robot, tree64, batch: int, gen: torch.Generator, kind: str) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """A float64 batch of states and contexts of one adversarial ``kind`` (module docstring); ``tree64`` (a float64
    tree with control points) places spheres on the arm's control points."""
    q, qd, ctx = random_context(robot, batch, gen, dtype=torch.float64)
    lower, upper = torch.as_tensor(robot.joint_lower, dtype=torch.float64), torch.as_tensor(robot.joint_upper, dtype=torch.float64)
    if kind in ("beyond_limits", "all"):
        side = torch.rand(batch, q.shape[-1], generator=gen, dtype=torch.float64) < 0.5
        over = torch.rand(batch, q.shape[-1], generator=gen, dtype=torch.float64)
        beyond = torch.where(side, lower - over, upper + over)
        limited = torch.as_tensor(robot.limited, dtype=torch.bool)
        q = torch.where(limited, beyond, q)  # continuous joints have no limit to pass
    if kind in ("fast", "all"):
        magnitude = 10.0 ** (3 + 17 * torch.rand(batch, 1, generator=gen, dtype=torch.float64))
        qd = torch.sign(torch.randn(batch, q.shape[-1], generator=gen, dtype=torch.float64)) * magnitude
    if kind in ("obstacle_on_point", "all"):
        with torch.no_grad():
            points = tree64(q, qd, ctx, keep=True).states["control_points"].x  # [B, P, 3], world
        pick = torch.randint(points.shape[1], (batch,), generator=gen)
        # the first sphere centred on a random control point: that point's distance is below zero
        ctx["sphere_centers"] = ctx["sphere_centers"].clone()
        ctx["sphere_centers"][:, 0] = points[torch.arange(batch), pick]
    if kind in ("far_goal", "all"):
        direction = torch.randn(batch, 3, generator=gen, dtype=torch.float64)
        ctx["goal_position"] = 10.0 * direction / direction.norm(dim=-1, keepdim=True)
    return q, qd, ctx


def task_acceleration(result, qdd: torch.Tensor) -> torch.Tensor:
    """``[B, 6]`` end-effector ``[ẍ; ω̇]`` from a kept result's EE states and ``q̈``, in float64."""
    parts = []
    for name in ("ee_position", "ee_rotation"):
        state = result.states[name]
        parts.append(torch.einsum("bmn,bn->bm", state.J.double()[:, 0], qdd.double()) + state.Jdqd.double()[:, 0])
    return torch.cat(parts, -1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 000 states")
    parser.add_argument("--states", type=int, default=None, help="states in the sweep (default 1e6)")
    parser.add_argument("--batch", type=int, default=4096)
    args = parser.parse_args()
    states = args.states or (20_000 if args.quick else 1_000_000)
    torch.set_num_threads(1)
    robot = jaco2()
    trees = {"paper": build_rmp_vices_tree(robot), "default": build_rmp_vices_tree(robot, **DEFAULT_TREE_OPTIONS)}
    trees64 = {"paper": build_rmp_vices_tree(robot).double(), "default": build_rmp_vices_tree(robot, **DEFAULT_TREE_OPTIONS).double()}
    gen = torch.Generator().manual_seed(0)
    counts = {"nan_count": 0, "cap_violations": 0, "states": 0}
    per_kind = {kind: 0 for kind in KINDS}
    errors: dict[str, list[torch.Tensor]] = {name: [] for name in trees}
    start = time.perf_counter()
    k = 0
    while counts["states"] < states:
        kind = KINDS[k % len(KINDS)]
        k += 1
        n = min(args.batch, states - counts["states"])
        q, qd, ctx = adversarial(robot, trees64["paper"], n, gen, kind)
        ctx32 = {key: value.float() for key, value in ctx.items()}
        for name, tree in trees.items():
            with torch.no_grad():
                result = tree(q.float(), qd.float(), ctx32, keep=kind == "ordinary")
            bad = ~torch.isfinite(result.qdd).all(-1)
            counts["nan_count"] += int(bad.sum())
            per_kind[kind] += int(bad.sum())
            counts["cap_violations"] += int((result.qdd.double().norm(dim=-1) > CAP * (1 + 1e-5)).sum())
            if kind == "ordinary":
                with torch.no_grad():
                    reference = trees64[name](q, qd, ctx, keep=True)
                a32, a64 = task_acceleration(result, result.qdd), task_acceleration(reference, reference.qdd)
                errors[name].append((a32 - a64).norm(dim=-1) / a64.norm(dim=-1).clamp_min(1e-9))
        counts["states"] += n
    out: dict[str, object] = {**counts, "seconds": time.perf_counter() - start, "nan_by_kind": per_kind}
    for name, err in errors.items():
        err = torch.cat(err)
        out[f"f32_f64_task_accel_rel_p99_{name}"] = float(err.quantile(0.99))
        out[f"f32_f64_task_accel_rel_p50_{name}"] = float(err.median())
        out[f"f32_f64_states_{name}"] = int(err.numel())
    out["f32_f64_task_accel_rel_p99"] = max(out[f"f32_f64_task_accel_rel_p99_{name}"] for name in trees)
    print(
        f"{out['states']} states x {len(trees)} trees: NaN/inf {out['nan_count']}, cap violations {out['cap_violations']}; "
        f"f32 vs f64 task accel p99 paper {out['f32_f64_task_accel_rel_p99_paper']:.2e}, "
        f"default {out['f32_f64_task_accel_rel_p99_default']:.2e}"
    )
    print(json.dumps({key: (round(value, 6) if isinstance(value, float) else value) for key, value in out.items()}))


if __name__ == "__main__":
    main()
