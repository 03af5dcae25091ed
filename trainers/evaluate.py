"""The paper's evaluation protocol (``rmp-vices evaluate``) and its Table I.

For a checkpoint: ``episodes`` episodes (paper: 100) of its task in the evaluation scenes (``eval_obstacles=True``;
the spheres of ``scene``, :class:`envs.scene_spec.SceneSpec`, by default the paper's 2 random spheres of radius 5 cm),
with the deterministic policy (the TanhNormal's ``tanh(μ)``, or for ``rmp_vices_metric_grad`` the Normal's mean,
the structured actor's tree ``q̈``; ``ExplorationType.DETERMINISTIC``) and the checkpoint's frozen observation
normalisation.  Episode ``k``'s scene comes from the numpy stream
``SeedSequence(seed).spawn(…)[k]`` — the env's own per-env seeding (``envs.base.JacoBatchedEnv.set_seed``) —
so it depends only on ``(seed, k)``: every controller, checkpoint and ``num_envs`` meets the same scenes.
Episodes run ``num_envs`` at a time; an episode ends at its first ``done`` (a collision or joint-limit event
terminates it, as in the paper) and the env then waits (TorchRL partial steps) until the round's last episode ends.

A run's result is cached (:func:`cached_evaluate_checkpoint`) under ``out_dir/cache`` when ``out_dir`` is given,
else in the run's own ``evaluation/`` directory; the key holds the checkpoint's bytes, the protocol and the scene.

Outputs (``out_dir``): ``table_i.md`` / ``table_i.csv`` (per controller × task: average reward ± std over the
episodes, collisions and joint-limit events per 100 episodes; with ``split_collisions=true`` also the collisions per
100 episodes of each kind, :data:`rmp_torch.schema.COLLISION_KINDS`), ``episodes.csv`` (one row per episode, with
the geom names and kind of its first collision and its collisions by kind),
``collision_forces.png`` (paper Fig. 4) and ``training_curves.png`` (paper Fig. 5, from the runs' CSV logs) of the
default rows (:func:`figure_groups`), ``collision_forces_variants_{frames}_{question}.png`` /
``training_curves_variants_{frames}_{question}.png`` of the runs of a budget with other trees, controllers or settings,
one figure per question (:data:`VARIANT_QUESTIONS`: tree options, task options, learning settings, ...) with the
default rows of that budget for reference, and, with ``gif=true``, ``rollout_{task}_{controller}.gif``.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
from collections import defaultdict
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf, open_dict
from torchrl.envs import ExplorationType, set_exploration_type

from envs.scene_spec import PAPER_SCENE, SceneSpec, SceneSpecError, resolve_scene
from rmp_torch.robots import DEFAULT_ROBOT
from rmp_torch.schema import COLLISION_KINDS
from trainers.checkpoint import LAST, checkpoint_location, file_digest, load_checkpoint
from trainers.config import (
    CONFIG_DIR,
    LEGACY_TREE_OPTIONS,
    ConfigError,
    canonical_tree_options,
    complete_tree_options,
    resolved_tree_options,
    robot_name,
    run_tree_options,
    short_value,
    split_variant_label,
    tree_options_field,
    tree_variant,
    upgrade_run_config,
    validate_tree_options,
    variant_label,
)
from trainers.environment import make_env, obs_norm
from trainers.models import build_actor
from trainers.plots import plot_collision_forces, plot_training_curves

#: Table I columns (CSV header).
TABLE_COLUMNS = (
    "controller",
    "task",
    "frames",
    "runs",
    "episodes",
    "reward_mean",
    "reward_std",
    "collisions_per_100",
    "joint_limits_per_100",
)
#: The Table I columns ``split_collisions`` adds: collisions per 100 episodes of each kind.
KIND_COLUMNS = tuple(f"collisions_{kind}_per_100" for kind in COLLISION_KINDS)


@dataclass
class EvalResult:
    """Per-episode outcomes of one checkpoint (``E`` episodes).

    Attributes:
        task, controller, seed: the training run's.
        checkpoint: the file evaluated; ``frames``: agent frames it was trained for.
        rewards: ``[E]`` episode returns; ``lengths``: ``[E]`` agent steps.
        collisions, joint_limits: ``[E]`` safety-event onsets per episode.
        forces: ``[K]`` contact forces (N) of the ``K`` colliding agent steps, all episodes.
        sphere_centers: ``[E, S, 3]`` the scenes' sphere centres at the episodes' start (m, world).
        tree_options: the run's resolved RMP-tree options as JSON (``"null"``: no tree, VICES);
            ``variant``: how they differ from today's defaults (:func:`trainers.config.tree_variant`; ``""``: not).
        first_collision: ``[E, 2]`` geom names of each episode's first collision (the robot's geom first; ``""``:
            none), ``first_collision_kind``: ``[E]`` its kind (:data:`rmp_torch.schema.COLLISION_KINDS`; ``""``: none).
        collision_kinds: ``[E, K]`` collision onsets per episode by kind (columns :data:`rmp_torch.schema.COLLISION_KINDS`;
            each row sums to ``collisions``).  The three default to "no collision" (a result built by hand).
        scene: the obstacle scene evaluated, :meth:`envs.scene_spec.SceneSpec.key` (sorted JSON).
    """

    task: str
    controller: str
    seed: int
    checkpoint: str
    frames: int
    rewards: np.ndarray
    lengths: np.ndarray
    collisions: np.ndarray
    joint_limits: np.ndarray
    forces: np.ndarray
    sphere_centers: np.ndarray
    tree_options: str = "null"
    variant: str = ""
    scene: str = PAPER_SCENE.key()
    first_collision: np.ndarray | None = None
    first_collision_kind: np.ndarray | None = None
    collision_kinds: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.rewards)
        if self.first_collision is None:
            self.first_collision = np.full((n, 2), "", dtype=str)
        if self.first_collision_kind is None:
            self.first_collision_kind = np.full(n, "", dtype=str)
        if self.collision_kinds is None:
            self.collision_kinds = np.zeros((n, len(COLLISION_KINDS)), dtype=np.int64)


def validate_eval_config(cfg: DictConfig) -> None:
    """Raise :class:`ConfigError` naming the field unless ``cfg`` (``configs/evaluate.yaml``) can work."""
    for key in ("episodes", "num_envs", "gif_steps"):
        value = cfg[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"'{key}' must be a positive integer, got {value!r}")
    if cfg.episode_steps is not None and (
        isinstance(cfg.episode_steps, bool) or not isinstance(cfg.episode_steps, int) or cfg.episode_steps < 1
    ):
        raise ConfigError(f"'episode_steps' must be a positive integer or null, got {cfg.episode_steps!r}")
    if isinstance(cfg.seed, bool) or not isinstance(cfg.seed, int) or cfg.seed < 0:
        raise ConfigError(f"'seed' must be a non-negative integer, got {cfg.seed!r}")
    threads = cfg.get("torch_threads")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ConfigError(f"'torch_threads' must be a positive integer or null, got {threads!r}")
    if not isinstance(cfg.get("split_collisions", False), bool):
        raise ConfigError(f"'split_collisions' must be true or false, got {cfg.split_collisions!r}")
    if cfg.all:
        if not Path(cfg.results_dir).is_dir():
            raise ConfigError(f"'results_dir' {cfg.results_dir!r} is not a directory")
    elif not cfg.checkpoint:
        raise ConfigError("'checkpoint' is required (a .pt file or a run directory), or pass --all with 'results_dir'")
    elif not Path(cfg.checkpoint).exists():
        raise ConfigError(f"'checkpoint' {cfg.checkpoint!r} does not exist")
    eval_scene(cfg)


def eval_scene(cfg: DictConfig) -> SceneSpec:
    """The ``scene`` group of an evaluation config as a :class:`envs.scene_spec.SceneSpec` (no group: the paper's scene).

    Raises:
        ConfigError: naming the field, ``scene.<field>``.
    """
    group = cfg.get("scene", None)
    if group is None:
        return PAPER_SCENE
    if not isinstance(group, DictConfig):
        raise ConfigError(f"'scene' must be a mapping of scene fields (envs.scene_spec.SceneSpec), got {group!r}")
    try:
        return SceneSpec.from_dict(OmegaConf.to_container(group, resolve=True))
    except SceneSpecError as err:
        raise ConfigError(f"'scene.{err.field}' {err.problem}") from err


def load_policy(state: dict) -> tuple[DictConfig, torch.nn.Module]:
    """The training config and the actor (eval mode) of a checkpoint."""
    cfg = upgrade_run_config(OmegaConf.create(state["cfg"]))  # a run saved before pinning: the tree it trained with
    spec_env = make_env(cfg, num_envs=1, seed=0, episode_steps=1, backend="mujoco")
    actor = build_actor(cfg, spec_env)  # the MLP or the structured actor, as the trainer built it
    spec_env.close()
    actor.load_state_dict(state["actor"])
    return cfg, actor.eval()


def protocol_env(cfg: DictConfig, state: dict, num_envs: int, episode_steps: int, scene: SceneSpec = PAPER_SCENE):
    """The evaluation env of a checkpoint: ``num_envs`` MuJoCo envs with the protocol's obstacle scenes.

    ``cfg``/``state``: :func:`load_policy`'s config and the checkpoint it came from (its observation statistics are
    loaded and frozen). Seed its episodes with :func:`seed_protocol_episodes` before each reset.
    """
    # the protocol's scenes are the C env's seeded ones whatever simulator a run trained on: every run is evaluated
    # on the same episodes
    env = make_env(cfg, num_envs=num_envs, seed=0, eval_obstacles=True, episode_steps=episode_steps, scene=scene, backend="mujoco")
    norm = obs_norm(env)
    if state["obs_norm"] is not None:
        norm.load_state_dict(state["obs_norm"])
    norm.freeze()  # evaluation must not move the training statistics
    return env


def seed_protocol_episodes(env, seed: int, first: int) -> None:
    """Give env ``i`` the numpy stream of episode ``first + i`` (see the module docstring)."""
    base = env.base_env
    base.rngs = [np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(first + i,))) for i in range(base.num_envs)]


def evaluate_checkpoint(
    path: str | Path,
    *,
    episodes: int = 100,
    episode_steps: int | None = None,
    num_envs: int = 20,
    seed: int = 12345,
    tree_options: Mapping[str, Any] | None = None,
    scene: SceneSpec | Mapping[str, Any] | None = None,
) -> EvalResult:
    """Run the protocol (module docstring) on one checkpoint file or run directory.

    ``scene``: the obstacle spheres of the evaluation scenes (:class:`envs.scene_spec.SceneSpec` or a mapping of its
    fields; default :data:`envs.scene_spec.PAPER_SCENE`, the paper's protocol).

    ``tree_options``: deploy the trained policy under another RMP tree (a run with a tree, not VICES): these
    ``build_rmp_vices_tree`` options replace, per top-level key, the ones the run was trained with.  The
    result's ``tree_options`` / ``variant`` then name the tree deployed.
    """
    scene = resolve_scene(scene)
    state = load_checkpoint(path)
    if tree_options is not None:
        state = with_deployed_tree(state, tree_options)
    cfg, actor = load_policy(state)
    steps = int(episode_steps or cfg.env.episode_steps)
    n = min(num_envs, episodes)
    env = protocol_env(cfg, state, n, steps, scene)
    out: dict[str, list] = defaultdict(list)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for first in range(0, episodes, n):
            seed_protocol_episodes(env, seed, first)
            td = env.reset()
            out["sphere_centers"].append(td.get(("obstacles", "sphere_centers")).numpy())
            roll = env.rollout(steps, actor, auto_reset=False, tensordict=td, break_when_any_done=False, break_when_all_done=True)
            done = roll.get(("next", "done"))[..., 0]  # [n, T]
            # index of each episode's end: its first done, or the last step if the rollout stopped first
            has_end = done.any(-1)
            end = torch.where(has_end, done.float().argmax(-1), torch.full_like(has_end, done.shape[-1] - 1, dtype=torch.long))
            rows = torch.arange(n)
            nxt = roll.get("next")
            out["rewards"].append(nxt.get("episode_reward")[rows, end, 0].numpy())
            out["lengths"].append(nxt.get("step_count")[rows, end, 0].numpy())
            out["collisions"].append(nxt.get(("safety", "collision_count"))[rows, end, 0].numpy())
            out["joint_limits"].append(nxt.get(("safety", "joint_limit_count"))[rows, end, 0].numpy())
            out["first_collision_geoms"].append(nxt.get(("safety", "first_collision_geoms"))[rows, end].numpy())
            out["collision_kinds"].append(nxt.get(("safety", "collision_kind_counts"))[rows, end].numpy())
            alive = torch.arange(done.shape[-1])[None] <= end[:, None]  # steps inside the episode
            hit = nxt.get(("safety", "collision"))[..., 0] & alive
            out["forces"].append(nxt.get(("safety", "collision_force"))[..., 0][hit].numpy())
    safety = env.base_env.safety  # names the geom ids (envs.safety.SafetyMonitor)
    env.close()
    take = {key: np.concatenate(value)[:episodes] for key, value in out.items() if key != "forces"}
    pairs = take["first_collision_geoms"]
    first_names = np.array([[safety.geom_name(g) for g in pair] for pair in pairs], dtype=str).reshape(-1, 2)
    first_kinds = np.array([safety.pair_kind(int(a), int(b)) for a, b in pairs], dtype=str)
    return EvalResult(
        task=cfg.task.name,
        controller=cfg.controller.name,
        seed=int(cfg.seed),
        checkpoint=str(path),
        frames=int(state["frames"]),
        rewards=take["rewards"].astype(np.float64),
        lengths=take["lengths"].astype(np.int64),
        collisions=take["collisions"].astype(np.int64),
        joint_limits=take["joint_limits"].astype(np.int64),
        forces=np.concatenate(out["forces"]).astype(np.float64) if out["forces"] else np.zeros(0),
        sphere_centers=take["sphere_centers"],
        scene=scene.key(),
        **_tree_fields(cfg),
        first_collision=first_names,
        first_collision_kind=first_kinds,
        collision_kinds=take["collision_kinds"].astype(np.int64),
    )


def with_deployed_tree(state: dict, tree_options: Mapping[str, Any]) -> dict:
    """A checkpoint ``state`` whose config builds ``tree_options`` over the run's own tree (per top-level key),
    at the run's tree-options field (:func:`trainers.config.tree_options_field`).

    Raises:
        ConfigError: the run's controller has no RMP tree (VICES), or an option is not a
            ``build_rmp_vices_tree`` parameter.
    """
    cfg = OmegaConf.create(state["cfg"])
    field = tree_options_field(cfg)
    if field is None:
        name = cfg.controller.name
        raise ConfigError(f"'tree_options' can only be deployed on an rmp_vices run (a tree), this checkpoint is {name!r}")
    trained = run_tree_options(cfg)  # the tree it was trained with (upgraded if old)
    with open_dict(cfg):
        OmegaConf.update(cfg, field, {**trained, **tree_options}, merge=False)  # a fresh node: no aliasing
    validate_tree_options(cfg)
    return {**state, "cfg": OmegaConf.to_container(cfg)}


#: How a row label names the task options a run was trained with (:func:`_tree_fields`).
TASK_OPTIONS_LABEL = "task: "
#: How a row label names the arm of a run trained on another arm than the default one (:func:`_tree_fields`).
ROBOT_LABEL = "robot: "
#: How a row label names the episode length of a run trained with another one than the trainer's default.
EPISODE_LABEL = "episode: "
#: How a row label names a learned metric kept to its shape (``metric_shape_only``: unit determinant, collision scale 1).
SHAPE_ONLY_LABEL = "metric shape only"
#: How a row label names the controller options a run was trained with besides its tree (``controller.kwargs``, e.g.
#: ``hold_rotation_goal``, VICES's ``uncouple_pos_ori``): another torque law or command is another row.
CONTROLLER_OPTIONS_LABEL = "controller: "
#: ``controller.kwargs`` a label does not name this way: the tree (its own part), the learned metric (the controller's
#: name and :data:`SHAPE_ONLY_LABEL`) and the compiled tree (the same tree, compiled).
_LABELLED_ELSEWHERE = frozenset({"tree_options", "learn_metric", "metric_shape_only", "compile_tree"})
#: How a row label names the learning settings a run was trained with where they differ from the trainer's defaults
#: (e.g. ``training: loss.entropy_coef=0.01``): another PPO is another row.
TRAINING_LABEL = "training: "
#: The config sections (and single keys) whose values change what PPO learns; a run's values are compared with
#: ``configs/train.yaml``'s.  The env keys are among them: the number of envs sets how many agent steps of each env
#: one batch holds, and the ticks and substeps set the agent's and the control loop's rates (the evaluation runs a
#: checkpoint at its own rates).  A run started from another's checkpoint (``init_from``) names it: its frames count
#: from that start.  Left out: how the same update is computed (``loss.compile_update``), where collection
#: runs (``collector.workers``/``backend``: another split of the same envs) and bookkeeping (logger, checkpoints).
_TRAINING_SECTIONS = ("loss", "optim", "model", "obs_norm")
_TRAINING_KEYS = ("collector.frames_per_batch", "env.num_envs", "env.ticks", "env.substeps", "init_from")
_NOT_TRAINING = frozenset({"loss.compile_update"})
_ABSENT = object()


def _default_task(variant: str) -> bool:
    """Whether a result's ``variant`` leaves the task as it is by default: the default arm, the default episode length,
    no task options, no controller options besides the tree and the trainer's learning settings."""
    labels = (TASK_OPTIONS_LABEL, ROBOT_LABEL, EPISODE_LABEL, CONTROLLER_OPTIONS_LABEL, TRAINING_LABEL)
    return all(label not in variant for label in labels)


@functools.lru_cache(maxsize=4)
def _train_defaults(config_dir: str | Path | None = None) -> DictConfig:
    """``configs/train.yaml`` as written (read once per config directory, not once per evaluated run)."""
    return OmegaConf.load(Path(config_dir or CONFIG_DIR) / "train.yaml")


@functools.lru_cache(maxsize=4)
def default_training_settings(config_dir: str | Path | None = None) -> dict[str, Any]:
    """The trainer's default learning settings (``configs/train.yaml``), flattened to ``{"loss.entropy_coef": 0.0, ...}``
    over :data:`_TRAINING_SECTIONS` and :data:`_TRAINING_KEYS`."""
    return _training_settings(_train_defaults(config_dir))


def _training_settings(cfg: DictConfig) -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for section in _TRAINING_SECTIONS:
        node = cfg.get(section, None)
        for key, value in (OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else {}).items():
            flat[f"{section}.{key}"] = value
    for key in _TRAINING_KEYS:
        value = OmegaConf.select(cfg, key, default=_ABSENT)
        if value is not _ABSENT:  # a null value is a setting (``init_from: null``), an absent key is not
            flat[key] = value
    return {key: value for key, value in flat.items() if key not in _NOT_TRAINING}


def training_label(cfg: DictConfig) -> str:
    """``"loss.entropy_coef=0.01"``: the run's learning settings that differ from the trainer's defaults (``""``: none).
    A key the run's config lacks (added to the trainer after it was trained) counts as the default, the behaviour
    the key was added to keep."""
    defaults = default_training_settings()
    given = _training_settings(cfg)
    return ", ".join(f"{key}={short_value(given[key])}" for key in sorted(given) if key in defaults and _differs(given[key], defaults[key]))


def _differs(value: Any, default: Any) -> bool:
    if isinstance(value, (int, float)) and isinstance(default, (int, float)) and not isinstance(value, bool):
        return not math.isclose(float(value), float(default), rel_tol=1e-12, abs_tol=0.0)
    return value != default


def default_episode_steps(config_dir: str | Path | None = None) -> int:
    """The trainer's default ``env.episode_steps`` (``configs/train.yaml``: the paper's 1024 agent steps)."""
    return int(_train_defaults(config_dir).env.episode_steps)


def _tree_fields(cfg: DictConfig) -> dict[str, str]:
    """``tree_options`` (sorted JSON) and ``variant`` of :class:`EvalResult` for a run config: how its tree differs from
    the default, then the arm if it is not the default one (``robot``), then the task options it was trained with
    (``task.env_kwargs``: another reward or episode end is another row of Table I, never pooled with the task's
    default; so is another arm; the controller's options besides its tree lead those, ``controller``), then the
    episode length if it is not the trainer's default (``episode``: the
    protocol evaluates a run on episodes of its own length, so runs of different lengths are different rows), then the
    learning settings that differ from the trainer's defaults (``training``: :func:`training_label`).  A
    learned metric kept to its shape (``metric_shape_only``) leads the label."""
    options = run_tree_options(cfg)
    canonical = None if options is None else canonical_tree_options(options)
    given = cfg.task.get("env_kwargs", None)
    env_kwargs = OmegaConf.to_container(given, resolve=True) if isinstance(given, DictConfig) else dict(given or {})
    task_label = ", ".join(f"{key}={short_value(value)}" for key, value in sorted(env_kwargs.items()))
    robot = robot_name(cfg)
    robot_label = f"{ROBOT_LABEL}{robot}" if robot != DEFAULT_ROBOT else ""
    task_part = f"{TASK_OPTIONS_LABEL}{task_label}" if task_label else ""
    steps = int(cfg.env.episode_steps)
    episode_part = f"{EPISODE_LABEL}{steps} steps" if steps != default_episode_steps() else ""
    shape_only = any(OmegaConf.select(cfg, f"controller.{group}.metric_shape_only") is True for group in ("kwargs", "policy"))
    metric_part = SHAPE_ONLY_LABEL if shape_only else ""
    given_controller = cfg.controller.get("kwargs", None)
    controller_kwargs = OmegaConf.to_container(given_controller, resolve=True) if isinstance(given_controller, DictConfig) else {}
    controller_label = ", ".join(
        f"{key}={short_value(value)}" for key, value in sorted(controller_kwargs.items()) if key not in _LABELLED_ELSEWHERE
    )
    controller_part = f"{CONTROLLER_OPTIONS_LABEL}{controller_label}" if controller_label else ""
    training = training_label(cfg)
    training_part = f"{TRAINING_LABEL}{training}" if training else ""
    parts = (metric_part, tree_variant(options), controller_part, robot_label, task_part, episode_part, training_part)
    variant = ", ".join(part for part in parts if part)
    return {"tree_options": json.dumps(canonical, sort_keys=True), "variant": variant}


def cached_evaluate_checkpoint(
    path: str | Path,
    *,
    episodes: int,
    episode_steps: int | None,
    num_envs: int,
    seed: int,
    scene: SceneSpec | Mapping[str, Any] | None = None,
    cache_dir: str | Path | None = None,
    need_records: bool = False,
    torch_threads: int | None = None,
) -> EvalResult:
    """:func:`evaluate_checkpoint`, reusing ``result_*.npz`` written by an earlier call with the same settings on the
    same checkpoint bytes (its SHA-256 is in the file name and compared) by the same evaluator
    (:data:`EVALUATOR_VERSION`) in the same scene, so ``--all`` does not re-run finished runs.

    The cache lives in ``cache_dir`` when given (nothing is written to the run's directory then), else in the run's
    ``evaluation/`` directory.  The scene (:meth:`envs.scene_spec.SceneSpec.key`, stored in the file and compared) is
    part of the key: a scene other than :data:`envs.scene_spec.PAPER_SCENE` adds its digest to the file name, and a
    cache without a stored scene (written before scenes were configurable) holds the paper's.  ``need_records``: the
    result must carry the collision records (a cache written before them is then not reused).

    ``num_envs`` is part of the key: episode ``k``'s scene depends on ``(seed, k)`` alone, but the outcomes
    match across ``num_envs`` only up to floating point (batched kernels, compiled per batch size, round
    differently), which over hundreds of contact-rich steps can flip a few episodes (door, 655 k: episodes
    13 and 19 ended on a joint-limit event with 20 envs, not with 100).

    The run's resolved tree options are part of the key too (stored in the file and compared): a cache written
    before they were stored holds a run evaluated with :data:`trainers.config.LEGACY_TREE_OPTIONS` (or no tree).

    ``torch_threads``: a fresh evaluation runs with this many intra-op threads (:func:`intra_op_threads`; ``None``:
    the caller's).  A given count is part of the key (``_th<n>``): the count changes the rounding of the tree's
    batched kernels from the first step on (door, 100 envs: observations differ by up to 0.42 after 40 agent steps
    between 1 and 2 threads, while the same count reproduces them bit for bit), so results of different counts are
    different samples of the same policy.  ``None`` keys as before (the shipped caches: torch's default, 2 threads on
    the 2-core machine that wrote them).
    """
    path = Path(path)
    scene = resolve_scene(scene)
    file, run = checkpoint_location(path)
    tree = _tree_fields(OmegaConf.create(load_checkpoint(file)["cfg"]))  # run_tree_options upgrades old configs
    digest = file_digest(file)
    protocol = f"s{seed}_e{episodes}_t{episode_steps or 'cfg'}_n{num_envs}"
    if torch_threads is not None:
        protocol += f"_th{int(torch_threads)}"
    if scene.key() != PAPER_SCENE.key():
        protocol += f"_scene{hashlib.sha256(scene.key().encode()).hexdigest()[:12]}"
    where = run / "evaluation" if cache_dir is None else Path(cache_dir)
    cache = where / f"result_{file.stem}_{digest[:12]}_{protocol}.npz"
    legacy = run / "evaluation" / f"result_{file.stem}_{protocol}.npz"
    cached = _read_cache(cache, tree, digest=digest, scene=scene.key(), need_records=need_records)
    own_last = cache_dir is None and file == run / "checkpoints" / LAST and scene.key() == PAPER_SCENE.key()
    if cached is None and own_last and legacy.exists() and legacy.stat().st_mtime >= file.stat().st_mtime:
        # a cache written before caches were keyed on content: trusted only for a run's own last.pt (one per run
        # directory, so never another checkpoint's) that has not changed since
        cached = _read_cache(legacy, tree, digest=None, scene=scene.key(), need_records=need_records)
    if cached is not None:
        return EvalResult(checkpoint=str(path), **cached, **tree, scene=scene.key())
    with intra_op_threads(torch_threads):
        result = evaluate_checkpoint(path, episodes=episodes, episode_steps=episode_steps, num_envs=num_envs, seed=seed, scene=scene)
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        cache,
        task=np.array(result.task),
        controller=np.array(result.controller),
        seed=np.array(result.seed),
        frames=np.array(result.frames),
        rewards=result.rewards,
        lengths=result.lengths,
        collisions=result.collisions,
        joint_limits=result.joint_limits,
        forces=result.forces,
        sphere_centers=result.sphere_centers,
        first_collision=result.first_collision,
        first_collision_kind=result.first_collision_kind,
        collision_kinds=result.collision_kinds,
        tree_options=np.array(result.tree_options),
        scene=np.array(result.scene),
        checkpoint_sha256=np.array(digest),
        evaluator_version=np.array(EVALUATOR_VERSION),
    )
    return result


#: Bumped whenever the protocol's outcome for a given checkpoint changes (scenes, episode end, metrics): caches
#: written by another version are not reused.  The collision records (each episode's first collision and its
#: collisions by kind) were added without a bump: they change no outcome, so a cache written before them still serves
#: everything else, and only a call that needs the records (``need_records``: a split table) evaluates afresh.
EVALUATOR_VERSION = 2


def _read_cache(
    cache: Path, tree: dict[str, str], digest: str | None, scene: str = PAPER_SCENE.key(), need_records: bool = False
) -> dict[str, Any] | None:
    """The cached result's fields if ``cache`` exists and was written for this checkpoint's bytes (``digest``; None:
    a legacy cache without one), tree, evaluator and ``scene`` (a :meth:`envs.scene_spec.SceneSpec.key`); else None.
    A cache written before the collision records serves with them marked unrecorded (:func:`_unrecorded`), or not at
    all with ``need_records``."""
    if not cache.exists():
        return None
    data = np.load(cache, allow_pickle=False)
    stored_scene = str(data["scene"].item()) if "scene" in data else PAPER_SCENE.key()  # before scenes: the paper's
    if stored_scene != scene:
        return None
    if digest is not None:
        if "checkpoint_sha256" not in data or str(data["checkpoint_sha256"].item()) != digest:
            return None
        if "evaluator_version" not in data or int(data["evaluator_version"].item()) != EVALUATOR_VERSION:
            return None
    if "tree_options" in data:
        same_tree = str(data["tree_options"].item()) == tree["tree_options"]
    else:  # written before the key existed: valid only for the trees of that time
        same_tree = tree["tree_options"] in _TREES_BEFORE_THE_KEY
    if not same_tree:
        return None
    recorded = all(k in data for k in _COLLISION_RECORDS)
    if not recorded and need_records:
        return None
    arrays = {k: data[k] for k in ("rewards", "lengths", "collisions", "joint_limits", "forces", "sphere_centers")}
    arrays.update({k: data[k] for k in _COLLISION_RECORDS} if recorded else _unrecorded(arrays["collisions"]))
    meta = {"task": str(data["task"].item()), "controller": str(data["controller"].item())}
    return {**meta, "seed": int(data["seed"].item()), "frames": int(data["frames"].item()), **arrays}


#: The collision records of :class:`EvalResult`.
_COLLISION_RECORDS = ("first_collision", "first_collision_kind", "collision_kinds")
#: ``first_collision_kind`` of an episode with collisions whose records a cache does not hold.
UNRECORDED = "unrecorded"


def _unrecorded(collisions: np.ndarray) -> dict[str, np.ndarray]:
    """The collision records of a cache that predates them: no geom names, kind :data:`UNRECORDED` where an episode
    had a collision (``""`` where it had none), counts by kind −1 (unknown, never 0)."""
    n = len(collisions)
    kinds = np.where(np.asarray(collisions) > 0, UNRECORDED, "")
    return {
        "first_collision": np.full((n, 2), "", dtype=str),
        "first_collision_kind": kinds,
        "collision_kinds": np.full((n, len(COLLISION_KINDS)), -1),
    }


#: The trees a cache written before the tree options were stored can hold, in the stored (canonical, JSON) form:
#: no tree (VICES) or LEGACY_TREE_OPTIONS (every RMP-VICES run of that time; :func:`trainers.config.canonical_tree_options`
#: drops the build defaults, so the completed legacy options come out as LEGACY_TREE_OPTIONS).
_TREES_BEFORE_THE_KEY = frozenset({json.dumps(None), json.dumps(LEGACY_TREE_OPTIONS, sort_keys=True)})


# ---- Table I ---------------------------------------------------------------------------------------
def table_rows(results: list[EvalResult], split_collisions: bool = False) -> list[dict[str, object]]:
    """Table I rows per (controller, tree variant, task, training frames): episodes of its checkpoints (seeds) pooled.

    Runs of different budgets, or trained with different RMP trees, are never pooled (a results tree may hold
    both, e.g. ``results/b160``); a row's ``controller`` carries a non-default tree as ``rmp_vices [variant]``.
    ``split_collisions``: also the collisions per 100 episodes of each kind (:data:`KIND_COLUMNS`; they add up
    to ``collisions_per_100``)."""
    groups: dict[tuple[str, str, int], list[EvalResult]] = defaultdict(list)
    for r in results:
        groups[(_label(r), r.task, int(r.frames))].append(r)
    rows = []
    order = {"traj": 0, "door": 1, "block": 2}
    controllers = {"vices": 0, "rmp_vices": 1, "rmp_vices_metric_action": 2, "rmp_vices_metric_grad": 3}
    for (controller, task, frames), rs in sorted(
        groups.items(), key=lambda kv: (kv[0][2], controllers.get(split_variant_label(kv[0][0])[0], 9), order.get(kv[0][1], 9), kv[0][0])
    ):
        rewards = np.concatenate([r.rewards for r in rs])
        n = len(rewards)
        rows.append(
            {
                "controller": controller,
                "task": task,
                "frames": frames,
                "runs": len(rs),
                "episodes": n,
                "reward_mean": float(rewards.mean()),
                "reward_std": float(rewards.std()),
                "collisions_per_100": 100.0 * float(sum(r.collisions.sum() for r in rs)) / n,
                "joint_limits_per_100": 100.0 * float(sum(r.joint_limits.sum() for r in rs)) / n,
            }
        )
        if split_collisions:
            if any((r.collision_kinds < 0).any() for r in rs):
                raise ValueError(
                    "table_rows(split_collisions=True): a result has no collision records (an evaluation "
                    "cached before them); evaluate it with need_records=True"
                )
            by_kind = sum(r.collision_kinds.sum(axis=0) for r in rs)
            rows[-1].update({column: 100.0 * float(count) / n for column, count in zip(KIND_COLUMNS, by_kind)})
    return rows


def _label(result: EvalResult) -> str:
    """The controller's name, with its tree variant if the run's tree is not today's default (``rmp_vices [...]``)."""
    return variant_label(result.controller, result.variant)


_NAMES = {
    "vices": "VICES",
    "rmp_vices": "RMP-VICES",
    "rmp_vices_metric_action": "RMP-VICES + metric action",
    "rmp_vices_metric_grad": "RMP-VICES + metric (PPO gradient)",
    "traj": "traj-follow",
    "door": "door-open",
    "block": "block-push",
}


def write_table(rows: list[dict[str, object]], out_dir: Path, scene: SceneSpec | None = None) -> tuple[Path, Path]:
    """``table_i.md`` and ``table_i.csv`` in ``out_dir``; with a column per collision kind when the rows hold them
    (``table_rows(..., split_collisions=True)``); the markdown names ``scene`` if it is not the paper's."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out_dir / "table_i.csv", out_dir / "table_i.md"
    split = bool(rows) and all(column in rows[0] for column in KIND_COLUMNS)
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=TABLE_COLUMNS + (KIND_COLUMNS if split else ()))
        writer.writeheader()
        writer.writerows(rows)
    kinds = "".join(f" {kind.replace('_', ' ')} |" for kind in COLLISION_KINDS) if split else ""
    lines = [
        f"| controller | task | training frames | avg reward | collisions |{kinds} joint-limit events | runs | episodes |",
        "|---|---|---|---|---|" + "---|" * (len(COLLISION_KINDS) if split else 0) + "---|---|---|",
    ]
    for r in rows:
        by_kind = "".join(f" {r[column]:.0f} |" for column in KIND_COLUMNS) if split else ""
        lines.append(
            f"| {_name(str(r['controller']))} | {_NAMES.get(r['task'], r['task'])} | {_frames_label(int(r['frames']))} "
            f"| {r['reward_mean']:.0f} ± {r['reward_std']:.0f} | {r['collisions_per_100']:.0f} |{by_kind} {r['joint_limits_per_100']:.0f} "
            f"| {r['runs']} | {r['episodes']} |"
        )
    lines.append("")
    lines.append("Collisions and joint-limit events per 100 episodes (each ends its episode); reward: mean ± std over episodes.")
    if split:
        lines.append(
            "Collisions by what the robot touched (the contact pushing hardest at the event's onset): obstacle (an evaluation "
            "sphere), environment (floor, table, pedestal, door frame), task object (door panel or handle, block, by a part "
            "other than the hand), self (the robot itself)."
        )
    if scene is not None and scene.key() != PAPER_SCENE.key():
        lines.append(f"Scene: {describe_scene(scene)}.")
    md_path.write_text("\n".join(lines) + "\n")
    return md_path, csv_path


def describe_scene(scene: SceneSpec) -> str:
    """``"3 spheres of radius 0.07 m, sinusoidal (amplitude 0.05 m, 0.5 Hz)"``."""
    radius = f"radii {scene.radius[0]:g}–{scene.radius[1]:g} m" if isinstance(scene.radius, tuple) else f"radius {scene.radius:g} m"
    text = f"{scene.spheres} sphere{'s' if scene.spheres != 1 else ''} of {radius}, {scene.motion}"
    if scene.motion == "constant":
        text += f" ({scene.speed:g} m/s)"
    elif scene.motion == "sinusoidal":
        text += f" (amplitude {scene.amplitude:g} m, {scene.frequency:g} Hz)"
    if scene.volume is not None:
        text += f", volume {list(scene.volume[0])} … {list(scene.volume[1])} m"
    if scene.clearance is not None:
        text += f", clearance {scene.clearance:g} m"
    return text


def _name(label: str) -> str:
    """``"rmp_vices [joint_limit.nu_b=0]"`` → ``"RMP-VICES [joint_limit.nu_b=0]"``."""
    controller, variant = split_variant_label(label)
    return variant_label(_NAMES.get(controller, controller), variant)


def _frames_label(frames: int) -> str:
    """``163840`` → ``"164k"``, ``1503232`` → ``"1.50M"``."""
    return f"{frames / 1e6:.2f}M" if frames >= 1_000_000 else f"{frames / 1e3:.0f}k"


def budget_keys(results: list[EvalResult]) -> list[str]:
    """Each result's plot group: its controller, plus ``@<frames>`` where a (task, controller) has several budgets."""
    budgets: dict[tuple[str, str], set[int]] = defaultdict(set)
    for r in results:
        budgets[(r.task, _label(r))].add(int(r.frames))
    return [_label(r) + (f"@{_frames_label(int(r.frames))}" if len(budgets[(r.task, _label(r))]) > 1 else "") for r in results]


# ---- figures ----------------------------------------------------------------------------------------
#: The controllers of the paper's Fig. 4 and 5.
PAPER_CONTROLLERS = ("vices", "rmp_vices")


def task_default_tree(task: str, config_dir: str | Path | None = None) -> str:
    """The tree a ``task`` trains RMP-VICES with by default, as :class:`EvalResult` stores it (``tree_options``): today's
    ``DEFAULT_TREE_OPTIONS`` under the task's own ``tree_options`` (``configs/task/{task}.yaml``; the door has some)."""
    path = Path(config_dir or CONFIG_DIR) / "task" / f"{task}.yaml"
    given = OmegaConf.select(OmegaConf.load(path), "tree_options", default=None) if path.is_file() else None
    task_options = OmegaConf.to_container(given, resolve=True) if given else None
    return json.dumps(canonical_tree_options(complete_tree_options(resolved_tree_options(None, task_options))), sort_keys=True)


def is_default_row(result: EvalResult, default_trees: Mapping[str, str]) -> bool:
    """VICES, or RMP-VICES trained with its task's default tree (``default_trees``: :func:`task_default_tree` per task),
    on the task as it is by default (no task options, :func:`_tree_fields`)."""
    if result.controller not in PAPER_CONTROLLERS or not _default_task(result.variant):
        return False
    return result.controller == "vices" or result.tree_options == default_trees[result.task]


#: The questions of the variants figures, in file order: (name in the file name, title).  A run's question is the
#: first that matches (:func:`variant_question`), so a tree variant trained with another reward or learning setting
#: goes with that setting: the setting changes what is learned more than the tree option it is combined with.
VARIANT_QUESTIONS: tuple[tuple[str, str], ...] = (
    ("metric", "learned metrics"),
    ("training", "learning settings"),
    ("controller", "controller options"),
    ("robot", "other arms"),
    ("task", "task options"),
    ("tree", "tree options"),
    ("default", "the default rows"),
)
_QUESTION_LABELS = {
    "training": (TRAINING_LABEL,),
    "controller": (CONTROLLER_OPTIONS_LABEL,),
    "robot": (ROBOT_LABEL,),
    "task": (TASK_OPTIONS_LABEL, EPISODE_LABEL),
}


def variant_question(result: EvalResult) -> str:
    """Which variants figure a run that is not a default row belongs to (:data:`VARIANT_QUESTIONS`): ``"metric"`` for
    a learned-metric controller, else the first of ``training`` / ``controller`` / ``robot`` / ``task`` whose label part
    its ``variant`` carries, else ``"tree"`` (another tree, or RMP-VICES with the global tree on a task with its own)."""
    if result.controller not in PAPER_CONTROLLERS:
        return "metric"
    for question, labels in _QUESTION_LABELS.items():
        if any(label in result.variant for label in labels):
            return question
    return "tree"


def figure_groups(results: list[EvalResult]) -> tuple[list[int], dict[tuple[int, str], list[int]]]:
    """Which results each figure shows: ``(main, variants)``, indices into ``results``.

    ``main`` (Fig. 4 and 5): per task the default rows (:func:`is_default_row`) of the largest budget that has one,
    the paper's budget in the shipped results; a task without a default row: all its runs of its largest budget.
    ``variants``: per ``(budget in agent frames, question)`` (:func:`variant_question`) the runs of that budget and
    question that ``main`` does not show, with the default rows of the same budget and tasks for reference; default
    rows of a smaller budget that none of those holds go to ``(budget, "default")``."""
    trees = {task: task_default_tree(task) for task in {r.task for r in results}}
    defaults = {i for i, r in enumerate(results) if is_default_row(r, trees)}
    main: list[int] = []
    for task in sorted(trees):
        mine = [i for i, r in enumerate(results) if r.task == task]
        pool = [i for i in mine if i in defaults] or mine
        top = max(int(results[i].frames) for i in pool)
        main += [i for i in pool if int(results[i].frames) == top]
    shown = set(main)
    variants: dict[tuple[int, str], list[int]] = defaultdict(list)
    for i, r in enumerate(results):
        if i not in shown and i not in defaults:
            variants[(int(r.frames), variant_question(r))].append(i)
    for (frames, _), these in variants.items():
        tasks = {results[i].task for i in these}
        these += [i for i in defaults if int(results[i].frames) == frames and results[i].task in tasks]
        these.sort()
    # default rows of a smaller budget that no variants figure holds for reference: a figure of their own
    placed = shown.union(*variants.values())
    for i, r in enumerate(results):
        if i not in placed:
            variants[(int(r.frames), "default")].append(i)
    order = [name for name, _ in VARIANT_QUESTIONS]
    return sorted(main), dict(sorted(variants.items(), key=lambda item: (item[0][0], order.index(item[0][1]))))


def _own_tree_name(task: str) -> str:
    """``"the door's tree"``: how the figures name a task's own default tree (one that differs from the global one)."""
    return f"the {_NAMES.get(task, task).split('-')[0]}'s tree"


def _figure_key(result: EvalResult, default_trees: Mapping[str, str]) -> str:
    """A result's group in a variants figure: the controller with its tree variant; a task's own default tree (the
    door's) is named as such rather than by its difference from the global default."""
    own = result.variant and _default_task(result.variant)
    if result.controller == "rmp_vices" and own and result.tree_options == default_trees[result.task]:
        return variant_label(result.controller, _own_tree_name(result.task))
    return _label(result)


def write_figures(results: list[EvalResult], out_dir: Path) -> dict[str, Path]:
    """Fig. 4 and 5 of the default rows, and a pair of figures per budget and question with other trees, controllers
    or settings (:func:`figure_groups`); returns the files by output name.  Variant figures in ``out_dir`` that this
    set of results no longer makes are removed."""
    main, variants = figure_groups(results)
    trees = {task: task_default_tree(task) for task in {r.task for r in results}}
    outputs: dict[str, Path] = {}

    def pair(indices: list[int], keys: list[str], titles: dict[str, str], suffix: str) -> None:
        chosen = [results[i] for i in indices]
        forces, curves = out_dir / f"collision_forces{suffix}.png", out_dir / f"training_curves{suffix}.png"
        outputs[f"collision_forces{suffix}_png"] = plot_collision_forces(chosen, forces, keys=keys, titles=titles)
        runs = [(r.task, key, r.seed, _run_dir_of(Path(r.checkpoint))) for r, key in zip(chosen, keys)]
        outputs[f"training_curves{suffix}_png"] = plot_training_curves(runs, curves, titles=titles)

    titles = {results[i].task: f"{_frames_label(int(results[i].frames))} frames" for i in main}
    own = {
        r.task
        for r in (results[i] for i in main)
        if r.controller == "rmp_vices" and r.variant and _default_task(r.variant) and r.tree_options == trees[r.task]
    }
    for task in own:
        titles[task] += f", RMP-VICES with {_own_tree_name(task)}"
    # the main figure holds one tree per controller and task: its groups are the controllers
    main_keys = [results[i].controller if is_default_row(results[i], trees) else _label(results[i]) for i in main]
    pair(main, main_keys, titles, "")
    questions = dict(VARIANT_QUESTIONS)
    for (frames, question), indices in variants.items():
        label = _frames_label(frames)
        heading = {results[i].task: f"{questions[question]} at {label} frames" for i in indices}
        pair(indices, [_figure_key(results[i], trees) for i in indices], heading, f"_variants_{label}_{question}")
    # a rebuild over other runs (a budget or question no longer present) would leave the old pair beside the new ones
    written = {Path(path).name for path in outputs.values()}
    for pattern in ("collision_forces_variants_*.png", "training_curves_variants_*.png"):
        for stale in out_dir.glob(pattern):
            if stale.name not in written:
                stale.unlink()
    return outputs


def write_episodes(results: list[EvalResult], path: Path) -> Path:
    """One CSV row per evaluated episode: its outcome, then its first collision (geom names, the robot's first, and
    kind; empty without one) and its collisions by kind."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        header = ["controller", "task", "seed", "episode", "reward", "length", "collisions", "joint_limits", "checkpoint"]
        header += ["first_collision_geom1", "first_collision_geom2", "first_collision_kind", *(f"collisions_{k}" for k in COLLISION_KINDS)]
        writer.writerow(header)
        for r in results:
            for k in range(len(r.rewards)):
                writer.writerow(
                    [r.controller, r.task, r.seed, k, r.rewards[k], r.lengths[k], r.collisions[k], r.joint_limits[k], r.checkpoint]
                    + [*r.first_collision[k], r.first_collision_kind[k], *r.collision_kinds[k].tolist()]
                )
    return path


# ---- rollout gif -------------------------------------------------------------------------------------
def write_rollout_gif(path: str | Path, out: Path, *, steps: int, seed: int, scene: SceneSpec = PAPER_SCENE) -> Path | str:
    """A gif of episode 0 of the evaluation scenes under the deterministic policy (one frame per agent step).

    Returns the file, or the reason it was skipped (no OpenGL, no image writer).
    """
    from envs.render import EnvRenderer, gl_unavailable_reason, write_rollout

    reason = gl_unavailable_reason()
    if reason is not None:
        return f"skipped: {reason}"
    state = load_checkpoint(path)
    cfg, actor = load_policy(state)
    env = protocol_env(cfg, state, 1, int(cfg.env.episode_steps), scene)
    seed_protocol_episodes(env, seed, 0)
    frames = []
    try:
        with (
            EnvRenderer(env.base_env, height=240, width=320) as renderer,
            torch.no_grad(),
            set_exploration_type(ExplorationType.DETERMINISTIC),
        ):
            td = env.reset()
            frames.append(renderer.render(0))
            for _ in range(steps):
                td = env.step(actor(td))
                frames.append(renderer.render(0))
                if bool(td.get(("next", "done")).any()):
                    break
                td = env.step_mdp(td)
        return write_rollout(frames, out, fps=10)
    except (ImportError, RuntimeError) as err:  # a missing image writer or a GL context that fails late
        return f"skipped: {err}"
    finally:
        env.close()


# ---- the command -------------------------------------------------------------------------------------
def find_checkpoints(results_dir: str | Path) -> list[Path]:
    """Every run's ``checkpoints/last.pt`` under ``results_dir``, sorted."""
    return sorted(Path(results_dir).rglob(f"checkpoints/{LAST}"))


@contextmanager
def intra_op_threads(threads: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(threads)`` (``None``: as it is) and restore the count after it."""
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def run_evaluation(cfg: DictConfig) -> dict[str, Path | str]:
    """``rmp-vices evaluate``: evaluate one checkpoint or (``all``) every run under ``results_dir``; write the outputs."""
    validate_eval_config(cfg)
    scene = eval_scene(cfg)
    cache_dir = None if not cfg.out_dir else Path(cfg.out_dir) / "cache"  # with out_dir, nothing is written elsewhere
    if cfg.all:
        checkpoints = find_checkpoints(cfg.results_dir)
        if not checkpoints:
            raise ConfigError(f"'results_dir' {cfg.results_dir!r} holds no checkpoints/{LAST}")
        out_dir = Path(cfg.out_dir or Path(cfg.results_dir) / "evaluation")
    else:
        checkpoint = Path(cfg.checkpoint)
        checkpoints = [checkpoint]
        out_dir = Path(cfg.out_dir or checkpoint_location(checkpoint)[1] / "evaluation")
    out_dir.mkdir(parents=True, exist_ok=True)
    results = [
        cached_evaluate_checkpoint(
            path,
            episodes=int(cfg.episodes),
            episode_steps=cfg.episode_steps,
            num_envs=int(cfg.num_envs),
            seed=int(cfg.seed),
            scene=scene,
            cache_dir=cache_dir,
            need_records=bool(cfg.get("split_collisions", False)),
            torch_threads=cfg.get("torch_threads"),
        )
        for path in checkpoints
    ]
    md, csv_path = write_table(table_rows(results, split_collisions=bool(cfg.get("split_collisions", False))), out_dir, scene=scene)
    outputs: dict[str, Path | str] = {
        "table_md": md,
        "table_csv": csv_path,
        "episodes_csv": write_episodes(results, out_dir / "episodes.csv"),
    }
    outputs.update(write_figures(results, out_dir))
    if cfg.gif:
        done: set[tuple[str, str]] = set()
        for r in results:
            if (r.task, r.controller) not in done:
                done.add((r.task, r.controller))
                key = f"gif_{r.task}_{r.controller}"
                outputs[key] = write_rollout_gif(
                    r.checkpoint,
                    out_dir / f"rollout_{r.task}_{r.controller}.gif",
                    steps=int(cfg.gif_steps),
                    seed=int(cfg.seed),
                    scene=scene,
                )
    return outputs


def _run_dir_of(checkpoint: Path) -> Path:
    return checkpoint_location(checkpoint)[1]


def summary(result: EvalResult) -> str:
    """One line: reward mean ± std, events per 100 episodes."""
    n = len(result.rewards)
    return (
        f"{result.task}/{result.controller}/seed{result.seed}: reward {result.rewards.mean():.1f} ± {result.rewards.std():.1f}, "
        f"collisions {100 * result.collisions.sum() / n:.0f}, joint-limit events {100 * result.joint_limits.sum() / n:.0f} per 100 episodes"
        + ("" if math.isfinite(result.rewards.mean()) else " (non-finite rewards!)")
    )
