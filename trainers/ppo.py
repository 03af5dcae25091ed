"""PPO training of a VICES / RMP-VICES agent with TorchRL (``rmp-vices train``).

The loop follows TorchRL's MuJoCo PPO recipe (pytorch/rl, sota-implementations/ppo/ppo_mujoco.py; the
numbers are in ``configs/train.yaml``): a ``Collector`` gathers ``frames_per_batch`` agent steps
(``[N, frames_per_batch / N]``); for each of ``ppo_epochs`` epochs ``GAE`` recomputes advantages with the
current critic and the batch is cut into shuffled mini-batches (a fresh ``torch.randperm`` per epoch, as the
recipe's ``SamplerWithoutReplacement``) for ``ClipPPOLoss``; the learning rate decays linearly over all updates.
One Adam holds actor and critic (they share no parameter, so this is the recipe's two Adams).

**Segments and exact resume.** Training runs in *segments* of ``checkpoint.every`` batches.  Each
segment builds a fresh env (seeded from ``(seed, segment)``, reset), loads the observation-normalisation
statistics carried over from the previous segment, and runs a fresh ``Collector`` for the segment's
batches; a checkpoint is written at the end of every segment (model, optimiser, normalisation
statistics, RNG states, counters).  A resumed run starts at the next segment exactly like the
uninterrupted run does — same env seed, same reset, same RNG states — so both end with identical
parameters (``tests/test_trainer.py``).  The price: episodes are cut at segment boundaries (bootstrapped
by GAE, not marked done); ``checkpoint.every=auto`` (the default) makes a segment one episode of every env
(16 batches with 64 envs and 4096 frames per batch), so nothing is cut, and at most 2^18 frames, so a kill loses
at most that much work.  A checkpoint inside a segment would need the envs' own state (MuJoCo data, task state,
RNGs, the collector's carried observation) for an exact resume; checkpoints hold none, so they fall on segment
boundaries only.

**Collector workers.**  With ``collector.workers = K >= 1`` (the default ``auto``: one per core) the envs live in K
TorchRL collector processes (or Ray actors) for the whole run instead; each segment re-seeds and resets them
(``trainers/collectors.py``), so the segment contract above holds unchanged and a resumed run with the same K
continues exactly.  The update itself is :mod:`trainers.update` (``loss.compile_update``).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from trainers.checkpoint import (
    CheckpointError,
    load_checkpoint,
    remove_partial_writes,
    resumable_checkpoints,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from trainers.collectors import WorkerCollector, merge_norm_states, resolve_workers
from trainers.config import (
    INVERSE_DYNAMICS,
    ConfigError,
    controller_kind,
    pin_checkpoint_every,
    pin_tree_options,
    pin_workers,
    robot_name,
    run_dir,
    total_batches,
    upgrade_run_config,
    validate_train_config,
)
from trainers.environment import make_env, obs_norm
from trainers.logs import make_logger, truncate_csv_logs
from trainers.metrics import batch_metrics
from trainers.models import build_actor, make_critic
from trainers.update import CompiledUpdate, PlainUpdate, UpdateSettings, make_optimizer

#: Config fields a resumed run may change (budget and bookkeeping); any other difference is an error.
#: (``env.compile_tree`` and ``loss.compile_update`` change only the speed: the compiled tree and update compute the
#: eager ones' values to rounding; the backend runs the same workers with the same seeds (trainers/collectors.py);
#: ``task.tree_options`` reaches the tree only through the pinned ``tree_options``, which must match.)
RESUMABLE_CHANGES = (
    "collector.batches",
    "collector.total_frames",
    "logger",
    "resume",
    "output_dir",
    "run_dir",
    "checkpoint.keep",
    "env.compile_tree",
    "task.tree_options",
    "loss.compile_update",
    "collector.backend",
    "collector.ray_address",
    "collector.ray_memory_gb",
)
#: Keys the PPO update reads from a collected batch for the MLP actor (the rest — robot state, scene — is dropped
#: early); :func:`ppo_keys` adds the actor's and critic's other inputs (the structured actor's robot state and scene).
PPO_KEYS = (
    "observation",
    "action",
    "action_log_prob",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)

NestedKey = str | tuple[str, ...]


def ppo_keys(actor: torch.nn.Module, critic: torch.nn.Module) -> tuple[NestedKey, ...]:
    """:data:`PPO_KEYS` plus the actor's and critic's ``in_keys`` (re-evaluated on the stored states by the loss)
    and the critic's at ``"next"`` (GAE's bootstrap value).  For the MLP actor and critic this is :data:`PPO_KEYS`."""
    keys: list[NestedKey] = list(PPO_KEYS)
    for key in [*actor.in_keys, *critic.in_keys, *[("next", *_as_tuple(k)) for k in critic.in_keys]]:
        key = key if isinstance(key, str) else tuple(key)
        if key not in keys:
            keys.append(key)
    return tuple(keys)


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def segment_seed(seed: int, segment: int) -> int:
    """Env seed of training segment ``segment`` of run ``seed`` (independent streams per segment)."""
    return int(np.random.SeedSequence([int(seed), int(segment)]).generate_state(1)[0])


@dataclass
class TrainState:
    """Progress counters of a run (checkpointed)."""

    batch: int = 0  # batches done
    frames: int = 0  # agent frames collected (the logger's step)
    updates: int = 0  # optimiser steps (drives the learning-rate decay)
    history: list[dict[str, float]] = field(default_factory=list)  # metrics of the batches run in this process


class PPOTrainer:
    """Actor, critic, loss and optimiser of a config, and the segment loop; see the module docstring.

    Args:
        cfg: a composed ``configs/train.yaml`` (validated here).
        directory: the run directory (default :func:`trainers.config.run_dir`); checkpoints go to
            ``{directory}/checkpoints``, logs to ``{directory}/logs``.
    """

    def __init__(self, cfg: DictConfig, directory: str | Path | None = None) -> None:
        validate_train_config(cfg)
        # the run records the tree it trains with (trainers/config.py, "Pinned tree options") and its worker count
        # (``auto`` resolved for this machine; a resumed run keeps its checkpoint's, see load_state_dict)
        self._workers_auto = cfg.collector.get("workers", 0) == "auto"
        self._every_auto = cfg.checkpoint.every == "auto"  # likewise: a resumed run keeps its segments
        cfg = pin_workers(pin_checkpoint_every(pin_tree_options(cfg)), resolve_workers(cfg))
        self.cfg = cfg
        self.device = torch.device(cfg.get("device", "cpu"))
        self.dir = Path(directory) if directory is not None else run_dir(cfg)
        self.batches = total_batches(cfg)
        self.frames_per_batch = int(cfg.collector.frames_per_batch)
        self.num_minibatches = self.frames_per_batch // int(cfg.loss.mini_batch_size)
        self.total_updates = self.batches * int(cfg.loss.ppo_epochs) * self.num_minibatches

        if cfg.torch_threads is not None:  # see configs/train.yaml: 1 avoids OpenMP stalls on a shared machine
            torch.set_num_threads(int(cfg.torch_threads))
        torch.manual_seed(int(cfg.seed))  # network init; later draws follow the checkpointed RNG state
        np.random.seed(int(cfg.seed) % 2**32)  # noqa: NPY002 -- for libraries that draw from the global numpy RNG
        spec_env = make_env(cfg, num_envs=1, seed=0, episode_steps=1, backend="mujoco")  # specs only (the backends' agree)
        obs_size = spec_env.observation_spec["observation"].shape[-1]
        self.actor = build_actor(cfg, spec_env).to(self.device)
        self.critic = make_critic(obs_size, cfg.model).to(self.device)
        spec_env.close()
        self.ppo_keys = ppo_keys(self.actor, self.critic)
        self.advantage = GAE(gamma=float(cfg.loss.gamma), lmbda=float(cfg.loss.gae_lambda), value_network=self.critic, average_gae=False)
        self.loss = ClipPPOLoss(
            self.actor,
            self.critic,
            clip_epsilon=float(cfg.loss.clip_epsilon),
            # an entropy coefficient of 0 (recipe) makes the TanhNormal's Monte-Carlo entropy estimate wasted work
            entropy_bonus=float(cfg.loss.entropy_coef) > 0,
            entropy_coeff=float(cfg.loss.entropy_coef),
            critic_coeff=float(cfg.loss.critic_coef),
            loss_critic_type=str(cfg.loss.loss_critic_type),
            normalize_advantage=bool(cfg.loss.normalize_advantage),
            # the loss calls actor and critic as modules: no target networks here, so the functional parameter
            # copies (swapped into the modules on every call, ~15 % of an update's time) buy nothing
            functional=False,
        )
        # trainable parameters only: the structured actor's RMP tree holds constants as frozen parameters
        # (for the MLP actor every parameter is trainable, so the list, and the optimiser's state, are as before)
        params = [p for p in [*self.actor.parameters(), *self.critic.parameters()] if p.requires_grad]
        # the compiled update where it computes the plain one's values (trainers/update.py)
        compiled = bool(cfg.loss.get("compile_update", False)) and controller_kind(cfg) != INVERSE_DYNAMICS
        self.optim = make_optimizer(params, float(cfg.optim.lr), float(cfg.optim.eps), float(cfg.optim.weight_decay), fused=compiled)
        settings = UpdateSettings(
            epochs=int(cfg.loss.ppo_epochs),
            mini_batch_size=int(cfg.loss.mini_batch_size),
            lr=float(cfg.optim.lr),
            clip_epsilon=float(cfg.loss.clip_epsilon),
            anneal_lr=bool(cfg.optim.anneal_lr),
            anneal_clip=bool(cfg.loss.anneal_clip_epsilon),
            max_grad_norm=None if cfg.optim.max_grad_norm is None else float(cfg.optim.max_grad_norm),
            total_updates=self.total_updates,
        )
        self.updater = (CompiledUpdate if compiled else PlainUpdate)(self.loss, self.optim, self.advantage, settings)
        self.obs_norm_state: dict[str, Any] | None = None  # the statistics evaluation uses (merged over workers)
        self.obs_norm_workers: list[dict[str, Any]] | None = None  # per worker, for resume (workers >= 1)
        self.state = TrainState()
        self.logger = None
        self._last_reward = math.nan  # latest finished episode's return, for the progress bar

    # ---- state -----------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything :meth:`load_state_dict` needs to continue exactly (see trainers/checkpoint.py)."""
        return {
            "cfg": OmegaConf.to_container(self.cfg, resolve=True),
            "batch": self.state.batch,
            "frames": self.state.frames,
            "updates": self.state.updates,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "optim": self.optim.state_dict(),
            "obs_norm": self.obs_norm_state,
            "obs_norm_workers": self.obs_norm_workers,
            "rng": rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint of a run with the same config (up to :data:`RESUMABLE_CHANGES`)."""
        saved = upgrade_run_config(OmegaConf.create(state["cfg"]))
        if self._workers_auto:  # workers=auto resumes with the run's own count (its seeds depend on it)
            self.cfg = pin_workers(self.cfg, int(saved.collector.workers))
        if self._every_auto:
            self.cfg = pin_checkpoint_every(self.cfg, int(saved.checkpoint.every))
        check_resumable(saved, self.cfg)
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.optim.load_state_dict(state["optim"])
        self.obs_norm_state = state["obs_norm"]
        self.obs_norm_workers = state.get("obs_norm_workers")
        self.state = TrainState(batch=int(state["batch"]), frames=int(state["frames"]), updates=int(state["updates"]))
        set_rng_state(state["rng"])

    def initialise_from(self, path: str | Path) -> None:
        """Start this fresh run from another run's checkpoint (``init_from``): its actor and critic weights and its
        observation statistics; the optimiser, the counters and the RNG states stay this run's own.

        Raises:
            ConfigError: no readable checkpoint at ``path``, or one of another task, controller, arm or network
                shape (the field named).
        """
        try:
            state = load_checkpoint(path)
        except (FileNotFoundError, CheckpointError) as err:
            raise ConfigError(f"'init_from': {err}") from err
        source = upgrade_run_config(OmegaConf.create(state["cfg"]))
        for key in _INIT_MATCHES:
            if key == "robot":  # robot_name: a run from before the arm was a setting trained the Jaco
                theirs, ours = robot_name(source), robot_name(self.cfg)
            else:
                theirs, ours = OmegaConf.select(source, key, default=None), OmegaConf.select(self.cfg, key, default=None)
            if theirs != ours:
                raise ConfigError(f"'init_from': {path} was trained with {key}={theirs!r}, this run has {ours!r}")
        for name, module in (("actor", self.actor), ("critic", self.critic)):
            try:
                module.load_state_dict(state[name])
            except RuntimeError as err:  # missing / unexpected entries or other shapes
                raise ConfigError(f"'init_from': the {name} of {path} does not fit this run's {name}: {err}") from err
        self.obs_norm_state = state["obs_norm"]
        if self.workers:
            # each worker's own statistics where the source ran as many workers; else each starts from their merge
            theirs = state.get("obs_norm_workers")
            fits = theirs is not None and len(theirs) == self.workers
            self.obs_norm_workers = list(theirs) if fits else [state["obs_norm"]] * self.workers

    def maybe_resume(self) -> bool:
        """Load the run's newest intact checkpoint according to ``cfg.resume``; True if one was loaded.

        ``last.pt`` first; if it is unreadable (truncated, overwritten), the newest numbered checkpoint that loads,
        with a warning naming both.  ``*.tmp`` leftovers of a run killed while saving are removed."""
        directory = self.dir / "checkpoints"
        if self.cfg.resume == "never":
            return False
        remove_partial_writes(directory)
        candidates = resumable_checkpoints(directory)
        if not candidates:
            if self.cfg.resume == "always":
                raise FileNotFoundError(f"resume=always but there is no checkpoint in {directory}")
            return False
        errors: list[str] = []
        for path in candidates:
            try:
                state = load_checkpoint(path)
            except CheckpointError as err:
                errors.append(str(err))
                continue
            if errors:
                warnings.warn(f"resuming from {path.name}: {'; '.join(errors)}", stacklevel=2)
            self.load_state_dict(state)
            return True
        raise CheckpointError(f"no intact checkpoint in {directory}: {'; '.join(errors)}")

    # ---- PPO -------------------------------------------------------------------------------------
    def compute_advantage(self, data: TensorDictBase) -> TensorDictBase:
        """Write ``"advantage"`` and ``"value_target"`` ``[N, T, 1]`` into ``data [N, T]`` (GAE, current critic)."""
        with torch.no_grad():
            return self.advantage(data)

    def update(self, data: TensorDictBase) -> dict[str, float]:
        """``ppo_epochs`` epochs of clipped-PPO mini-batch updates on one batch ``[N, T]``; mean losses
        (trainers/update.py: the plain or the compiled implementation of the same update)."""
        data = data.select(*self.ppo_keys)
        if data.device != self.device:
            data = data.to(self.device)
        losses, self.state.updates = self.updater(data, self.state.updates)
        check_finite_training(losses, [("actor", self.actor), ("critic", self.critic)], self.state.batch + 1)
        return losses

    # ---- the loop --------------------------------------------------------------------------------
    def _log(self, metrics: dict[str, float]) -> None:
        if self.logger is not None:
            for key, value in metrics.items():
                self.logger.log_scalar(f"train/{key}", value, step=self.state.frames)

    @property
    def workers(self) -> int:
        """Collector worker processes (``collector.workers`` resolved; 0: collection in this process)."""
        return int(self.cfg.collector.workers)

    def train(self, on_batch: Callable[[int, dict[str, float]], None] | None = None) -> TrainState:
        """Run (or continue) training to ``total_batches(cfg)``; returns the counters and this process's metrics.

        ``on_batch(batch_index, metrics)`` is called after each batch's update and logging (a test uses it
        to kill a run mid-segment).
        """
        self.dir.mkdir(parents=True, exist_ok=True)
        resumed = self.maybe_resume()
        if not resumed and self.cfg.get("init_from", None):
            self.initialise_from(self.cfg.init_from)
        # the logs describe the parameters being trained: rows a killed run logged after its last checkpoint (all of
        # them, when it was killed before its first) are dropped, so each step appears once
        truncate_csv_logs(self.dir, self.state.frames)
        if not resumed:
            OmegaConf.save(self.cfg, self.dir / "config.yaml")
        cfg = self.cfg  # after the resume: workers=auto adopts the checkpoint's count
        self.logger = make_logger(cfg.logger.backend, self.dir)
        every = int(cfg.checkpoint.every)
        bar = _progress(cfg, self.batches * self.frames_per_batch, self.state.frames)
        workers = None
        if self.workers and self.state.batch < self.batches:
            remaining = (self.batches - self.state.batch) * self.frames_per_batch
            workers = WorkerCollector(cfg, self.actor, self.workers, total_frames=remaining)
        try:
            while self.state.batch < self.batches:
                segment = self.state.batch // every
                n = min((segment + 1) * every, self.batches) - self.state.batch
                if workers is None:
                    self._run_segment(segment, n, bar, on_batch)
                else:
                    self._run_worker_segment(workers, segment, n, bar, on_batch)
                save_checkpoint(self.state_dict(), self.dir / "checkpoints", int(cfg.checkpoint.keep))
        finally:
            if workers is not None:
                workers.shutdown()
            if bar is not None:
                bar.close()
        return self.state

    def _train_on(self, data: TensorDictBase, collect_s: float, bar, on_batch) -> None:
        """Update on one collected batch, then count, log and report it."""
        metrics = batch_metrics(data)
        start = time.perf_counter()
        losses = self.update(data)
        optim_s = time.perf_counter() - start
        self.state.batch += 1
        self.state.frames += data.numel()
        metrics.update(losses)
        metrics.update(
            collection_s=collect_s,
            optimisation_s=optim_s,
            collection_frames_per_s=data.numel() / max(collect_s, 1e-9),
            frames_per_s=data.numel() / max(collect_s + optim_s, 1e-9),
        )
        self._log(metrics)
        self.state.history.append(metrics)
        self._last_reward = metrics.get("reward", self._last_reward)
        if bar is not None:
            bar.update(data.numel())
            bar.set_postfix(_postfix(metrics, self._last_reward), refresh=False)
        if on_batch is not None:
            on_batch(self.state.batch, metrics)

    def _run_worker_segment(self, workers: WorkerCollector, segment: int, n_batches: int, bar, on_batch) -> None:
        """One checkpoint segment on the persistent workers (trainers/collectors.py: seeds, statistics)."""
        workers.start_segment(segment, self.obs_norm_workers)
        for _ in range(n_batches):
            start = time.perf_counter()
            data = workers.next_batch()
            self._train_on(data, time.perf_counter() - start, bar, on_batch)
        self.obs_norm_workers = workers.norm_states()
        self.obs_norm_state = merge_norm_states(self.obs_norm_workers, float(self.cfg.obs_norm.decay))

    def _run_segment(self, segment: int, n_batches: int, bar, on_batch) -> None:
        cfg = self.cfg
        env = make_env(cfg, num_envs=int(cfg.env.num_envs), seed=segment_seed(int(cfg.seed), segment))
        norm = obs_norm(env)
        if self.obs_norm_state is not None:
            norm.load_state_dict(self.obs_norm_state)
        env_device = env.device if env.device is not None else torch.device("cpu")
        devices = {}
        if self.device != env_device or self.device.type != "cpu":
            devices = {"policy_device": self.device, "env_device": env_device, "storing_device": self.device}
        collector = Collector(
            env,
            self.actor,
            frames_per_batch=self.frames_per_batch,
            total_frames=n_batches * self.frames_per_batch,
            auto_register_policy_transforms=False,
            **devices,
        )
        try:
            start = time.perf_counter()
            for data in collector:
                self._train_on(data, time.perf_counter() - start, bar, on_batch)
                start = time.perf_counter()
        finally:
            collector.shutdown()
        self.obs_norm_state = norm.state_dict()


class NonFiniteTrainingError(RuntimeError):
    """A loss or a parameter became NaN or inf: training stops before the state is checkpointed."""


def check_finite_training(losses: dict[str, float], modules: list[tuple[str, torch.nn.Module]], batch: int) -> None:
    """Raise :class:`NonFiniteTrainingError` naming the first non-finite loss or parameter after ``batch``'s update.

    Called once per batch (one host synchronisation): a run whose update diverged must not write a checkpoint that
    evaluation and resume would then load."""
    hint = "lower optim.lr or set optim.max_grad_norm; the last checkpoint is the state before this segment"
    for key, value in losses.items():
        if not math.isfinite(value):
            raise NonFiniteTrainingError(f"batch {batch}: the PPO loss '{key}' is {value} ({hint})")
    for owner, module in modules:
        for name, parameter in module.named_parameters():
            if not bool(torch.isfinite(parameter).all()):
                raise NonFiniteTrainingError(f"batch {batch}: parameter '{owner}.{name}' has NaN or inf entries ({hint})")


def _progress(cfg: DictConfig, total: int, initial: int):
    if not cfg.logger.progress:
        return None
    from tqdm import tqdm

    name = f"{cfg.task.name}/{cfg.controller.name}/seed{cfg.seed}"
    return tqdm(total=total, initial=initial, desc=name, unit="frame", dynamic_ncols=True)


def _postfix(metrics: dict[str, float], reward: float) -> dict[str, str]:
    """Progress-bar fields: the latest finished episode's return (``—`` before the first episode ends: episodes are
    ``env.episode_steps`` agent steps, longer than a short run), this batch's mean step reward and safety events."""
    return {
        "reward": f"{reward:.1f}" if math.isfinite(reward) else "—",
        "step_r": f"{metrics['step_reward']:.2f}",
        "collisions": f"{metrics['collisions']:.0f}",
        "joint_limits": f"{metrics['joint_limits']:.0f}",
    }


#: What a run started from another's checkpoint (``init_from``) must share with it: the observation and the action
#: the networks were trained on, and their shapes.
_INIT_MATCHES = ("task.name", "controller.name", "robot", "model.hidden")


def check_resumable(saved: DictConfig, current: DictConfig) -> None:
    """Raise :class:`ConfigError` naming the first field (outside :data:`RESUMABLE_CHANGES`) that differs."""
    a = OmegaConf.to_container(saved, resolve=True)
    b = OmegaConf.to_container(current, resolve=True)

    def walk(x: Any, y: Any, path: str) -> None:
        if path and any(path == p or path.startswith(p + ".") for p in RESUMABLE_CHANGES):
            return
        if isinstance(x, dict) and isinstance(y, dict):
            for key in sorted(set(x) | set(y)):
                walk(x.get(key), y.get(key), f"{path}.{key}" if path else str(key))
        elif x != y:
            hint = "use resume=never or another run_dir"
            raise ConfigError(f"cannot resume: '{path}' is {y!r} but the checkpoint was trained with {x!r} ({hint})")

    walk(a, b, "")


def train(cfg: DictConfig, directory: str | Path | None = None, **kwargs: Any) -> PPOTrainer:
    """Build a :class:`PPOTrainer` for ``cfg`` and train it; returns the trainer."""
    trainer = PPOTrainer(cfg, directory)
    trainer.train(**kwargs)
    return trainer
