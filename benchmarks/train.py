"""PPO training throughput: trajectory following with RMP-VICES at the default config (configs/train.yaml).

Runs the real trainer (``trainers.ppo.PPOTrainer``: env build, ``Collector``, GAE, ``ClipPPOLoss`` updates)
for a few batches in a temporary run directory (no logger, no progress bar) and splits the time of each
batch into collection (env + controller + policy, the collector's iteration) and optimisation (10 epochs of
GAE + mini-batch updates).  The first batch of a run also pays for building the env and compiling the RMP
tree (``env.compile_tree``, seconds), which a 367-batch run pays once: the throughput figures are those of
the later batches (steady state), the first batch's time is reported apart.

    python benchmarks/train.py [--quick] [--num-envs 16 32 64] [--batches 3] [--frames-per-batch 4096]

Last line: JSON with ``frames_per_s`` (agent frames / (collection + optimisation) wall seconds over the
batches after the first, the fastest N), ``frames_per_cpu_s`` (the same frames / process CPU seconds: robust
when other jobs share the cores, as the trainer runs one torch thread), ``collection_frames_per_s``,
``optimisation_s_per_batch``, ``first_batch_s``, ``num_envs`` (the fastest N) and the same numbers per N
(``frames_per_s_n{N}``, …).  ``--quick``: 3 batches of 1024 frames at N = 64 (< 60 s with a warm compile cache).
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


def measure(num_envs: int, batches: int, frames_per_batch: int, controller: str, compile_tree: bool = True) -> dict[str, float]:
    """Train ``batches`` batches at ``num_envs``; frames/s and the collection / optimisation split."""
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
            f"env.compile_tree={str(compile_tree).lower()}",
        ]
        trainer = PPOTrainer(compose_config("train", overrides))
        cpu_marks = [time.process_time()]
        start = time.perf_counter()
        history = trainer.train(on_batch=lambda batch, metrics: cpu_marks.append(time.process_time())).history
        wall = time.perf_counter() - start
    steady = history[1:]  # the first batch builds the env and compiles the tree
    collect = sum(m["collection_s"] for m in steady)
    optimise = sum(m["optimisation_s"] for m in steady)
    frames = len(steady) * frames_per_batch
    return {
        f"frames_per_s_n{num_envs}": frames / (collect + optimise),
        f"frames_per_cpu_s_n{num_envs}": frames / (cpu_marks[-1] - cpu_marks[1]),
        f"collection_frames_per_s_n{num_envs}": frames / collect,
        f"optimisation_s_per_batch_n{num_envs}": optimise / len(steady),
        f"first_batch_s_n{num_envs}": history[0]["collection_s"] + history[0]["optimisation_s"],
        f"wall_s_n{num_envs}": wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 batches of 1024 frames at N = 64 (under a minute)")
    parser.add_argument("--num-envs", type=int, nargs="+", default=None, help="N values to compare (default 16 32 64)")
    parser.add_argument("--batches", type=int, default=None, help="batches per N (default 3; >= 2: the first is not counted)")
    parser.add_argument("--frames-per-batch", type=int, default=None, help="default 4096 (the paper's)")
    parser.add_argument("--controller", default="rmp_vices", choices=["rmp_vices", "vices"])
    parser.add_argument("--eager-baseline", action="store_true", help="also run N = the fastest with env.compile_tree=false")
    args = parser.parse_args()
    sizes = args.num_envs or ([64] if args.quick else [16, 32, 64])
    batches = args.batches or 3
    if batches < 2:
        parser.error("'--batches' must be >= 2 (the first batch is not counted)")
    frames_per_batch = args.frames_per_batch or (1024 if args.quick else 4096)
    results: dict[str, object] = {
        "task": "traj",
        "controller": args.controller,
        "frames_per_batch": frames_per_batch,
        "batches": batches,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
    }
    start = time.perf_counter()
    for n in sizes:
        row = measure(n, batches, frames_per_batch, args.controller)
        results.update(row)
        print(
            f"N={n:3d}: {row[f'frames_per_s_n{n}']:7.1f} frames/s   collection {row[f'collection_frames_per_s_n{n}']:7.1f} frames/s"
            f"   optimisation {row[f'optimisation_s_per_batch_n{n}']:6.2f} s/batch   CPU-time {row[f'frames_per_cpu_s_n{n}']:7.1f} frames/s"
            f"   first batch {row[f'first_batch_s_n{n}']:5.1f} s"
        )
    best = max(sizes, key=lambda n: results[f"frames_per_s_n{n}"])
    results.update(
        num_envs=best,
        frames_per_s=results[f"frames_per_s_n{best}"],
        frames_per_cpu_s=results[f"frames_per_cpu_s_n{best}"],
        first_batch_s=results[f"first_batch_s_n{best}"],
        collection_frames_per_s=results[f"collection_frames_per_s_n{best}"],
        optimisation_s_per_batch=results[f"optimisation_s_per_batch_n{best}"],
        seconds=time.perf_counter() - start,
        torch_threads=torch.get_num_threads(),  # as the trainer set it (configs/train.yaml: torch_threads)
    )
    if args.eager_baseline:
        eager = measure(best, batches, frames_per_batch, args.controller, compile_tree=False)
        results["frames_per_s_eager"] = eager[f"frames_per_s_n{best}"]
        results["collection_frames_per_s_eager"] = eager[f"collection_frames_per_s_n{best}"]
        results["compiled_over_eager_frames_per_s"] = results["frames_per_s"] / results["frames_per_s_eager"]
        eager_fps, eager_collect = results["frames_per_s_eager"], results["collection_frames_per_s_eager"]
        print(f"eager tree: {eager_fps:7.1f} frames/s   collection {eager_collect:7.1f} frames/s")
    print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in results.items()}))


if __name__ == "__main__":
    main()
