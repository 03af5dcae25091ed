"""Where PPO batches are collected: in the trainer's process, in K worker processes, or on a Ray cluster.

``collector.workers`` (``K``) and ``collector.backend`` choose:

* ``workers=0`` — one TorchRL ``Collector`` in the trainer's process, rebuilt with a fresh env every checkpoint
  segment (``trainers/ppo.py``); one core.
* ``workers=K >= 1, backend=local`` — TorchRL's ``MultiSyncCollector``: K processes, each with its own batched env
  of ``env.num_envs / K`` simulations, its controller transform (the compiled RMP tree is built once per process;
  the inductor cache on disk is shared) and a CPU copy of the policy, one torch thread each.
* ``workers=K, backend=ray`` — TorchRL's ``RayCollector``: the same K workers as Ray actors (1 CPU each), on a
  local Ray instance or, with ``collector.ray_address``, on a running cluster.

**On-policy.**  Both worker backends are synchronous: a batch is ``K`` sub-batches ``[N/K, T]`` collected at the
same time with the weights of the latest update (:meth:`WorkerCollector.next_batch` sends the weights first, and
no worker steps while the learner updates), concatenated along the env dimension into ``[N, T]``: worker ``w``'s
envs are rows ``w N/K … (w+1) N/K − 1``.  There is no policy lag.

**Seeds.**  The workers live for the whole run.  At the start of checkpoint segment ``s`` of run ``seed``, worker
``w`` gets seed :func:`worker_seed` ``(seed, s, w)`` for its envs' scene streams and for its process's torch /
numpy RNGs (the policy's exploration noise), loads its observation-normalisation statistics, and resets all its
envs.  So a batch depends only on (seed, K, segment, the weights, the statistics), whatever backend runs it, and
a run resumed at a segment boundary continues exactly.

**Observation statistics.**  Each worker normalises with its own running statistics (``FiniteVecNorm`` in its env,
updated by its own envs), so collection needs no cross-process traffic; the checkpoint stores the K states
(for resume) and their merge (:func:`merge_norm_states`, for evaluation and deployment).
"""

from __future__ import annotations

import os
import random
from collections.abc import Iterator, Mapping, Sequence
from copy import deepcopy
from functools import partial
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import Transform, TransformedEnv

from trainers.config import ConfigError
from trainers.environment import make_env, obs_norm

#: Fewest envs per worker ``workers=auto`` gives a worker: below this the batched tree's per-call cost dominates.
MIN_ENVS_PER_WORKER = 16
BACKENDS = ("local", "ray")


def available_cores() -> int:
    """Cores this process may run on (the affinity mask where the OS has one, else the CPU count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def resolve_workers(cfg: DictConfig, cores: int | None = None) -> int:
    """``collector.workers`` as a number: ``auto`` is the most workers, at most one per core, that divide
    ``env.num_envs`` with at least :data:`MIN_ENVS_PER_WORKER` envs each (``0`` — in-process — on one core)."""
    value = cfg.collector.get("workers", 0)
    if value != "auto":
        return int(value)
    if cfg.env.get("backend", "mujoco") == "warp":  # the worlds are one batch on one device: no worker processes
        return 0
    cores = available_cores() if cores is None else cores
    num_envs = int(cfg.env.num_envs)
    if cores < 2:
        return 0
    candidates = [k for k in range(1, cores + 1) if num_envs % k == 0 and num_envs // k >= MIN_ENVS_PER_WORKER]
    return max(candidates) if candidates else 0


def validate_collector_config(cfg: DictConfig) -> None:
    """``collector.workers`` / ``backend`` / ``ray_address`` and ``device``; raises :class:`ConfigError` naming the field."""
    workers = cfg.collector.get("workers", 0)
    if workers != "auto" and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise ConfigError(f"'collector.workers' must be auto or a non-negative integer, got {workers!r}")
    backend = cfg.collector.get("backend", "local")
    if backend not in BACKENDS:
        raise ConfigError(f"'collector.backend' must be one of {list(BACKENDS)}, got {backend!r}")
    k = resolve_workers(cfg)
    if backend == "ray" and k < 1:
        raise ConfigError(f"'collector.backend=ray' needs 'collector.workers' >= 1, got {workers!r}")
    if k and int(cfg.env.num_envs) % k:
        raise ConfigError(f"'env.num_envs' ({cfg.env.num_envs}) must be a multiple of 'collector.workers' ({k})")
    address = cfg.collector.get("ray_address", None)
    if address is not None and not isinstance(address, str):
        raise ConfigError(f"'collector.ray_address' must be null or a Ray address string, got {address!r}")
    device = cfg.get("device", "cpu")
    try:
        torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise ConfigError(f"'device' must be a torch device such as cpu or cuda, got {device!r}") from err


def worker_seed(seed: int, segment: int, worker: int) -> int:
    """Seed of worker ``worker`` in checkpoint segment ``segment`` of run ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(seed), int(segment), int(worker)]).generate_state(1)[0])


class ProcessRNG(Transform):
    """Identity transform through which a collector worker's process-global RNGs are seeded (:meth:`seed`).

    The policy's exploration noise draws from the torch RNG of the process the policy runs in; TorchRL's collectors
    reach a worker's env by attribute path (``cascade_execute``), so the env carries this handle.
    """

    def seed(self, seed: int) -> None:
        torch.manual_seed(seed)
        np.random.seed(seed % 2**32)  # noqa: NPY002 -- libraries may draw from the global numpy RNG
        random.seed(seed)


def make_worker_env(cfg: Mapping[str, Any], num_envs: int) -> TransformedEnv:
    """A worker's env: :func:`trainers.environment.make_env` of ``cfg`` with ``num_envs`` envs and a
    :class:`ProcessRNG`, on one torch thread.  Module-level and fed a plain dict so it pickles to any worker."""
    torch.set_num_threads(1)  # one core per worker: K workers on K cores
    env = make_env(OmegaConf.create(dict(cfg)), num_envs=num_envs, seed=0)  # re-seeded at every segment start
    env.append_transform(ProcessRNG())
    return env


def merge_norm_states(states: Sequence[Mapping[str, Any]], decay: float) -> dict[str, Any]:
    """One ``VecNormV2`` state from K workers' states (each an EMA of its own envs' observations).

    ``VecNormV2`` keeps bias-uncorrected EMAs ``loc = (1 − d^c) E[x]``, ``var = (1 − d^c) E[x²]`` over ``c`` samples.
    The merge de-biases each worker's moments with its own count, averages them weighted by count, and re-biases
    with the total count: exact when the workers' streams have equal moments, and equal to the state itself for
    ``K = 1``.
    """
    if len(states) == 1:
        return deepcopy(dict(states[0]))
    extras = [dict(s["_extra_state"]) for s in states]
    out = deepcopy(dict(states[0]))
    merged = out["_extra_state"]
    for key in extras[0]:
        if not key.startswith("count"):
            continue
        suffix = key[len("count") :]
        counts = torch.stack([e[key].double() for e in extras])  # [K, *S] (one count per statistic)
        total = counts.sum(0)
        for moment in ("loc", "var"):
            values = torch.stack([e[moment + suffix].double() for e in extras])  # [K, *S, D]
            c = counts.reshape(counts.shape + (1,) * (values.ndim - counts.ndim))
            debiased = values / (1 - decay**c) if decay < 1 else values
            mean = (c / c.sum(0) * debiased).sum(0)
            rebias = 1 - decay ** c.sum(0) if decay < 1 else 1.0
            merged[moment + suffix] = (mean * rebias).to(extras[0][moment + suffix].dtype)
        merged[key] = total.reshape(extras[0][key].shape).to(extras[0][key].dtype)
    return out


def _cpu_policy(actor: torch.nn.Module) -> torch.nn.Module:
    """A CPU copy of the learner's actor for the workers (the learner itself when it is on the CPU)."""
    device = next(actor.parameters()).device
    return actor if device.type == "cpu" else deepcopy(actor).to("cpu")


class WorkerCollector:
    """K persistent collector workers (TorchRL ``MultiSyncCollector`` or ``RayCollector``); module docstring.

    Args:
        cfg: the run's (pinned) config.
        actor: the learner's actor (any device); the workers run a CPU copy synced before every batch.
        workers: K.
        total_frames: frames the run still collects (the collector's budget).
    """

    def __init__(self, cfg: DictConfig, actor: torch.nn.Module, workers: int, total_frames: int) -> None:
        self.cfg = cfg
        self.workers = workers
        self.actor = actor
        self.backend = str(cfg.collector.get("backend", "local"))
        num_envs = int(cfg.env.num_envs) // workers
        probe = make_env(cfg, num_envs=1, seed=0, episode_steps=1, backend="mujoco")  # where the statistics sit in the transforms
        self._norm_index = list(probe.transform).index(obs_norm(probe))
        self._rng_index = len(list(probe.transform))  # make_worker_env appends ProcessRNG last
        probe.close()
        factory = partial(make_worker_env, OmegaConf.to_container(cfg, resolve=True), num_envs)
        self._policy = _cpu_policy(actor)
        frames_per_batch = int(cfg.collector.frames_per_batch)
        if self.backend == "ray":
            self.collector = _ray_collector(cfg, factory, self._policy, workers, frames_per_batch, total_frames)
        else:
            from torchrl.collectors import MultiSyncCollector
            from torchrl.weight_update import SharedMemWeightSyncScheme

            self.collector = MultiSyncCollector(
                [factory] * workers,
                self._policy,
                frames_per_batch=frames_per_batch,
                total_frames=total_frames,
                cat_results=0,  # [N/K, T] per worker -> [N, T]: the in-process layout
                num_threads=int(cfg.torch_threads) if cfg.torch_threads is not None else None,
                auto_register_policy_transforms=False,
                # atomic: each worker keeps its own copy and sees new weights only at update_policy_weights_(),
                # never a half-written optimiser step
                weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
                use_buffers=True,
            )
        self._iterator: Iterator[TensorDictBase] | None = None

    def _call(self, path: str, per_worker_args: Sequence[tuple] | None = None) -> list[Any]:
        return self.collector.map_fn(path, per_worker_args)

    def start_segment(self, segment: int, norm_states: Sequence[Mapping[str, Any]] | None) -> None:
        """Seed every worker for ``segment``, load its normalisation statistics (if any) and reset its envs."""
        seeds = [(worker_seed(int(self.cfg.seed), segment, w),) for w in range(self.workers)]
        self._call("env.set_seed", seeds)
        self._call(f"env.transform[{self._rng_index}].seed", seeds)
        if norm_states is not None:
            if len(norm_states) != self.workers:
                raise ConfigError(
                    f"'collector.workers' is {self.workers} but the checkpoint holds statistics of {len(norm_states)} workers"
                )
            self._call(f"env.transform[{self._norm_index}].load_state_dict", [(dict(s),) for s in norm_states])
        self._call("reset")

    def next_batch(self) -> TensorDictBase:
        """The next batch ``[N, T]``, collected with the actor's current weights."""
        if self._policy is not self.actor:  # a GPU learner: copy its weights into the workers' CPU policy
            TensorDict.from_module(self._policy).data.update_(TensorDict.from_module(self.actor).data.to("cpu"))
        self.collector.update_policy_weights_(self._policy)
        if self._iterator is None:
            self._iterator = iter(self.collector)
        data = next(self._iterator)
        if self.backend == "ray" and data.ndim == 3:  # RayCollector stacks the workers: [K, N/K, T]
            data = data.reshape(-1, data.shape[-1])
        return data

    def norm_states(self) -> list[dict[str, Any]]:
        """The K workers' observation-normalisation states (CPU tensors, copied out of the workers)."""
        states = self._call(f"env.transform[{self._norm_index}].state_dict")
        return [_clone(s) for s in states]

    def shutdown(self) -> None:
        self.collector.shutdown()


def _clone(state: Any) -> Any:
    """Deep copy of a state dict received from a worker (its tensors may live in shared memory)."""
    if isinstance(state, torch.Tensor):
        return state.clone()
    if isinstance(state, Mapping):
        return type(state)((key, _clone(value)) for key, value in state.items())
    return deepcopy(state)


def _ray_collector(cfg: DictConfig, factory, policy: torch.nn.Module, workers: int, frames_per_batch: int, total_frames: int):
    try:
        import ray  # noqa: F401
        from torchrl.collectors.distributed import RayCollector
    except ImportError as err:
        raise ConfigError("'collector.backend=ray' needs Ray: pip install -e \".[distributed]\"") from err
    address = cfg.collector.get("ray_address", None)
    init = {"address": address} if address else {"num_cpus": max(workers, available_cores())}
    init.update(ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
    per_worker = {"num_cpus": 1, "num_gpus": 0, "memory": int(float(cfg.collector.get("ray_memory_gb", 2.0)) * 1024**3)}
    return RayCollector(
        [factory] * workers,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        sync=True,  # every worker's sub-batch with the same weights: on-policy
        ray_init_config=init,
        remote_configs=per_worker,
        collector_kwargs={"auto_register_policy_transforms": False},
    )
