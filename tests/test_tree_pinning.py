"""Pinned tree options: a run records the RMP tree it trains with, and evaluates and resumes with that tree
whatever ``DEFAULT_TREE_OPTIONS`` says later; runs saved before pinning get ``LEGACY_TREE_OPTIONS``.

One tiny RMP-VICES run (2 batches, real MuJoCo env) and one VICES run; the defaults are changed under them with
``monkeypatch`` and the *built* env's joint-limit leaf is inspected, so the tests check the tree that runs, not
only the config.
"""

from __future__ import annotations

import copy
import io
import json
from contextlib import redirect_stdout

import numpy as np
import pytest
from omegaconf import OmegaConf

import rmp_torch.transforms as transforms
import rmp_torch.tree_config as tree_config
from rmp_torch.leaves import CollisionDamper, JointLimit
from trainers import evaluate as evaluate_module
from trainers.checkpoint import load_checkpoint
from trainers.cli import main
from trainers.config import (
    LEGACY_TREE_OPTIONS,
    ConfigError,
    complete_tree_options,
    compose_config,
    resolved_tree_options,
    tree_variant,
    upgrade_run_config,
    validate_train_config,
)
from trainers.evaluate import (
    EvalResult,
    cached_evaluate_checkpoint,
    load_policy,
    protocol_env,
    table_rows,
    with_deployed_tree,
    write_table,
)
from trainers.ppo import PPOTrainer, check_resumable

TINY = ["env.compile_tree=false", "env.num_envs=2", "env.episode_steps=4", "env.ticks=2", "collector.frames_per_batch=8"]
TINY += ["collector.batches=2", "loss.mini_batch_size=4", "loss.ppo_epochs=1", "checkpoint.every=1", "logger.progress=false"]
EVAL = {"episodes": 2, "episode_steps": 2, "num_envs": 2, "seed": 5}
#: How a row label names the tiny runs' 4-step episodes (not the trainer's default length), after any tree variant,
#: and their 2 envs, 2 ticks and small PPO batches (not the trainer's learning settings).
TINY_EPISODE = (
    "episode: 4 steps, training: collector.frames_per_batch=8, env.num_envs=2, env.ticks=2, loss.mini_batch_size=4, loss.ppo_epochs=1"
)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("pinned")
    for controller in ("rmp_vices", "vices"):
        with redirect_stdout(io.StringIO()):
            assert main(["train", *TINY, f"controller={controller}", f"output_dir={root}"]) == 0
    return {"root": root, "rmp": root / "traj" / "rmp_vices" / "seed0", "vices": root / "traj" / "vices" / "seed0"}


def _joint_limit_nu_b(state: dict) -> float:
    """``nu_b`` of the joint-limit leaf in the evaluation env that ``state`` (a checkpoint) builds."""
    cfg, _ = load_policy(state)
    env = protocol_env(cfg, state, 1, 2)
    try:
        (rmp,) = [t for t in env.transform if isinstance(t, transforms.RMPVICESTransform)]
        (leaf,) = [m for m in rmp.tree.modules() if isinstance(m, JointLimit)]
        return float(leaf.nu_b)
    finally:
        env.close()


def _changed_defaults(nu_b: float) -> dict:
    options = copy.deepcopy(tree_config.DEFAULT_TREE_OPTIONS)
    options["joint_limit"]["nu_b"] = nu_b
    return options


def test_a_new_run_records_the_resolved_tree(runs):
    state = load_checkpoint(runs["rmp"])
    assert state["cfg"]["controller"]["kwargs"]["tree_options"] == resolved_tree_options(None) == tree_config.DEFAULT_TREE_OPTIONS
    saved = OmegaConf.load(runs["rmp"] / "config.yaml")
    assert OmegaConf.to_container(saved.controller.kwargs.tree_options) == tree_config.DEFAULT_TREE_OPTIONS
    # VICES has no tree: nothing is added to its config
    assert "tree_options" not in load_checkpoint(runs["vices"])["cfg"]["controller"]["kwargs"]


def test_a_user_option_is_pinned_over_the_defaults():
    cfg = compose_config("train", [*TINY, "controller=rmp_vices", "+controller.kwargs.tree_options={joint_damping:false}"])
    pinned = PPOTrainer(cfg).cfg.controller.kwargs.tree_options
    assert OmegaConf.to_container(pinned) == {**tree_config.DEFAULT_TREE_OPTIONS, "joint_damping": False}
    assert "tree_options" not in cfg.controller.kwargs or cfg.controller.kwargs.tree_options == {"joint_damping": False}  # not mutated


def _door_leaves(cfg) -> tuple[set[str], list[bool]]:
    """Leaf names of the RMP tree that ``make_env(cfg)`` builds, and the ``moving`` flags of its plane maps."""
    from rmp_torch.maps import DistanceToPlanes
    from trainers.environment import make_env

    env = make_env(cfg, num_envs=1, seed=0, episode_steps=1)
    try:
        (rmp,) = [t for t in env.transform if isinstance(t, transforms.RMPVICESTransform)]
        leaves = {name for _, node in rmp.tree.nodes() for name in node.leaves}
        return leaves, [m.moving for m in rmp.tree.modules() if isinstance(m, DistanceToPlanes)]
    finally:
        env.close()


def test_the_door_task_options_sit_between_the_defaults_and_the_controllers():
    """``task.tree_options`` (configs/task/door.yaml) over ``DEFAULT_TREE_OPTIONS``, under the controller's own; the
    env built from the unpinned config has the door's leaves (the hand's own panel damper, moving planes)."""
    door = compose_config("train", [*TINY, "task=door", "controller=rmp_vices"])
    task = OmegaConf.to_container(door.task.tree_options)
    assert task and task.get("moving_planes") is True and task.get("hand_geoms")
    pinned = OmegaConf.to_container(PPOTrainer(door).cfg.controller.kwargs.tree_options)
    assert pinned == {**tree_config.DEFAULT_TREE_OPTIONS, **task}
    leaves, moving = _door_leaves(door)
    assert "contact_plane_damper" in leaves and moving == [True, True]
    # the controller's option wins over the task's, per top-level key
    override = compose_config(
        "train", [*TINY, "task=door", "controller=rmp_vices", "+controller.kwargs.tree_options={moving_planes:false}"]
    )
    assert OmegaConf.to_container(PPOTrainer(override).cfg.controller.kwargs.tree_options) == {
        **tree_config.DEFAULT_TREE_OPTIONS,
        **task,
        "moving_planes": False,
    }
    assert _door_leaves(override)[1] == [False, False]
    # the other tasks keep the defaults
    traj = compose_config("train", [*TINY, "task=traj", "controller=rmp_vices"])
    assert OmegaConf.to_container(PPOTrainer(traj).cfg.controller.kwargs.tree_options) == tree_config.DEFAULT_TREE_OPTIONS
    with pytest.raises(ConfigError, match=r"'task.tree_options.bogus'"):
        validate_train_config(compose_config("train", [*TINY, "task=door", "controller=vices", "+task.tree_options.bogus=1"]))


def test_a_checkpoint_evaluates_with_its_own_tree_after_the_defaults_change(runs, monkeypatch):
    state = load_checkpoint(runs["rmp"])
    trained = float(tree_config.DEFAULT_TREE_OPTIONS["joint_limit"]["nu_b"])
    assert _joint_limit_nu_b(state) == trained
    monkeypatch.setattr(tree_config, "DEFAULT_TREE_OPTIONS", _changed_defaults(7.0))
    assert _joint_limit_nu_b(state) == trained  # pinned: the new default is not used
    # a run saved before pinning (no tree options) builds the tree of that time, not today's default
    legacy = copy.deepcopy(state)
    legacy["cfg"]["controller"]["kwargs"].pop("tree_options")
    assert _joint_limit_nu_b(legacy) == LEGACY_TREE_OPTIONS["joint_limit"]["nu_b"] == 0.0
    upgraded = upgrade_run_config(OmegaConf.create(legacy["cfg"])).controller.kwargs.tree_options
    assert upgraded == complete_tree_options(LEGACY_TREE_OPTIONS) and upgraded.sphere_collision is None


def test_an_option_the_defaults_gain_later_does_not_reach_an_older_pinned_run(runs, monkeypatch):
    """A run pinned before ``DEFAULT_TREE_OPTIONS`` had ``sphere_collision`` was built with the paper's sphere damper;
    the transform merges its options over today's defaults, so the missing key must be filled with the build default."""
    state = load_checkpoint(runs["rmp"])
    older = copy.deepcopy(state)
    older["cfg"]["controller"]["kwargs"]["tree_options"].pop("sphere_collision")
    monkeypatch.setattr(tree_config, "DEFAULT_TREE_OPTIONS", {**tree_config.DEFAULT_TREE_OPTIONS, "sphere_collision": {"repulsion": 9.0}})
    for checkpoint, repulsion in (
        (older, 0.0),
        (state, float(state["cfg"]["controller"]["kwargs"]["tree_options"]["sphere_collision"]["repulsion"])),
    ):
        cfg, _ = load_policy(checkpoint)
        env = protocol_env(cfg, checkpoint, 1, 2)
        try:
            (rmp,) = [t for t in env.transform if isinstance(t, transforms.RMPVICESTransform)]
            dampers = {n.split(".")[-1]: m for n, m in rmp.tree.named_modules() if isinstance(m, CollisionDamper)}
            assert dampers["sphere_damper"].repulsion == repulsion and dampers["plane_damper"].repulsion == 0.0
        finally:
            env.close()


def test_resuming_after_the_defaults_change_names_the_tree_options(runs, monkeypatch):
    cfg = compose_config("train", [*TINY, f"run_dir={runs['rmp']}"])
    monkeypatch.setattr(tree_config, "DEFAULT_TREE_OPTIONS", _changed_defaults(7.0))
    with pytest.raises(ConfigError, match=r"controller\.kwargs\.tree_options\.joint_limit\.nu_b"):
        PPOTrainer(cfg).maybe_resume()


def test_resuming_checks_the_task_tree_options_through_the_pinned_tree(runs):
    """``task.tree_options`` acts only through the pinned options: a run saved before the key (none in its config)
    resumes under task options that pin the same tree, and a task option that changes the tree is named there."""
    state = load_checkpoint(runs["rmp"])
    assert "tree_options" in state["cfg"]["task"]
    older = copy.deepcopy(state)
    older["cfg"]["task"].pop("tree_options")
    same = compose_config("train", [*TINY, f"run_dir={runs['rmp']}", "+task.tree_options.joint_damping=true"])
    check_resumable(upgrade_run_config(OmegaConf.create(older["cfg"])), PPOTrainer(same).cfg)
    other = compose_config("train", [*TINY, f"run_dir={runs['rmp']}", "+task.tree_options.joint_damping=false"])
    with pytest.raises(ConfigError, match=r"controller\.kwargs\.tree_options\.joint_damping"):
        check_resumable(upgrade_run_config(OmegaConf.create(older["cfg"])), PPOTrainer(other).cfg)


def test_the_evaluation_cache_is_keyed_by_the_tree(runs, monkeypatch):
    first = cached_evaluate_checkpoint(runs["rmp"], **EVAL)
    assert json.loads(first.tree_options) == tree_config.DEFAULT_TREE_OPTIONS and first.variant == TINY_EPISODE
    (cache,) = (runs["rmp"] / "evaluation").glob("result_last_*_s5_*.npz")

    def refuse(*args, **kwargs):
        raise AssertionError("evaluated afresh")

    monkeypatch.setattr(evaluate_module, "evaluate_checkpoint", refuse)
    assert cached_evaluate_checkpoint(runs["rmp"], **EVAL).tree_options == first.tree_options  # same tree: reused

    def rewrite(**changes):  # the cache file with some fields replaced or (None) removed, still newer than the checkpoint
        data = dict(np.load(cache, allow_pickle=False))
        for key, value in changes.items():
            data.pop(key) if value is None else data.__setitem__(key, value)
        np.savez(cache, **data)

    rewrite(tree_options=np.array(json.dumps(LEGACY_TREE_OPTIONS, sort_keys=True)))  # evaluated with another tree
    with pytest.raises(AssertionError, match="afresh"):
        cached_evaluate_checkpoint(runs["rmp"], **EVAL)
    rewrite(tree_options=None)  # a cache from before the key: it was the legacy tree, not this run's
    with pytest.raises(AssertionError, match="afresh"):
        cached_evaluate_checkpoint(runs["rmp"], **EVAL)
    # VICES: an old-format cache (no tree field) is still valid, as VICES has no tree
    monkeypatch.undo()
    cached_evaluate_checkpoint(runs["vices"], **EVAL)
    (vices_cache,) = (runs["vices"] / "evaluation").glob("result_last_*_s5_*.npz")
    data = dict(np.load(vices_cache, allow_pickle=False))
    assert json.loads(str(data.pop("tree_options"))) is None
    np.savez(vices_cache, **data)
    monkeypatch.setattr(evaluate_module, "evaluate_checkpoint", refuse)
    assert cached_evaluate_checkpoint(runs["vices"], **EVAL).variant == TINY_EPISODE


def test_tree_variant_labels_and_table_rows_keep_trees_apart(tmp_path):
    assert tree_variant(None) == "" and tree_variant(resolved_tree_options(None)) == ""
    assert tree_variant(complete_tree_options(LEGACY_TREE_OPTIONS)) == "joint_limit.nu_b=0, sphere_collision=None"
    assert tree_variant({**resolved_tree_options(None), "joint_damping": False}) == "joint_damping=False"
    # an option present on one side only is one entry, not one per sub-key
    assert tree_variant({k: v for k, v in resolved_tree_options(None).items() if k != "damping"}) == "damping=-"
    assert tree_variant({**resolved_tree_options(None), "extra": {"a": 1}}) == "extra={'a': 1}"

    def result(variant: str, reward: float) -> EvalResult:
        e = np.zeros(2)
        return EvalResult(
            "door", "rmp_vices", 0, "x", 8, np.full(2, reward), e + 3, e, e, np.zeros(0), np.zeros((2, 2, 3)), variant=variant
        )

    rows = table_rows([result("", 1.0), result("joint_limit.nu_b=0", 2.0), result("", 3.0)])
    assert [(r["controller"], r["runs"], r["reward_mean"]) for r in rows] == [
        ("rmp_vices", 2, 2.0),
        ("rmp_vices [joint_limit.nu_b=0]", 1, 2.0),
    ]
    md, _ = write_table(rows, tmp_path)
    assert "| RMP-VICES [joint_limit.nu_b=0] | door-open |" in md.read_text()


@pytest.mark.parametrize(
    "overrides, field",
    [
        (["controller=rmp_vices", "+controller.kwargs.tree_options={bogus:1}"], "controller.kwargs.tree_options.bogus"),
        (["controller=rmp_vices", "+controller.kwargs.tree_options=3"], "controller.kwargs.tree_options"),
        (["controller=rmp_vices_metric_grad", "+controller.policy.tree_options.bogus=1"], "controller.policy.tree_options.bogus"),
    ],
)
def test_bad_tree_options_name_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        validate_train_config(compose_config("train", overrides))


def test_a_policy_deploys_under_another_tree_and_the_result_names_it(runs):
    state = load_checkpoint(runs["rmp"])
    joint_limit = {**tree_config.DEFAULT_TREE_OPTIONS["joint_limit"], "nu_b": 7.0}
    deployed = with_deployed_tree(state, {"joint_limit": joint_limit})
    assert _joint_limit_nu_b(deployed) == 7.0  # the env that runs has the deployed leaf
    kept = deployed["cfg"]["controller"]["kwargs"]["tree_options"]
    assert {k: v for k, v in kept.items() if k != "joint_limit"} == {
        k: v for k, v in state["cfg"]["controller"]["kwargs"]["tree_options"].items() if k != "joint_limit"
    }  # the other options stay the run's own
    assert state["cfg"]["controller"]["kwargs"]["tree_options"]["joint_limit"]["nu_b"] != 7.0  # not mutated
    result = evaluate_module.evaluate_checkpoint(runs["rmp"], **EVAL, tree_options={"joint_limit": joint_limit})
    assert result.variant == f"joint_limit.nu_b=7, {TINY_EPISODE}" and json.loads(result.tree_options)["joint_limit"]["nu_b"] == 7.0
    with pytest.raises(ConfigError, match=r"tree_options\.no_such_leaf"):
        with_deployed_tree(state, {"no_such_leaf": 1})
    with pytest.raises(ConfigError, match="rmp_vices run.*'vices'"):
        with_deployed_tree(load_checkpoint(runs["vices"]), {"joint_damping": False})
