"""Adversarial inputs: huge but finite commands and states stay finite, bounded and in the right direction.

Oracles: the cap's closed form (``q̈ = cap · f̂`` for an identity metric), the float64 solve of the same problem
scaled into range, and the unchanged digits of ordinary solves.
"""

from __future__ import annotations

import pytest
import torch
from conftest import train_killed_after

from rmp_torch.resolve import resolve
from rmp_torch.rmp_vices import build_rmp_vices_tree
from rmp_torch.robots.jaco2 import jaco2
from rmp_torch.scenes import random_context

CAP = 1e3


@pytest.mark.parametrize(
    ("dtype", "magnitude"), [(torch.float32, 1e30), (torch.float32, 3e38), (torch.float64, 1e200), (torch.float64, 1e300)]
)
def test_a_huge_force_comes_back_as_the_capped_vector(dtype, magnitude):
    """Before: ``q̈·q̈`` overflowed and the cap returned 0 instead of ``cap · f̂``."""
    gen = torch.Generator().manual_seed(0)
    direction = torch.randn(5, 7, generator=gen, dtype=torch.float64)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    metric = torch.eye(7, dtype=dtype).expand(5, 7, 7).clone()
    qdd = resolve(metric, (direction * magnitude).to(dtype), max_accel=CAP)
    assert torch.isfinite(qdd).all()
    torch.testing.assert_close(qdd.double(), CAP * direction, rtol=1e-5, atol=1e-3)


def test_a_huge_ill_conditioned_problem_matches_float64_in_range():
    """A non-PSD metric (the eigen fallback) with entries near float32's limit: its answer is the float64 answer of
    the same problem divided by 1e30, capped."""
    gen = torch.Generator().manual_seed(1)
    a = torch.randn(4, 7, 7, generator=gen, dtype=torch.float64)
    metric = a @ a.transpose(-1, -2)
    metric[:, 0, 0] = -metric[:, 0, 0]  # indefinite: Cholesky fails, the eigen pseudo-inverse answers
    force = torch.randn(4, 7, generator=gen, dtype=torch.float64)
    want = resolve(metric, force, eps_rel=1e-9, max_accel=None)
    want = want * torch.clamp(CAP / want.norm(dim=-1, keepdim=True), max=1.0)
    got = resolve((metric * 1e30).float(), (force * 1e30).float(), eps_rel=1e-9, max_accel=CAP)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got.double(), want, rtol=2e-3, atol=1e-2)


def test_ordinary_solves_keep_their_digits():
    """The power-of-two scaling is exact: the same bits as the unscaled regularised solve."""
    gen = torch.Generator().manual_seed(2)
    a = torch.randn(8, 7, 7, generator=gen, dtype=torch.float64)
    metric = a @ a.transpose(-1, -2) * 37.3
    force = torch.randn(8, 7, generator=gen, dtype=torch.float64) * 0.01
    eps = 8 * torch.finfo(torch.float32).eps * torch.diagonal(metric, dim1=-2, dim2=-1).sum(-1) / 7  # the default ε
    regularised = metric + eps[:, None, None] * torch.eye(7, dtype=torch.float64)
    plain = torch.cholesky_solve(force[..., None], torch.linalg.cholesky(regularised))[..., 0]
    assert torch.equal(resolve(metric, force, max_accel=None), plain)


@pytest.mark.parametrize("options", ["paper", "default"])
def test_float32_and_float64_trees_agree_in_task_space(options):
    """One regulariser for every dtype: float32 solves float64's problem to float32's precision.  Before, ε was
    ``8 eps(dtype) tr M / n`` and the two disagreed by > 1 % in a third of random states (median 1e-3)."""
    from rmp_torch.transforms import DEFAULT_TREE_OPTIONS

    robot = jaco2()
    kwargs = DEFAULT_TREE_OPTIONS if options == "default" else {}
    tree32, tree64 = build_rmp_vices_tree(robot, **kwargs), build_rmp_vices_tree(robot, **kwargs).double()
    q, qd, ctx = random_context(robot, 512, torch.Generator().manual_seed(5), dtype=torch.float64)
    with torch.no_grad():
        r32 = tree32(q.float(), qd.float(), {k: v.float() for k, v in ctx.items()}, keep=True)
        r64 = tree64(q, qd, ctx, keep=True)

    def task_accel(result):
        parts = [
            torch.einsum("bmn,bn->bm", result.states[n].J.double()[:, 0], result.qdd.double()) + result.states[n].Jdqd.double()[:, 0]
            for n in ("ee_position", "ee_rotation")
        ]
        return torch.cat(parts, -1)

    a32, a64 = task_accel(r32), task_accel(r64)
    rel = (a32 - a64).norm(dim=-1) / a64.norm(dim=-1)
    assert float(rel.median()) < 1e-4, float(rel.median())
    assert float(rel.quantile(0.9)) < 1e-3, float(rel.quantile(0.9))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_tree_stays_finite_and_capped_at_absurd_joint_speeds(dtype):
    """``q̇ = 1e20`` passes the input checks (finite); before, the eigen fallback failed to converge on it."""
    robot = jaco2()
    tree = build_rmp_vices_tree(robot).to(dtype)
    q, qd, ctx = random_context(robot, 6, torch.Generator().manual_seed(3), dtype=dtype)
    qd = torch.sign(torch.randn(6, 7, generator=torch.Generator().manual_seed(4), dtype=dtype)) * 1e20
    qdd = tree(q, qd, ctx).qdd
    assert torch.isfinite(qdd).all()
    assert (qdd.norm(dim=-1) <= CAP * (1 + 1e-5)).all()


# ---- hyper-parameters that poison a run -------------------------------------------------------------
TINY = [
    "env.compile_tree=false",
    "env.num_envs=2",
    "env.episode_steps=4",
    "env.ticks=2",
    "collector.frames_per_batch=8",
    "collector.batches=2",
    "collector.workers=0",
    "loss.mini_batch_size=4",
    "loss.ppo_epochs=2",
    "loss.compile_update=false",
    "checkpoint.every=1",
    "logger.progress=false",
]


@pytest.mark.parametrize(
    "override",
    [
        "optim.lr=inf",
        "optim.lr=nan",
        "optim.max_grad_norm=nan",
        "loss.entropy_coef=inf",
        "loss.critic_coef=nan",
        "optim.eps=-inf",
        "obs_norm.decay=nan",
        "model.scale_lb=-1",
        "model.actor_init_gain=nan",
    ],
)
def test_non_finite_hyper_parameters_are_refused_before_any_work(override, tmp_path, capsys):
    from trainers.cli import main

    assert main(["train", *TINY, override, f"run_dir={tmp_path / 'run'}"]) == 2
    field = override.split("=")[0]
    assert f"'{field}'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_diverging_update_stops_without_a_checkpoint(tmp_path, capsys):
    """A finite but absurd learning rate drives the parameters to inf/NaN: the run stops naming what went non-finite,
    and writes no checkpoint that evaluation or resume would load."""
    from trainers.cli import main

    assert main(["train", *TINY, "optim.lr=1e30", f"run_dir={tmp_path}"]) == 3
    err = capsys.readouterr().err
    assert "training stopped: batch 1:" in err and ("parameter '" in err or "loss '" in err)
    assert not list((tmp_path / "checkpoints").glob("*.pt")) if (tmp_path / "checkpoints").exists() else True


# ---- corrupt checkpoints ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """2 batches, a checkpoint after each (batch_000001.pt, batch_000002.pt, last.pt)."""
    from trainers.cli import main

    root = tmp_path_factory.mktemp("ckpt")
    assert main(["train", *TINY, f"run_dir={root / 'run'}"]) == 0
    return root / "run"


def _corrupt(path, kind: str) -> None:
    if kind == "random":
        path.write_bytes(bytes(range(256)) * 8)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "list":
        torch.save([1, 2, 3], path)
    elif kind == "truncated":
        path.write_bytes(path.read_bytes()[:1000])


@pytest.mark.parametrize("kind", ["random", "empty", "list", "truncated"])
def test_a_corrupt_checkpoint_is_named(finished_run, tmp_path, kind):
    from trainers.checkpoint import CheckpointError, load_checkpoint

    bad = tmp_path / "model.pt"
    bad.write_bytes((finished_run / "checkpoints" / "last.pt").read_bytes())
    _corrupt(bad, kind)
    with pytest.raises(CheckpointError, match=r"model\.pt: "):
        load_checkpoint(bad)


def test_resume_falls_back_to_the_newest_intact_checkpoint(finished_run, tmp_path):
    import shutil

    from trainers.config import compose_config
    from trainers.ppo import PPOTrainer

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    _corrupt(run / "checkpoints" / "last.pt", "truncated")
    (run / "checkpoints" / "batch_000003.tmp").write_bytes(b"partial")
    trainer = PPOTrainer(compose_config("train", [*TINY, f"run_dir={run}", "collector.batches=3"]))
    with pytest.warns(UserWarning, match=r"resuming from batch_000002\.pt: .*last\.pt"):
        assert trainer.maybe_resume()
    assert trainer.state.batch == 2
    assert not list((run / "checkpoints").glob("*.tmp"))
    for path in (run / "checkpoints").glob("*.pt"):
        _corrupt(path, "empty")
    from trainers.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="no intact checkpoint"):
        PPOTrainer(compose_config("train", [*TINY, f"run_dir={run}"])).maybe_resume()


def test_evaluate_names_a_corrupt_checkpoint(finished_run, tmp_path, capsys):
    from trainers.cli import main

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    assert main(["evaluate", f"checkpoint={bad}", "episodes=1", "num_envs=1", f"out_dir={tmp_path}"]) == 2
    assert "bad.pt" in capsys.readouterr().err


# ---- the evaluation cache ---------------------------------------------------------------------------
def test_two_checkpoints_with_one_name_get_their_own_evaluations(finished_run, tmp_path):
    """``ev/a/model.pt`` and ``ev/b/model.pt`` (different weights): each is evaluated, its cache lives in its own
    directory, keyed on its bytes; a cache whose checkpoint changed is not reused."""
    import shutil

    from trainers.evaluate import cached_evaluate_checkpoint

    a, b = tmp_path / "ev" / "a" / "model.pt", tmp_path / "ev" / "b" / "model.pt"
    a.parent.mkdir(parents=True)
    b.parent.mkdir(parents=True)
    shutil.copy(finished_run / "checkpoints" / "batch_000001.pt", a)
    shutil.copy(finished_run / "checkpoints" / "batch_000002.pt", b)
    settings = {"episodes": 2, "episode_steps": 4, "num_envs": 2, "seed": 12345}
    ra = cached_evaluate_checkpoint(a, **settings)
    rb = cached_evaluate_checkpoint(b, **settings)
    assert ra.frames == 8 and rb.frames == 16  # b's own numbers, not a's
    assert len(list((a.parent / "evaluation").glob("result_model_*.npz"))) == 1
    assert len(list((b.parent / "evaluation").glob("result_model_*.npz"))) == 1
    assert not (tmp_path / "ev" / "evaluation").exists()
    shutil.copy(b, a)  # a's file now holds b's checkpoint: its old cache must not answer
    assert cached_evaluate_checkpoint(a, **settings).frames == 16


def test_evaluate_accepts_a_runs_checkpoints_directory(finished_run, tmp_path, capsys):
    import shutil

    from trainers.cli import main

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    assert main(["evaluate", f"checkpoint={run / 'checkpoints'}", "episodes=2", "num_envs=2", "episode_steps=4"]) == 0
    assert (run / "evaluation" / "table_i.md").is_file()


def test_logs_of_a_run_killed_before_its_first_checkpoint_are_not_duplicated(tmp_path):
    """Killed after 2 of 4 batches with no checkpoint yet, then run again from scratch: 4 rows, not 6."""
    from trainers.config import compose_config
    from trainers.logs import scalars_dir
    from trainers.ppo import PPOTrainer

    overrides = [*TINY, "collector.batches=4", "checkpoint.every=16", f"run_dir={tmp_path}"]
    train_killed_after(PPOTrainer(compose_config("train", overrides)), 2)
    assert not (tmp_path / "checkpoints").exists()
    PPOTrainer(compose_config("train", overrides)).train()
    files = list((scalars_dir(tmp_path) / "train").glob("*.csv"))
    assert files
    for path in files:
        steps = [int(line.split(",")[0]) for line in path.read_text().splitlines() if line]
        assert len(steps) == len(set(steps)), path.name
    rows = (scalars_dir(tmp_path) / "train" / "step_reward.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [8, 16, 24, 32]


def test_auto_checkpoint_segments_are_one_episode_and_bounded():
    """``checkpoint.every=auto``: the batches of one episode of every env (the shipped 16), never more than
    ``AUTO_SEGMENT_MAX_FRAMES`` frames, at least one batch; a number passes through; junk is named."""
    from trainers.config import AUTO_SEGMENT_MAX_FRAMES, ConfigError, checkpoint_every, compose_config, validate_train_config

    def every(*overrides: str) -> int:
        return checkpoint_every(compose_config("train", ["checkpoint.every=auto", *overrides]))

    assert every() == 16  # 1024 steps x 64 envs / 4096 frames
    assert every("env.episode_steps=100") == 2  # ceil(100 x 64 / 4096): the episode fits in the segment
    assert every("collector.frames_per_batch=131072", "loss.mini_batch_size=1024") == 1
    frames = 16384
    long = every("env.episode_steps=100000", f"collector.frames_per_batch={frames}", "loss.mini_batch_size=1024")
    assert long == AUTO_SEGMENT_MAX_FRAMES // frames
    assert checkpoint_every(compose_config("train", ["checkpoint.every=3"])) == 3
    with pytest.raises(ConfigError, match="checkpoint.every"):
        validate_train_config(compose_config("train", ["checkpoint.every=often"]))


def test_auto_checkpoint_segments_are_pinned_in_the_run(tmp_path):
    """The run's config records the resolved number; a resume with ``auto`` continues the run, one that asks for
    other segments is refused naming the field."""
    from omegaconf import OmegaConf

    from trainers.config import ConfigError, compose_config
    from trainers.ppo import PPOTrainer

    base = [*TINY, f"run_dir={tmp_path}"]
    PPOTrainer(compose_config("train", [*base, "collector.batches=2", "checkpoint.every=auto"])).train()
    assert OmegaConf.load(tmp_path / "config.yaml").checkpoint.every == 1  # ceil(4 steps x 2 envs / 8 frames)
    resumed = PPOTrainer(compose_config("train", [*base, "collector.batches=3", "checkpoint.every=auto"]))
    resumed.train()
    assert resumed.state.batch == 3
    with pytest.raises(ConfigError, match="checkpoint.every"):
        PPOTrainer(compose_config("train", [*base, "collector.batches=4", "checkpoint.every=2"])).train()


# ---- smaller holes ------------------------------------------------------------------------------------
def test_bad_context_values_are_named():
    robot = jaco2()
    tree = build_rmp_vices_tree(robot)
    q, qd, ctx = random_context(robot, 3, torch.Generator().manual_seed(0))
    bad = {
        "stiffness_position": lambda v: -v,
        "sphere_radii": lambda v: -v,
        "goal_rotation": lambda v: 2 * v,
        "plane_normals": lambda v: 0 * v,
        "sphere_mask": lambda v: torch.full_like(v.float(), -1.0),
    }
    tree(q, qd, ctx)  # the unchanged context passes
    for key, change in bad.items():
        context = dict(ctx)
        context[key] = change(context[key])
        with pytest.raises(ValueError, match=f"'{key}'"):
            tree(q, qd, context)


def test_an_empty_batch_gives_empty_outputs():
    robot = jaco2()
    q, qd, ctx = random_context(robot, 3, torch.Generator().manual_seed(0))
    result = build_rmp_vices_tree(robot)(q[:0], qd[:0], {k: v[:0] for k, v in ctx.items()})
    assert result.qdd.shape == (0, 7) and result.metric.shape == (0, 7, 7)


def test_first_reset_after_construction_is_the_seeded_one():
    from envs import TrajFollowEnv

    fresh = TrajFollowEnv(2, seed=0).reset()
    reseeded_env = TrajFollowEnv(2, seed=5)
    reseeded_env.set_seed(0)
    reseeded = reseeded_env.reset()
    assert torch.equal(fresh["observation"], reseeded["observation"])


@pytest.mark.parametrize("dtype", [torch.bool, torch.int64])
def test_integer_torques_are_refused(dtype):
    from envs import TrajFollowEnv

    env = TrajFollowEnv(2, seed=0)
    td = env.reset()
    td["action"] = torch.ones(2, 7, dtype=dtype)
    with pytest.raises(TypeError, match="'action'"):
        env.step(td)


def test_an_action_with_an_extra_dimension_is_named():
    from torchrl.envs import TransformedEnv

    from envs import TrajFollowEnv
    from rmp_torch.transforms import VICESTransform

    env = TransformedEnv(TrajFollowEnv(2, seed=0), VICESTransform())
    td = env.reset()
    td["action"] = torch.zeros(2, 1, 12)
    with pytest.raises(ValueError, match=r"'action'.*\[2, 12\]"):
        env.step(td)


def test_a_diverging_simulation_writes_no_log_file(tmp_path, monkeypatch):
    import numpy as np

    from envs import TrajFollowEnv

    monkeypatch.chdir(tmp_path)
    env = TrajFollowEnv(1, seed=0)
    td = env.reset()
    env.datas[0].qpos[2] = np.nan
    td["action"] = torch.zeros(1, 7)
    with pytest.warns(RuntimeWarning, match="MuJoCo"):
        env.step(td)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("+controller.kwargs.tree_options.joint_limit.bogus=1", "controller.kwargs.tree_options.joint_limit.bogus"),
        ("+controller.kwargs.tree_options.collision.cutoff=nan", "controller.kwargs.tree_options.collision.cutoff"),
        ("+task.tree_options.damping.bogus=1", "task.tree_options.damping.bogus"),
        ("+task.env_kwargs.reset_noise=-1", "task.env_kwargs.reset_noise"),
        ("+task.env_kwargs.max_joint_speed=0", "task.env_kwargs.max_joint_speed"),
    ],
)
def test_nested_options_are_validated_before_any_work(override, field, capsys):
    from trainers.cli import main

    assert main(["train", "--print-config", *TINY, override]) == 2
    assert f"'{field}" in capsys.readouterr().err
