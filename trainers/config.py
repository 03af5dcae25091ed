"""Hydra configs of the trainer and the evaluation: composition (no hydra run dirs) and validation.

The YAML files live in ``configs/`` at the repository root (``train.yaml`` with the groups ``task/`` and
``controller/``, ``evaluate.yaml``); :data:`CONFIG_DIR` points there, or to ``$RMP_VICES_CONFIG_DIR``.
:func:`compose_config` uses hydra's compose API, so command-line overrides work as in a hydra app
(``task=door controller=vices seed=3 collector.batches=20``) but nothing is written to disk.

:func:`validate_train_config` checks a composed config before any env is built and raises
:class:`ConfigError` naming the offending field.

**Pinned tree options.**  An RMP-VICES run's behaviour depends on the RMP tree's leaf settings, whose defaults
(``rmp_torch.transforms.DEFAULT_TREE_OPTIONS``) are tuned over time.  :func:`pin_tree_options` writes the
*resolved* options into the run's config (``controller.kwargs.tree_options``, or ``controller.policy.tree_options``
for the structured actor), so a checkpoint evaluates and resumes with the tree it was trained with, whatever the
defaults are later.  Runs saved before pinning have no (or empty) options there; :func:`upgrade_run_config` gives
them :data:`LEGACY_TREE_OPTIONS`, the defaults every such run was trained with.
"""

from __future__ import annotations

import copy
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from rmp_torch.tree_config import PAPER_TREE_OPTIONS, RMPVICESTreeConfig, TreeConfigError

CONFIG_DIR = Path(os.environ.get("RMP_VICES_CONFIG_DIR", Path(__file__).resolve().parents[1] / "configs"))
#: The tasks and controllers a config may name (the config groups' files must match).
TASKS = ("traj", "door", "block")
CONTROLLERS = ("vices", "rmp_vices", "rmp_vices_metric_action", "rmp_vices_metric_grad")
#: The transform each controller config builds (``controller.kind``; default: its name).  ``inverse_dynamics``
#: (``rmp_torch.transforms.InverseDynamicsTransform``) takes a joint acceleration from the agent; it pairs with the
#: structured actor (the RMP tree inside the policy), the only actor that produces one.
INVERSE_DYNAMICS = "inverse_dynamics"
CONTROLLER_KINDS = ("vices", "rmp_vices", INVERSE_DYNAMICS)
#: ``StructuredRMPPolicy`` arguments the trainer sets (from the env and ``model``), not ``controller.policy``.
POLICY_RESERVED = ("obs_size", "hidden", "init_gain", "scale_lb")
ENV_CLASSES = {"traj": "TrajFollowEnv", "door": "DoorEnv", "block": "BlockEnv"}


#: ``DEFAULT_TREE_OPTIONS`` from commit 3476ff6 to 6438273 (the damping-only joint-limit leaf, ``nu_b = 0``): the tree
#: of every RMP-VICES run saved before runs pinned their options (all of them were trained in that window).
LEGACY_TREE_OPTIONS: dict = {
    "joint_limit": {"margin": 0.15, "lam": 0.03, "sigma": 0.02, "nu_d": 20.0, "nu_b": 0.0},
    "joint_damping": True,
    "damping": {"damping": 2.0, "weight": 0.01},
}


class ConfigError(ValueError):
    """A config value that cannot work; the message names the field (``collector.frames_per_batch``)."""


def _group_options(group: str, config_dir: Path) -> list[str]:
    return sorted(p.stem for p in (config_dir / group).glob("*.yaml"))


def compose_config(name: str, overrides: Sequence[str] = (), config_dir: str | Path | None = None) -> DictConfig:
    """Compose ``{config_dir}/{name}.yaml`` with hydra-style ``overrides`` (``key=value``, ``group=option``).

    Raises :class:`ConfigError` for an unknown group option (``task=foo``) or key, naming it.
    """
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException

    config_dir = Path(config_dir or CONFIG_DIR).resolve()
    if not (config_dir / f"{name}.yaml").is_file():
        raise ConfigError(f"config '{name}.yaml' not found in {config_dir} (set RMP_VICES_CONFIG_DIR)")
    for override in overrides:
        key, sep, value = override.partition("=")
        if not sep:
            raise ConfigError(f"override {override!r} is not of the form key=value")
        group = key.lstrip("+~")
        if (config_dir / group).is_dir() and value not in _group_options(group, config_dir):
            raise ConfigError(f"'{group}' must be one of {_group_options(group, config_dir)}, got {value!r}")
    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base="1.3", job_name="rmp_vices"):
            return compose(config_name=name, overrides=list(overrides))
    except HydraException as err:  # e.g. "Could not override 'foo'. Key 'foo' is not in struct"
        raise ConfigError(f"bad override in {list(overrides)}: {err}") from err


def _positive_int(cfg: DictConfig, key: str) -> int:
    value = OmegaConf.select(cfg, key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"'{key}' must be a positive integer, got {value!r}")
    return value


def _positive_float(cfg: DictConfig, key: str, allow_zero: bool = False) -> float:
    value = OmegaConf.select(cfg, key)
    # NaN compares false with everything, so finiteness is checked explicitly (optim.lr=nan would pass `value < 0`)
    number = not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)
    if not number or value < 0 or (value == 0 and not allow_zero):
        kind = "non-negative" if allow_zero else "positive"
        raise ConfigError(f"'{key}' must be a finite {kind} number, got {value!r}")
    return float(value)


def total_batches(cfg: DictConfig) -> int:
    """The training budget in batches (``collector.total_frames / frames_per_batch`` or ``collector.batches``)."""
    if cfg.collector.total_frames is not None:
        return int(cfg.collector.total_frames) // int(cfg.collector.frames_per_batch)
    return int(cfg.collector.batches)


def validate_train_config(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` (naming the field) unless ``cfg`` describes a run that can work."""
    if cfg.task.name not in TASKS:
        raise ConfigError(f"'task.name' must be one of {list(TASKS)}, got {cfg.task.name!r}")
    if cfg.task.env_class != ENV_CLASSES[cfg.task.name]:
        raise ConfigError(f"'task.env_class' of task {cfg.task.name!r} must be {ENV_CLASSES[cfg.task.name]!r}, got {cfg.task.env_class!r}")
    if cfg.controller.name not in CONTROLLERS:
        raise ConfigError(f"'controller.name' must be one of {list(CONTROLLERS)}, got {cfg.controller.name!r}")
    robot_name(cfg)
    if not isinstance(cfg.seed, int) or isinstance(cfg.seed, bool) or cfg.seed < 0:
        raise ConfigError(f"'seed' must be a non-negative integer, got {cfg.seed!r}")
    if cfg.torch_threads is not None:
        _positive_int(cfg, "torch_threads")
    for key in ("env.num_envs", "env.episode_steps", "env.ticks", "env.substeps", "collector.frames_per_batch"):
        _positive_int(cfg, key)
    for key in ("loss.mini_batch_size", "loss.ppo_epochs", "checkpoint.keep"):
        _positive_int(cfg, key)
    if cfg.checkpoint.every != "auto":
        _positive_int(cfg, "checkpoint.every")
    backend = cfg.env.get("backend", "mujoco")
    if backend not in SIM_BACKENDS:
        raise ConfigError(f"'env.backend' must be one of {list(SIM_BACKENDS)}, got {backend!r}")
    if backend == "warp":
        if cfg.collector.get("workers", 0) not in (0, "auto"):
            raise ConfigError(
                f"'env.backend=warp' collects in the trainer's process: 'collector.workers' must be 0 or auto, "
                f"got {cfg.collector.workers!r}"
            )
    if not isinstance(cfg.env.get("compile_tree", False), bool):
        raise ConfigError(f"'env.compile_tree' must be true or false, got {cfg.env.compile_tree!r}")
    num_envs, fpb = cfg.env.num_envs, cfg.collector.frames_per_batch
    if fpb % num_envs:
        raise ConfigError(f"'collector.frames_per_batch' ({fpb}) must be a multiple of 'env.num_envs' ({num_envs})")
    if cfg.collector.total_frames is not None:
        total = _positive_int(cfg, "collector.total_frames")
        if total < fpb:
            raise ConfigError(f"'collector.total_frames' ({total}) must be >= 'collector.frames_per_batch' ({fpb})")
        if total % fpb:
            raise ConfigError(f"'collector.total_frames' ({total}) must be a multiple of 'collector.frames_per_batch' ({fpb})")
    else:
        _positive_int(cfg, "collector.batches")
    steps_per_segment = checkpoint_every(cfg) * fpb // num_envs
    if steps_per_segment % cfg.env.episode_steps:
        warnings.warn(
            f"a checkpoint segment is {steps_per_segment} agent steps per env, not a multiple of 'env.episode_steps' "
            f"({cfg.env.episode_steps}): episodes are cut where the envs are reset at checkpoints (see trainers/ppo.py)",
            stacklevel=2,
        )
    if cfg.loss.mini_batch_size > fpb:
        raise ConfigError(f"'loss.mini_batch_size' ({cfg.loss.mini_batch_size}) must be <= 'collector.frames_per_batch' ({fpb})")
    if fpb % cfg.loss.mini_batch_size:
        raise ConfigError(f"'collector.frames_per_batch' ({fpb}) must be a multiple of 'loss.mini_batch_size' ({cfg.loss.mini_batch_size})")
    for key in ("optim.lr", "optim.eps", "obs_norm.eps", "obs_norm.clip", "loss.clip_epsilon"):
        _positive_float(cfg, key)
    for key in ("optim.weight_decay", "loss.critic_coef", "loss.entropy_coef"):
        _positive_float(cfg, key, allow_zero=True)
    for key in ("model.scale_lb", "model.actor_init_gain", "model.critic_init_gain"):
        _positive_float(cfg, key)
    if OmegaConf.select(cfg, "collector.ray_memory_gb") is not None:
        _positive_float(cfg, "collector.ray_memory_gb")
    for key in ("loss.gamma", "loss.gae_lambda", "obs_norm.decay"):
        value = OmegaConf.select(cfg, key)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or not 0.0 < value <= 1.0:
            raise ConfigError(f"'{key}' must be in (0, 1], got {value!r}")
    if cfg.optim.max_grad_norm is not None:
        _positive_float(cfg, "optim.max_grad_norm")
    if cfg.loss.loss_critic_type not in ("l1", "l2", "smooth_l1"):
        raise ConfigError(f"'loss.loss_critic_type' must be l1, l2 or smooth_l1, got {cfg.loss.loss_critic_type!r}")
    hidden = cfg.model.hidden
    if not hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden):
        raise ConfigError(f"'model.hidden' must be a non-empty list of positive integers, got {list(hidden) if hidden else hidden!r}")
    if cfg.logger.backend not in ("csv", "tensorboard", "none", None):
        raise ConfigError(f"'logger.backend' must be csv, tensorboard or none, got {cfg.logger.backend!r}")
    import envs
    from envs.base import JacoBatchedEnv
    from trainers.collectors import validate_collector_config

    validate_collector_config(cfg)
    _check_kwargs("task.env_kwargs", cfg.task.env_kwargs, [getattr(envs, cfg.task.env_class).__init__, JacoBatchedEnv.__init__])
    _check_env_kwargs(cfg)
    _validate_controller(cfg)
    validate_tree_options(cfg)
    if cfg.resume not in ("auto", "never", "always"):
        raise ConfigError(f"'resume' must be auto, never or always, got {cfg.resume!r}")
    init_from = cfg.get("init_from", None)
    if init_from is not None and (not isinstance(init_from, str) or not init_from):
        raise ConfigError(f"'init_from' must be a checkpoint path or null, got {init_from!r}")


def _check_env_kwargs(cfg: DictConfig) -> None:
    """Build the task's env once (one simulation): its constructor checks each option's range, named here as
    ``task.env_kwargs.<option>``."""
    import envs

    kwargs = OmegaConf.to_container(cfg.task.env_kwargs, resolve=True) if cfg.task.env_kwargs else {}
    if not kwargs:
        return
    try:
        from rmp_torch.robots import robot_by_name

        env = getattr(envs, cfg.task.env_class)(1, robot=robot_by_name(robot_name(cfg)), **kwargs)
    except (ValueError, TypeError) as err:
        message = str(err)
        named = next((key for key in kwargs if f"'{key}'" in message or key in message), None)
        where = f"task.env_kwargs.{named}" if named else "task.env_kwargs"
        raise ConfigError(f"'{where}': {message}") from err
    env.close()


def _validate_controller(cfg: DictConfig) -> None:
    """``controller.kind`` and the options of what it builds: ``controller.kwargs`` (the env transform) and, for
    ``inverse_dynamics``, ``controller.policy`` (the structured actor's ``StructuredRMPPolicy``)."""
    from rmp_torch.transforms import ControllerTransform, RMPVICESTransform, VICESTransform

    kind = controller_kind(cfg)
    if kind not in CONTROLLER_KINDS:
        raise ConfigError(f"'controller.kind' must be one of {list(CONTROLLER_KINDS)}, got {kind!r}")
    policy = cfg.controller.get("policy", None)
    if kind != INVERSE_DYNAMICS:
        transform = {"vices": VICESTransform, "rmp_vices": RMPVICESTransform}[kind]
        # ControllerTransform passes its **controller_options on to the controller class: its keywords are options too
        built = [klass.__init__ for klass in transform.controller_class.__mro__ if "__init__" in vars(klass)]
        _check_kwargs("controller.kwargs", cfg.controller.kwargs, [transform.__init__, ControllerTransform.__init__, *built])
        _check_shape_only(cfg, "controller.kwargs", needs="controller.kwargs.learn_metric")
        if policy is not None:  # silently ignored otherwise: the MLP actor is configured by 'model'
            raise ConfigError(f"'controller.policy' is only read by controller.kind={INVERSE_DYNAMICS!r} (this is {kind!r})")
        return
    from rmp_torch.transforms import InverseDynamicsTransform
    from trainers.structured import NOISE_TYPES, StructuredRMPPolicy

    # InverseDynamicsTransform passes only action_key / robot_key to ControllerTransform: its own signature is the list
    _check_kwargs("controller.kwargs", cfg.controller.kwargs, [InverseDynamicsTransform.__init__])
    if policy is not None and not isinstance(policy, DictConfig):
        raise ConfigError(f"'controller.policy' must be a mapping of StructuredRMPPolicy options, got {policy!r}")
    _check_kwargs("controller.policy", policy, [StructuredRMPPolicy.__init__], extra_reserved=POLICY_RESERVED)
    if OmegaConf.select(cfg, "controller.policy.init_std") is not None:  # else StructuredRMPPolicy's default
        _positive_float(cfg, "controller.policy.init_std")
    # noise options: checked whenever present, null included (StructuredRMPPolicy would get None, not its default)
    if policy is not None and "metric_scale" in policy:
        _positive_float(cfg, "controller.policy.metric_scale")
    if policy is not None and "noise" in policy and policy.noise not in NOISE_TYPES:
        raise ConfigError(f"'controller.policy.noise' must be one of {list(NOISE_TYPES)}, got {policy.noise!r}")
    _check_shape_only(cfg, "controller.policy", needs=None)


def _check_shape_only(cfg: DictConfig, group: str, needs: str | None) -> None:
    """``{group}.metric_shape_only``, if given, is a bool, and (``needs``) true only where that flag is true too."""
    value = OmegaConf.select(cfg, f"{group}.metric_shape_only")
    if value is None:
        return
    if not isinstance(value, bool):
        raise ConfigError(f"'{group}.metric_shape_only' must be true or false, got {value!r}")
    if value and needs is not None and OmegaConf.select(cfg, needs) is not True:
        raise ConfigError(f"'{group}.metric_shape_only' normalises a learned metric: it needs '{needs}=true'")


def validate_tree_options(cfg: DictConfig) -> None:
    """The tree options (``task.tree_options`` and :func:`tree_options_field`), if given, must make a
    :class:`rmp_torch.tree_config.RMPVICESTreeConfig` (keys, types, finite numbers in range).  The task's are checked
    for every controller, so a typo there surfaces in a VICES run too."""
    fields = ["task.tree_options"]
    field = tree_options_field(cfg)
    if field:
        fields.append(field)
    for name in fields:
        options = OmegaConf.select(cfg, name)
        if options is None:
            continue
        if not isinstance(options, DictConfig):
            raise ConfigError(f"'{name}' must be a mapping of tree options (rmp_torch.RMPVICESTreeConfig), got {options!r}")
        try:
            RMPVICESTreeConfig.from_dict(OmegaConf.to_container(options, resolve=True))
        except TreeConfigError as error:
            raise ConfigError(f"'{name}.{error.field}' {error.problem}") from error


def _check_kwargs(field: str, kwargs: DictConfig | None, targets: Sequence[object], extra_reserved: Sequence[str] = ()) -> None:
    """``kwargs`` must name parameters of one of ``targets`` (callables whose ``**kwargs`` pass down the list).

    ``extra_reserved``: parameters the trainer sets itself, rejected like the always-reserved ones.
    """
    import inspect

    allowed: set[str] = set()
    for target in targets:
        allowed |= {n for n, p in inspect.signature(target).parameters.items() if p.kind is not p.VAR_KEYWORD}
    reserved = {"self", "num_envs", "eval_obstacles", "substeps", "max_ticks", "ticks_per_agent_step", "seed", "robot", *extra_reserved}
    for key in kwargs or {}:
        if key not in allowed or key in reserved:
            raise ConfigError(
                f"'{field}.{key}' is not an option here (set by the trainer or unknown); options: {sorted(allowed - reserved)}"
            )


def controller_kind(cfg: DictConfig) -> str:
    """The transform a controller config builds: ``controller.kind``, else ``controller.name``."""
    return str(cfg.controller.get("kind", None) or cfg.controller.name)


def robot_name(cfg: DictConfig) -> str:
    """The arm a config trains: ``robot`` (a key of ``rmp_torch.robots.ROBOTS``), ``jaco2`` for a config without the
    field (every run saved before it existed trained the Jaco).

    Raises:
        ConfigError: an unknown name, naming the field ``robot`` and the choices.
    """
    from rmp_torch.robots import DEFAULT_ROBOT, ROBOTS

    name = cfg.get("robot", None) or DEFAULT_ROBOT
    if not isinstance(name, str) or name not in ROBOTS:
        raise ConfigError(f"'robot' must be one of {sorted(ROBOTS)}, got {name!r}")
    return name


def run_dir(cfg: DictConfig) -> Path:
    """``cfg.run_dir`` or ``{output_dir}/{task}/{controller}/seed{seed}``; an arm other than the default one adds its
    name, ``{output_dir}/{robot}/{task}/...``, so that runs of two arms never share (or resume) a directory."""
    from rmp_torch.robots import DEFAULT_ROBOT

    if cfg.run_dir:
        return Path(cfg.run_dir)
    robot = robot_name(cfg)
    root = Path(cfg.output_dir) if robot == DEFAULT_ROBOT else Path(cfg.output_dir) / robot
    return root / cfg.task.name / cfg.controller.name / f"seed{cfg.seed}"


# ---- pinned tree options (module docstring) ---------------------------------------------------------
def tree_options_field(cfg: DictConfig) -> str | None:
    """Where ``cfg``'s controller takes its RMP-tree options, or ``None`` for a controller without a tree (VICES)."""
    kind = controller_kind(cfg)
    if kind == INVERSE_DYNAMICS:
        return "controller.policy.tree_options"
    return "controller.kwargs.tree_options" if kind == "rmp_vices" else None


def resolved_tree_options(given: Mapping[str, Any] | None, task: Mapping[str, Any] | None = None) -> dict:
    """``given`` over the task's options ``task`` over ``DEFAULT_TREE_OPTIONS`` (per top-level option, as the transform
    and the structured actor merge)."""
    from rmp_torch.tree_config import DEFAULT_TREE_OPTIONS

    return copy.deepcopy({**DEFAULT_TREE_OPTIONS, **dict(task or {}), **dict(given or {})})


def task_tree_options(cfg: DictConfig) -> dict:
    """``task.tree_options``: the tree options a task sets for every controller with a tree (``{}`` if none).

    The door sets some (``configs/task/door.yaml``): its panel moves and its hand must touch it, which the
    paper's static, all-guarding planes do not model.  A controller's own ``tree_options`` override them."""
    options = cfg.task.get("tree_options", None)
    return dict(OmegaConf.to_container(options, resolve=True)) if options else {}


def pin_tree_options(cfg: DictConfig) -> DictConfig:
    """A copy of ``cfg`` whose tree options (:func:`tree_options_field`) are the resolved ones (the controller's over the
    task's over the defaults); ``cfg`` if it has no tree.  Idempotent: pinned options are complete, so they win."""
    field = tree_options_field(cfg)
    if field is None:
        return cfg
    given = OmegaConf.select(cfg, field)
    pinned = copy.deepcopy(cfg)
    with open_dict(pinned):
        options = resolved_tree_options(OmegaConf.to_container(given) if given else None, task_tree_options(cfg))
        OmegaConf.update(pinned, field, options, merge=False)
    return pinned


#: Simulator backends (``env.backend``): MuJoCo C (``envs``' task envs) and MuJoCo Warp (their ``envs.warp_*`` twins).
SIM_BACKENDS = ("mujoco", "warp")


#: Config keys added after runs were first saved, with the value every run saved without them was trained with
#: (the Jaco, collection in the trainer's process, the plain update, CPU).
LEGACY_RUN_KEYS: dict[str, Any] = {
    "robot": "jaco2",
    "collector.workers": 0,
    "collector.backend": "local",
    "collector.ray_address": None,
    "collector.ray_memory_gb": 2.0,
    "loss.compile_update": False,
    "device": "cpu",
    "env.backend": "mujoco",
    "env.sim_device": None,
}


#: Longest checkpoint segment ``checkpoint.every=auto`` chooses, in agent frames (~3 minutes at the ~1,500 frames/s
#: of two CPU cores; BENCHMARKS.md).
AUTO_SEGMENT_MAX_FRAMES = 2**18


def checkpoint_every(cfg: DictConfig) -> int:
    """``checkpoint.every`` in batches, ``auto`` resolved from the config alone (so a resumed run and a rerun segment
    their training alike): the batches of one episode of every env (no episode is cut at the resets between
    segments), at most :data:`AUTO_SEGMENT_MAX_FRAMES` frames (a kill loses at most that much work)."""
    every = cfg.checkpoint.every
    if every != "auto":
        return int(every)
    fpb = int(cfg.collector.frames_per_batch)
    per_episode = -(-int(cfg.env.episode_steps) * int(cfg.env.num_envs) // fpb)
    return max(1, min(per_episode, AUTO_SEGMENT_MAX_FRAMES // fpb))


def pin_checkpoint_every(cfg: DictConfig, every: int | None = None) -> DictConfig:
    """A copy of ``cfg`` with ``checkpoint.every`` the number ``every`` (default :func:`checkpoint_every`)."""
    pinned = copy.deepcopy(cfg)
    with open_dict(pinned):
        pinned.checkpoint.every = checkpoint_every(cfg) if every is None else int(every)
    return pinned


def pin_workers(cfg: DictConfig, workers: int) -> DictConfig:
    """A copy of ``cfg`` with ``collector.workers`` set to the number ``workers`` (``auto`` resolved)."""
    pinned = copy.deepcopy(cfg)
    with open_dict(pinned):
        pinned.collector.workers = int(workers)
    return pinned


def _with_legacy_keys(cfg: DictConfig) -> DictConfig:
    missing = {key: value for key, value in LEGACY_RUN_KEYS.items() if OmegaConf.select(cfg, key, default="???") == "???"}
    if not missing:
        return cfg
    upgraded = copy.deepcopy(cfg)
    with open_dict(upgraded):
        for key, value in missing.items():
            OmegaConf.update(upgraded, key, value, force_add=True)
    return upgraded


def upgrade_run_config(cfg: DictConfig) -> DictConfig:
    """A saved run config as it was trained, with complete tree options (:func:`complete_tree_options`) and the
    keys of :data:`LEGACY_RUN_KEYS` it lacks.

    No (or empty) tree options: the run predates pinning and gets :data:`LEGACY_TREE_OPTIONS`.  An option that
    ``DEFAULT_TREE_OPTIONS`` gained after the run was pinned gets ``build_rmp_vices_tree``'s own default (what
    the run was built with), not today's value: the transform merges its options over today's defaults, so a
    missing key would otherwise change the tree silently.
    """
    cfg = _with_legacy_keys(cfg)
    field = tree_options_field(cfg)
    if field is None:
        return cfg
    given = OmegaConf.select(cfg, field)
    saved = OmegaConf.to_container(given, resolve=True) if given else None
    options = complete_tree_options(saved or LEGACY_TREE_OPTIONS)
    if saved == options:
        return cfg
    upgraded = copy.deepcopy(cfg)
    with open_dict(upgraded):
        OmegaConf.update(upgraded, field, options, merge=False)
    return upgraded


def complete_tree_options(options: Mapping[str, Any]) -> dict:
    """``options`` with every key of today's ``DEFAULT_TREE_OPTIONS`` it lacks set to ``build_rmp_vices_tree``'s
    default for it (the value a run pinned without that key was built with)."""
    from rmp_torch.tree_config import DEFAULT_TREE_OPTIONS

    build = _build_defaults()
    return copy.deepcopy({**{key: build[key] for key in DEFAULT_TREE_OPTIONS if key not in options}, **dict(options)})


def canonical_tree_options(options: Mapping[str, Any]) -> dict:
    """``options`` without the entries equal to ``build_rmp_vices_tree``'s defaults: one form per tree (cache keys)."""
    build = _build_defaults()
    return {key: value for key, value in options.items() if not (key in build and value == build[key])}


def _build_defaults() -> dict[str, Any]:
    return dict(PAPER_TREE_OPTIONS)


def run_tree_options(cfg: DictConfig) -> dict | None:
    """The complete tree options a saved run config builds (:func:`upgrade_run_config`), or ``None`` without a tree."""
    field = tree_options_field(cfg)
    if field is None:
        return None
    return OmegaConf.to_container(OmegaConf.select(upgrade_run_config(cfg), field), resolve=True)


def tree_variant(options: Mapping[str, Any] | None) -> str:
    """How ``options`` differ from today's ``DEFAULT_TREE_OPTIONS``, e.g. ``"joint_limit.nu_b=0"``; ``""`` if they
    do not (or there is no tree).  Table I keeps runs with different trees apart under this label."""
    if options is None:
        return ""
    from rmp_torch.tree_config import DEFAULT_TREE_OPTIONS

    # an option that is not a mapping on both sides (missing, or None) is one entry ("sphere_collision=None"),
    # not one per sub-key
    both = {k for k in options if isinstance(options[k], Mapping) and isinstance(DEFAULT_TREE_OPTIONS.get(k), Mapping)}
    whole = (set(options) | set(DEFAULT_TREE_OPTIONS)) - both
    mine, default = _flatten(dict(options), whole=whole), _flatten(DEFAULT_TREE_OPTIONS, whole=whole)
    keys = sorted(set(mine) | set(default))
    return ", ".join(f"{key}={short_value(mine.get(key, '-'))}" for key in keys if mine.get(key, "-") != default.get(key, "-"))


def variant_label(controller: str, variant: str) -> str:
    """A controller's name with its tree variant, ``"rmp_vices [joint_limit.nu_b=0]"`` (just the name without one)."""
    return controller + (f" [{variant}]" if variant else "")


def split_variant_label(label: str) -> tuple[str, str]:
    """Inverse of :func:`variant_label`: ``(controller, variant)``, ``variant`` ``""`` without one."""
    controller, sep, rest = label.partition(" [")
    return controller, rest[:-1] if sep else ""


def _flatten(options: Mapping[str, Any], prefix: str = "", whole: set[str] = frozenset()) -> dict[str, Any]:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}``; top-level keys in ``whole`` stay one entry."""
    flat: dict[str, Any] = {}
    for key, value in options.items():
        if isinstance(value, Mapping) and key not in whole:
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def short_value(value: Any) -> str:
    """A label's value: floats in ``%g`` (``6000.0`` → ``6000``), anything else as ``str``."""
    return f"{value:g}" if isinstance(value, float) else str(value)
