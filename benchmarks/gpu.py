"""The whole loop on one device: the trajectory task on MuJoCo Warp (:class:`envs.warp_traj.WarpTrajFollowEnv`, its
evaluation scenes with 2 spheres) under raw torques, VICES and RMP-VICES, and PPO training on it.

    python benchmarks/gpu.py [--quick] [--device cuda:0] [--worlds 1024 4096 16384 65536] [--ticks 40] [--cuda-graph]

For each world count ``N``:

* ``raw``: one env step per control tick with the torque ``τ = bias`` (gravity and Coriolis compensation, a torch op on
  the device), through TorchRL's ``EnvBase.step``;
* ``vices`` / ``rmp_vices``: the controller transform at the agent rate (:func:`rmp_torch.transforms.controlled_env`,
  5 ticks per agent step, a fixed action; RMP-VICES's tree compiled unless ``--eager``).

A "control tick per second" is one world advanced by one control tick (5 MuJoCo steps of 2 ms): ``N · ticks / s``.
Then PPO (``trainers.ppo.PPOTrainer``, ``env.backend=warp``, learner and simulator on ``--device``): agent frames per
second of whole batches (collection + GAE + update), the first batch (compilation) left out.

The floor: :func:`bytes_per_world` is MuJoCo Warp's data per world (every array of ``mjw.Data``, the pooled contact and
constraint arrays shared out); a MuJoCo step reads and writes most of it, so ``bandwidth / (substeps · bytes)`` bounds
the raw ticks per second from above.

``--quick``: warp's CPU device when there is no GPU, N = 4 and 16, 5 ticks, a 2-batch PPO run of 8 envs (a correctness
path: minutes, most of it MuJoCo Warp's kernel compilation with a cold cache).

Last line: JSON with ``device``, ``ticks_per_s_{raw,vices,rmp_vices}_n{N}``, ``ticks_per_s_raw_max``,
``ticks_per_s_rmp_vices_max``, ``rmp_vices_over_raw`` (the RMP-VICES tick's time over the raw tick's at the largest N),
``ppo_frames_per_s``, ``bytes_per_world``, ``dtype`` and the PPO config.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import tempfile
import time

os.environ.setdefault("RL_WARNINGS", "0")

import torch  # noqa: E402
import warp as wp  # noqa: E402

from envs.warp_traj import WarpTrajFollowEnv  # noqa: E402
from rmp_torch.transforms import controlled_env  # noqa: E402

TICKS_PER_AGENT_STEP = 5


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bytes_per_world(sim) -> float:
    """Bytes of MuJoCo Warp's ``Data`` (all its warp arrays, nested ones included) per world."""
    seen: set[int] = set()

    def total(obj) -> int:
        if isinstance(obj, wp.array):
            if obj.ptr in seen or obj.ptr is None:
                return 0
            seen.add(obj.ptr)
            return int(obj.capacity)
        if dataclasses.is_dataclass(obj):
            return sum(total(getattr(obj, f.name)) for f in dataclasses.fields(obj))
        return 0

    return total(sim.d) / sim.nworld


def time_raw(env: WarpTrajFollowEnv, ticks: int) -> float:
    """Seconds per control tick of all worlds under ``τ = bias``."""
    td = env.reset()
    for _ in range(2):  # warm-up
        td = env.step(td.set("action", td["robot", "bias"]))["next"]
    synchronize(env.device)
    start = time.perf_counter()
    for _ in range(ticks):
        td = env.step(td.set("action", td["robot", "bias"]))["next"]
    synchronize(env.device)
    return (time.perf_counter() - start) / ticks


def time_controller(env: WarpTrajFollowEnv, kind: str, ticks: int, compile_tree: bool) -> float:
    """Seconds per control tick of all worlds under controller ``kind`` at the agent rate."""
    kwargs = {"compile_tree": compile_tree} if kind == "rmp_vices" else {}
    agent = controlled_env(env, kind, ticks=TICKS_PER_AGENT_STEP, **kwargs)
    td = agent.reset()
    action = torch.linspace(-0.5, 0.5, agent.action_spec.shape[-1], device=env.device).expand(env.num_envs, -1)
    for _ in range(2):  # warm-up (and the tree's compilation)
        td = agent.step(td.set("action", action.clone()))["next"]
    steps = max(1, ticks // TICKS_PER_AGENT_STEP)
    synchronize(env.device)
    start = time.perf_counter()
    for _ in range(steps):
        td = agent.step(td.set("action", action.clone()))["next"]
    synchronize(env.device)
    return (time.perf_counter() - start) / (steps * TICKS_PER_AGENT_STEP)


def ppo_frames_per_s(device: str, num_envs: int, frames_per_batch: int, batches: int, mini_batch: int, compile_tree: bool) -> float:
    """Agent frames per second of whole PPO batches (the first left out) on ``env.backend=warp``."""
    from trainers.config import compose_config
    from trainers.ppo import PPOTrainer

    stamps: list[float] = []
    with tempfile.TemporaryDirectory() as run_dir:
        overrides = [
            "env.backend=warp",
            f"device={device}",
            f"env.sim_device={device}",
            f"env.num_envs={num_envs}",
            f"env.compile_tree={str(compile_tree).lower()}",
            f"collector.frames_per_batch={frames_per_batch}",
            f"collector.batches={batches}",
            f"loss.mini_batch_size={mini_batch}",
            "logger.progress=false",
            "logger.backend=none",
            f"run_dir={run_dir}",
        ]
        trainer = PPOTrainer(compose_config("train", overrides))
        start = time.perf_counter()
        trainer.train(on_batch=lambda batch, metrics: stamps.append(time.perf_counter()))
    durations = [b - a for a, b in zip([start, *stamps[:-1]], stamps)][1:]
    return frames_per_batch / statistics.median(durations)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CPU-sized: N = 4, 16; 5 ticks; a 2-batch PPO run of 8 envs")
    parser.add_argument("--device", default=None, help="cuda:0, cpu (default: cuda if present, else warp's cpu device)")
    parser.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 16384, 65536])
    parser.add_argument("--ticks", type=int, default=40, help="timed control ticks per N and controller")
    parser.add_argument("--eager", action="store_true", help="RMP-VICES's tree eager (default: compiled)")
    parser.add_argument("--cuda-graph", action="store_true", help="replay each tick's simulation as a CUDA graph (CUDA only)")
    parser.add_argument("--ppo-envs", type=int, default=4096)
    parser.add_argument("--ppo-batches", type=int, default=4)
    parser.add_argument("--no-ppo", action="store_true")
    args = parser.parse_args()
    device = args.device or ("cuda:0" if torch.cuda.is_available() else "cpu")
    steps_per_env = 16  # agent steps per env per PPO batch
    if args.quick:
        args.worlds, args.ticks, args.ppo_envs, args.ppo_batches, steps_per_env = [4, 16], 5, 8, 3, 8
        args.eager = True  # compiling the tree for two sizes would dominate a CPU correctness run
    wp.config.quiet = True
    result: dict[str, object] = {"device": device, "dtype": "float32", "cuda_graph": args.cuda_graph}
    result["cpu"] = platform.processor() or platform.machine()
    if device.startswith("cuda"):
        result["device"] = f"{device} ({torch.cuda.get_device_name(torch.device(device))})"
    for n in args.worlds:
        env = WarpTrajFollowEnv(n, device=device, seed=0, eval_obstacles=True, check_actions=False, cuda_graph=args.cuda_graph)
        result.setdefault("bytes_per_world", round(bytes_per_world(env.sim)))
        times = {"raw": time_raw(env, args.ticks)}
        times["vices"] = time_controller(env, "vices", args.ticks, compile_tree=False)
        times["rmp_vices"] = time_controller(env, "rmp_vices", args.ticks, compile_tree=not args.eager)
        for kind, seconds in times.items():
            result[f"ticks_per_s_{kind}_n{n}"] = round(n / seconds)
        result[f"rmp_vices_over_raw_n{n}"] = round(times["rmp_vices"] / times["raw"], 3)
        print(f"N={n}: " + ", ".join(f"{kind} {n / s:,.0f} ticks/s" for kind, s in times.items()), flush=True)
        del env
    largest = max(args.worlds)
    result["ticks_per_s_raw_max"] = max(result[f"ticks_per_s_raw_n{n}"] for n in args.worlds)
    result["ticks_per_s_rmp_vices_max"] = max(result[f"ticks_per_s_rmp_vices_n{n}"] for n in args.worlds)
    result["rmp_vices_over_raw"] = result[f"rmp_vices_over_raw_n{largest}"]
    if not args.no_ppo:
        frames = args.ppo_envs * steps_per_env
        mini_batch = max(64, frames // 32)
        result["ppo_frames_per_s"] = round(ppo_frames_per_s(device, args.ppo_envs, frames, args.ppo_batches, mini_batch, not args.eager))
        result["ppo_config"] = {"num_envs": args.ppo_envs, "frames_per_batch": frames, "mini_batch_size": mini_batch, "epochs": 10}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
