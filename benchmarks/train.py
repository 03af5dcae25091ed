"""PPO training throughput: trajectory following with RMP-VICES, one process against K collector workers.

Runs the real trainer (``trainers.ppo.PPOTrainer``: env build, TorchRL collectors, GAE, ``ClipPPOLoss`` updates)
for a few batches in a temporary run directory (no logger, no progress bar), in these configurations, one after
the other in the same run:

* ``baseline`` — collection in the trainer's process and the plain update (``collector.workers=0
  loss.compile_update=false``): the trainer as it ran on one core;
* ``workers1`` / ``workers2`` — 1 / 2 collector processes (TorchRL ``MultiSyncCollector``) and the compiled update;
* ``ray2`` — 2 workers on a local Ray instance (TorchRL ``RayCollector``), the compiled update (skipped with a
  note if Ray is not installed);
* ``entropy_plain`` / ``entropy_compiled`` (only when named in ``--configs``) — 2 workers with PPO's entropy bonus
  (``loss.entropy_coef=0.01``, a Monte-Carlo estimate for the TanhNormal) and the plain / compiled update.

Each batch's time is split into collection (the collector's iteration: env + controller + policy, and for the
workers the hand-over of the batch) and optimisation (10 epochs of GAE + mini-batch updates).  The first batch of
a run also pays for building the envs, compiling the RMP tree in every process and compiling the update
(seconds, once per run): throughput counts the batches after the first.

    python benchmarks/train.py [--quick] [--batches 3] [--frames-per-batch 4096] [--num-envs 64] [--configs ...]

Last line: JSON with ``frames_per_s`` (the best configuration), ``frames_per_s_baseline``, ``speedup_vs_baseline``,
``frames_per_s_workers1``, ``frames_per_s_workers2``, ``frames_per_s_ray2``, ``ray2_over_workers2``,
``update_s_per_batch`` (the compiled update, workers2's run) and ``update_s_per_batch_baseline``, and per
configuration its collection rate and first-batch time; with both entropy configurations, ``entropy_update_speedup``
(the plain update's time per batch over the compiled one's).  ``--quick``: 3 batches of 1024 frames at N = 64.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

os.environ.setdefault("RL_WARNINGS", "0")

import torch  # noqa: E402

from trainers.config import compose_config  # noqa: E402
from trainers.ppo import PPOTrainer  # noqa: E402

CONFIGS: dict[str, list[str]] = {
    "baseline": ["collector.workers=0", "loss.compile_update=false"],
    "workers1": ["collector.workers=1", "loss.compile_update=true"],
    "workers2": ["collector.workers=2", "loss.compile_update=true"],
    "ray2": ["collector.workers=2", "collector.backend=ray", "loss.compile_update=true"],
    "entropy_plain": ["collector.workers=2", "loss.compile_update=false", "loss.entropy_coef=0.01"],
    "entropy_compiled": ["collector.workers=2", "loss.compile_update=true", "loss.entropy_coef=0.01"],
}
#: What runs without ``--configs``: the trainer's defaults against the one-core baseline.
DEFAULT_CONFIGS = ("baseline", "workers1", "workers2", "ray2")


def measure(name: str, num_envs: int, batches: int, frames_per_batch: int, controller: str) -> dict[str, float]:
    """Train ``batches`` batches in configuration ``name``; frames/s and the collection / optimisation split."""
    with tempfile.TemporaryDirectory() as tmp:
        overrides = [
            "task=traj",
            f"controller={controller}",
            f"env.num_envs={num_envs}",
            f"collector.frames_per_batch={frames_per_batch}",
            f"collector.batches={batches}",
            "logger.backend=none",
            "logger.progress=false",
            f"run_dir={tmp}",
            *CONFIGS[name],
        ]
        start = time.perf_counter()
        history = PPOTrainer(compose_config("train", overrides)).train().history
        wall = time.perf_counter() - start
    steady = history[1:]  # the first batch builds the envs and compiles the tree and the update
    collect = sum(m["collection_s"] for m in steady)
    optimise = sum(m["optimisation_s"] for m in steady)
    frames = len(steady) * frames_per_batch
    return {
        f"frames_per_s_{name}": frames / (collect + optimise),
        f"collection_frames_per_s_{name}": frames / collect,
        f"update_s_per_batch_{name}": optimise / len(steady),
        f"first_batch_s_{name}": history[0]["collection_s"] + history[0]["optimisation_s"],
        f"wall_s_{name}": wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 batches of 1024 frames at N = 64")
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--batches", type=int, default=None, help="batches per configuration (default 3; >= 2)")
    parser.add_argument("--frames-per-batch", type=int, default=None, help="default 4096 (the paper's)")
    parser.add_argument("--controller", default="rmp_vices", choices=["rmp_vices", "vices"])
    parser.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS), choices=list(CONFIGS))
    args = parser.parse_args()
    batches = args.batches or 3
    if batches < 2:
        parser.error("'--batches' must be >= 2 (the first batch is not counted)")
    frames_per_batch = args.frames_per_batch or (1024 if args.quick else 4096)
    results: dict[str, object] = {
        "task": "traj",
        "controller": args.controller,
        "num_envs": args.num_envs,
        "frames_per_batch": frames_per_batch,
        "batches": batches,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
    }
    start = time.perf_counter()
    for name in args.configs:
        if name == "ray2":
            try:
                import ray  # noqa: F401
            except ImportError:
                results["ray2"] = "skipped: ray is not installed (pip install -e '.[distributed]')"
                continue
        row = measure(name, args.num_envs, batches, frames_per_batch, args.controller)
        results.update(row)
        print(
            f"{name:16s}: {row[f'frames_per_s_{name}']:7.1f} frames/s   collection {row[f'collection_frames_per_s_{name}']:7.1f} frames/s"
            f"   update {row[f'update_s_per_batch_{name}']:6.3f} s/batch   first batch {row[f'first_batch_s_{name}']:5.1f} s",
            flush=True,
        )
    rates = {name: results[f"frames_per_s_{name}"] for name in args.configs if f"frames_per_s_{name}" in results}
    best = max(rates, key=rates.get)
    results.update(frames_per_s=rates[best], best=best, seconds=time.perf_counter() - start, torch_threads=torch.get_num_threads())
    if "baseline" in rates:
        results["frames_per_s_baseline"] = rates["baseline"]
        results["speedup_vs_baseline"] = rates[best] / rates["baseline"]
        results["update_s_per_batch_baseline"] = results["update_s_per_batch_baseline"]
    compiled = next((n for n in ("workers2", "workers1", "ray2") if n in rates), None)
    if compiled is not None:
        results["update_s_per_batch"] = results[f"update_s_per_batch_{compiled}"]
    if "entropy_plain" in rates and "entropy_compiled" in rates:
        results["entropy_update_speedup"] = results["update_s_per_batch_entropy_plain"] / results["update_s_per_batch_entropy_compiled"]
    if "ray2" in rates and "workers2" in rates:
        results["ray2_over_workers2"] = rates["ray2"] / rates["workers2"]
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in results.items()}))


if __name__ == "__main__":
    main()
