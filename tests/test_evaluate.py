"""Evaluation protocol: Table I, episodes, scenes shared by every controller, figures, the --all command.

Two tiny training runs (VICES and RMP-VICES on trajectory following, 1 batch each) are evaluated on a
handful of short episodes with the real MuJoCo envs.
"""

from __future__ import annotations

import csv
import io
from contextlib import redirect_stdout

import numpy as np
import pytest
import torch

from envs import TrajFollowEnv
from rmp_torch.schema import COLLISION_KINDS
from trainers import evaluate as evaluate_module
from trainers.cli import main
from trainers.config import ConfigError, compose_config
from trainers.evaluate import (
    KIND_COLUMNS,
    TABLE_COLUMNS,
    EvalResult,
    cached_evaluate_checkpoint,
    evaluate_checkpoint,
    run_evaluation,
    table_rows,
    validate_eval_config,
)
from trainers.plots import _mean_std

TINY = ["env.compile_tree=false", "env.num_envs=2", "env.episode_steps=6", "env.ticks=2"]
TINY += ["collector.frames_per_batch=8", "collector.batches=2"]
TINY += ["loss.mini_batch_size=4", "loss.ppo_epochs=1", "checkpoint.every=1", "logger.progress=false"]
EVAL = ["episodes=5", "num_envs=2", "episode_steps=4", "seed=3"]
#: How Table I labels the tiny runs: their 6-step episodes are not the trainer's default length, their 2 envs, 2 ticks
#: and small PPO batches not its learning settings.
TINY_VARIANT = (
    "episode: 6 steps, training: collector.frames_per_batch=8, env.num_envs=2, env.ticks=2, loss.mini_batch_size=4, loss.ppo_epochs=1"
)


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    for controller in ("vices", "rmp_vices"):
        with redirect_stdout(io.StringIO()):
            assert main(["train", *TINY, f"controller={controller}", f"output_dir={root}"]) == 0
    return root


@pytest.fixture(scope="module")
def evaluated(results_dir):
    out = io.StringIO()
    with redirect_stdout(out):
        assert main(["evaluate", "--all", f"results_dir={results_dir}", *EVAL, "gif=true", "gif_steps=3"]) == 0
    return results_dir / "evaluation", out.getvalue()


def test_table_i_and_episodes(evaluated):
    out_dir, stdout = evaluated
    with (out_dir / "episodes.csv").open() as f:
        episodes = list(csv.DictReader(f))
    with (out_dir / "table_i.csv").open() as f:
        table = {row["controller"]: row for row in csv.DictReader(f)}
    assert sorted(table) == [f"rmp_vices [{TINY_VARIANT}]", f"vices [{TINY_VARIANT}]"]
    table = {label.split(" [")[0]: row for label, row in table.items()}
    for controller, row in table.items():
        mine = [e for e in episodes if e["controller"] == controller]
        assert len(mine) == 5 and int(row["episodes"]) == 5 and int(row["runs"]) == 1 and row["task"] == "traj"
        rewards = np.array([float(e["reward"]) for e in mine])
        assert np.isclose(float(row["reward_mean"]), rewards.mean()) and np.isclose(float(row["reward_std"]), rewards.std())
        collisions = sum(int(e["collisions"]) for e in mine)
        assert np.isclose(float(row["collisions_per_100"]), 100 * collisions / 5)
        for e in mine:  # the collision records agree with the counts
            assert sum(int(e[f"collisions_{kind}"]) for kind in COLLISION_KINDS) == int(e["collisions"])
            assert (e["first_collision_kind"] == "") == (int(e["collisions"]) == 0) == (e["first_collision_geom1"] == "")
        assert all(1 <= int(e["length"]) <= 4 for e in mine)
    assert set(table["vices"]) == set(TABLE_COLUMNS)  # the default table has no collision kinds
    md = (out_dir / "table_i.md").read_text()
    assert f"| VICES [{TINY_VARIANT}] | traj-follow |" in md and f"| RMP-VICES [{TINY_VARIANT}] | traj-follow |" in md
    assert " ± " in md
    for name in ("collision_forces.png", "training_curves.png"):
        data = (out_dir / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name
    # a gif per controller, or a clean skip with the reason (no OpenGL)
    for controller in ("vices", "rmp_vices"):
        line = next(line for line in stdout.splitlines() if line.startswith(f"gif_traj_{controller}:"))
        gif = out_dir / f"rollout_traj_{controller}.gif"
        assert ("skipped:" in line) or gif.read_bytes()[:3] == b"GIF"


def test_same_scenes_for_every_controller_and_any_num_envs(results_dir):
    a = evaluate_checkpoint(results_dir / "traj" / "vices" / "seed0", episodes=5, episode_steps=4, num_envs=2, seed=3)
    b = evaluate_checkpoint(results_dir / "traj" / "rmp_vices" / "seed0", episodes=5, episode_steps=4, num_envs=2, seed=3)
    c = evaluate_checkpoint(results_dir / "traj" / "vices" / "seed0", episodes=5, episode_steps=4, num_envs=5, seed=3)
    other = evaluate_checkpoint(results_dir / "traj" / "vices" / "seed0", episodes=5, episode_steps=4, num_envs=2, seed=4)
    assert a.sphere_centers.shape == (5, 2, 3)
    np.testing.assert_array_equal(a.sphere_centers, b.sphere_centers)
    np.testing.assert_array_equal(a.sphere_centers, c.sphere_centers)
    assert not np.allclose(a.sphere_centers, other.sphere_centers)  # the seed picks the scenes
    assert len({tuple(s.ravel()) for s in a.sphere_centers}) == 5  # every episode its own scene
    assert np.all(np.abs(a.sphere_centers) < 2.0)  # placed in the workspace, not parked
    # deterministic policy: the same checkpoint and scenes give the same episodes, whatever the batch
    np.testing.assert_allclose(a.rewards, c.rewards, rtol=1e-4)


def test_cached_evaluation_is_reused_and_equal(evaluated, results_dir, monkeypatch):
    """--all wrote a result cache per run; a second call with the same settings reads it back (the fresh
    evaluation is not run again) and gives the same arrays; other settings evaluate afresh."""
    run = results_dir / "traj" / "vices" / "seed0"
    assert list((run / "evaluation").glob("result_*.npz")), "the --all fixture should have cached its results"
    fresh = evaluate_checkpoint(run, episodes=5, episode_steps=4, num_envs=2, seed=3)

    def refuse(*args, **kwargs):
        raise AssertionError("the cached result should have been used")

    monkeypatch.setattr(evaluate_module, "evaluate_checkpoint", refuse)
    cached = cached_evaluate_checkpoint(run, episodes=5, episode_steps=4, num_envs=2, seed=3)
    for key in ("rewards", "lengths", "collisions", "joint_limits", "forces", "sphere_centers"):
        np.testing.assert_array_equal(getattr(cached, key), getattr(fresh, key))
    assert (cached.task, cached.controller, cached.seed, cached.frames) == (fresh.task, fresh.controller, fresh.seed, fresh.frames)
    with pytest.raises(AssertionError, match="cached"):
        cached_evaluate_checkpoint(run, episodes=5, episode_steps=4, num_envs=2, seed=4)  # another scene seed: not cached


def test_collisions_by_kind_in_a_real_evaluation(results_dir, tmp_path, monkeypatch):
    """Every evaluation scene with a sphere on the hand (sphere 0 at the end effector of the home posture, sphere 1 out
    of reach): each episode's first collision is the robot on ``obstacle_0_geom``, in the episodes, the cached result
    and the split Table I; an evaluation with other settings is not served an older cache."""
    far = np.array([0.0, 0.0, 3.0])
    monkeypatch.setattr(TrajFollowEnv, "_sample_spheres", lambda self, rng, via, tries=64: np.stack([self._home_ee, far]))
    run = results_dir / "traj" / "vices" / "seed0"
    settings = dict(episodes=3, episode_steps=4, num_envs=3, seed=7)
    fresh = evaluate_checkpoint(run, **settings)
    robot = {f"link_{k}_geom" for k in range(1, 7)} | {"base_geom", "hand_geom"}
    assert fresh.collisions.tolist() == [1, 1, 1]  # each ends at its collision
    assert all(a in robot and b == "obstacle_0_geom" for a, b in fresh.first_collision)
    assert fresh.first_collision_kind.tolist() == ["obstacle"] * 3
    assert fresh.collision_kinds.tolist() == [[1, 0, 0, 0]] * 3
    cached = cached_evaluate_checkpoint(run, **settings)  # written now ...
    monkeypatch.setattr(evaluate_module, "evaluate_checkpoint", lambda *a, **k: pytest.fail("the cache should have been used"))
    again = cached_evaluate_checkpoint(run, **settings)  # ... and read back
    for result in (cached, again):
        np.testing.assert_array_equal(result.first_collision, fresh.first_collision)
        np.testing.assert_array_equal(result.first_collision_kind, fresh.first_collision_kind)
        np.testing.assert_array_equal(result.collision_kinds, fresh.collision_kinds)
    # a cache without the collision records (written before them) serves the outcomes with the records marked
    # unrecorded (never as "no collision"), and is evaluated afresh when the records are needed
    cache = max(results_dir.rglob("*.npz"), key=lambda p: p.stat().st_mtime_ns)  # the one written above
    with np.load(cache) as data:
        older = {k: data[k] for k in data.files if k not in ("first_collision", "first_collision_kind", "collision_kinds")}
    np.savez(cache, **older)
    served = cached_evaluate_checkpoint(run, **settings)
    np.testing.assert_array_equal(served.collisions, fresh.collisions)
    assert served.first_collision_kind.tolist() == [evaluate_module.UNRECORDED] * 3
    assert (served.collision_kinds == -1).all()
    with pytest.raises(ValueError, match="collision records"):
        table_rows([served], split_collisions=True)
    with pytest.raises(pytest.fail.Exception, match="cache"):
        cached_evaluate_checkpoint(run, **settings, need_records=True)
    split = table_rows([again], split_collisions=True)[0]
    assert split["collisions_per_100"] == split["collisions_obstacle_per_100"] == 100.0
    assert all(split[column] == 0.0 for column in KIND_COLUMNS[1:])
    evaluate_module.write_episodes([again], tmp_path / "episodes.csv")
    with (tmp_path / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["first_collision_geom2"], r["first_collision_kind"], r["collisions_obstacle"]) for r in rows] == [
        ("obstacle_0_geom", "obstacle", "1")
    ] * 3
    md, table_csv = evaluate_module.write_table([split], tmp_path)
    with table_csv.open() as f:
        assert list(csv.DictReader(f))[0]["collisions_obstacle_per_100"] == "100.0"
    assert "| collisions | obstacle | environment | task object | self | joint-limit events |" in md.read_text()
    assert "| 100 | 100 | 0 | 0 | 0 | 0 |" in md.read_text()


def test_split_collisions_from_the_command(evaluated, results_dir, tmp_path):
    """``split_collisions=true`` adds a column per kind to Table I (from the --all fixture's caches); they add up."""
    out = io.StringIO()
    with redirect_stdout(out):
        assert main(["evaluate", "--all", f"results_dir={results_dir}", f"out_dir={tmp_path}", *EVAL, "split_collisions=true"]) == 0
    with (tmp_path / "table_i.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows and all(set(r) == {*TABLE_COLUMNS, *KIND_COLUMNS} for r in rows)
    for r in rows:
        assert np.isclose(sum(float(r[c]) for c in KIND_COLUMNS), float(r["collisions_per_100"]))
    with pytest.raises(ConfigError, match="split_collisions"):
        validate_eval_config(compose_config("evaluate", ["split_collisions=3", f"checkpoint={results_dir}"]))


def test_table_rows_pool_seeds():
    def result(controller, rewards, collisions, joint_limits):
        n = len(rewards)
        return EvalResult(
            "door",
            controller,
            0,
            "x",
            0,
            np.array(rewards, float),
            np.full(n, 4),
            np.array(collisions),
            np.array(joint_limits),
            np.zeros(0),
            np.zeros((n, 2, 3)),
        )

    rows = table_rows(
        [result("rmp_vices", [1, 3], [0, 1], [0, 0]), result("rmp_vices", [5, 7], [1, 1], [1, 0]), result("vices", [2, 2], [0, 0], [1, 1])]
    )
    assert [r["controller"] for r in rows] == ["vices", "rmp_vices"]
    rmp = rows[1]
    assert (rmp["runs"], rmp["episodes"], rmp["reward_mean"]) == (2, 4, 4.0)
    assert np.isclose(rmp["reward_std"], np.std([1, 3, 5, 7]))
    assert (rmp["collisions_per_100"], rmp["joint_limits_per_100"]) == (75.0, 25.0)
    assert rows[0]["joint_limits_per_100"] == 100.0


def test_training_curve_mean_and_std_over_seeds():
    frames = np.array([8, 16, 24])
    grid, mean, std = _mean_std([(frames, np.array([1.0, 2.0, 3.0])), (frames, np.array([3.0, 2.0, 5.0])), (np.zeros(0), np.zeros(0))])
    np.testing.assert_array_equal(grid, frames)
    np.testing.assert_allclose(mean, [2.0, 2.0, 4.0])
    np.testing.assert_allclose(std, [1.0, 0.0, 1.0])


@pytest.mark.parametrize(
    "overrides, field",
    [
        (["episodes=0"], "episodes"),
        (["num_envs=-1"], "num_envs"),
        (["episode_steps=0"], "episode_steps"),
        (["torch_threads=0"], "torch_threads"),
        ([], "checkpoint"),
        (["checkpoint=/no/such/run"], "checkpoint"),
    ],
)
def test_bad_eval_configs_name_the_field(overrides, field, capsys):
    cfg = compose_config("evaluate", overrides)
    with pytest.raises(ConfigError, match=field):
        validate_eval_config(cfg)
    assert main(["evaluate", *overrides]) == 2
    assert field in capsys.readouterr().err


def test_evaluation_runs_with_its_thread_count_and_caches_apart(results_dir, tmp_path, monkeypatch):
    """``torch_threads`` holds while a checkpoint is evaluated afresh, the caller's count comes back afterwards (also
    when the evaluation fails), and a given count is part of the cache's key (it changes the rounding)."""
    seen: list[int] = []
    real = evaluate_module.evaluate_checkpoint

    def recording(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluate_module, "evaluate_checkpoint", recording)
    before = torch.get_num_threads()
    out_dir = tmp_path / "ev"
    for threads in (1, 2):
        args = ["evaluate", "--all", f"results_dir={results_dir}", *EVAL, f"out_dir={out_dir}", f"torch_threads={threads}"]
        with redirect_stdout(io.StringIO()):
            assert main(args) == 0
        assert seen[-2:] == [threads, threads] and torch.get_num_threads() == before
    names = sorted(p.name for p in (out_dir / "cache").glob("result_*.npz"))
    assert len(names) == 4 and sum("_th1.npz" in n for n in names) == 2 and sum("_th2.npz" in n for n in names) == 2
    with redirect_stdout(io.StringIO()):  # the caller's count (null): neither of those caches
        assert main(["evaluate", "--all", f"results_dir={results_dir}", *EVAL, f"out_dir={out_dir}"]) == 0
    assert len(seen) == 6 and seen[-2:] == [before, before]
    monkeypatch.setattr(evaluate_module, "evaluate_checkpoint", lambda *a, **k: 1 / 0)
    run = results_dir / "traj" / "vices" / "seed0"
    with pytest.raises(ZeroDivisionError):
        cached_evaluate_checkpoint(run, episodes=5, episode_steps=4, num_envs=2, seed=3, cache_dir=tmp_path / "x", torch_threads=3)
    assert torch.get_num_threads() == before


def test_a_rebuild_removes_the_variant_figures_it_no_longer_makes(results_dir, tmp_path):
    """Variant figures of runs no longer evaluated (another budget) go; the rebuild's figures and other files stay."""
    out_dir = tmp_path / "ev"
    out_dir.mkdir()
    stale = [out_dir / "collision_forces_variants_9.99M_tree.png", out_dir / "training_curves_variants_9.99M_tree.png"]
    kept = out_dir / "notes_variants.png"
    for path in (*stale, kept):
        path.write_bytes(b"png")
    with redirect_stdout(io.StringIO()):
        assert main(["evaluate", "--all", f"results_dir={results_dir}", *EVAL, f"out_dir={out_dir}"]) == 0
    assert not any(path.exists() for path in stale) and kept.exists()
    assert (out_dir / "collision_forces.png").is_file() and (out_dir / "training_curves.png").is_file()


def test_all_needs_checkpoints(tmp_path):
    with pytest.raises(ConfigError, match="results_dir"):
        run_evaluation(compose_config("evaluate", ["all=true", f"results_dir={tmp_path}"]))


def test_runs_of_different_budgets_are_not_pooled(tmp_path):
    from trainers.evaluate import EvalResult, budget_keys, table_rows, write_table

    def result(controller: str, frames: int, reward: float) -> EvalResult:
        e = np.zeros(2)
        return EvalResult("door", controller, 0, "x", frames, np.full(2, reward), e + 5, e, e, np.zeros(0), np.zeros((2, 2, 3)))

    results = [result("vices", 163840, 1.0), result("vices", 655360, 3.0), result("rmp_vices", 163840, 2.0)]
    rows = table_rows(results)
    assert [(r["controller"], r["frames"], r["reward_mean"]) for r in rows] == [
        ("vices", 163840, 1.0),
        ("rmp_vices", 163840, 2.0),
        ("vices", 655360, 3.0),
    ]
    assert budget_keys(results) == ["vices@164k", "vices@655k", "rmp_vices"]
    md, _ = write_table(rows, tmp_path)
    assert "| VICES | door-open | 655k | 3 ± 0 |" in md.read_text()


# ---- scenes and where evaluation writes ---------------------------------------------------------------
def _snapshot(directory):
    return {p: p.stat().st_mtime_ns for p in sorted(directory.rglob("*"))}


def test_scene_evaluation_is_cached_apart_from_the_paper_scene(results_dir, tmp_path, monkeypatch):
    from envs.scene_spec import PAPER_SCENE, SceneSpec

    run = results_dir / "traj" / "rmp_vices" / "seed0"
    before = _snapshot(run)
    cache = tmp_path / "cache"
    spec = SceneSpec(spheres=3, radius=0.07, motion="sinusoidal")
    protocol = dict(episodes=3, episode_steps=4, num_envs=3, seed=3, cache_dir=cache)
    moving = cached_evaluate_checkpoint(run, scene=spec, **protocol)
    paper = cached_evaluate_checkpoint(run, **protocol)
    assert _snapshot(run) == before  # a cache_dir: nothing written in the run's directory
    assert moving.sphere_centers.shape == (3, 3, 3) and paper.sphere_centers.shape == (3, 2, 3)
    assert moving.scene == spec.key() and paper.scene == PAPER_SCENE.key()
    for centres in moving.sphere_centers:  # 7 cm spheres, placed apart by their radii (the traj task lets them touch)
        assert min(np.linalg.norm(centres[j] - centres[k]) for j in range(3) for k in range(j)) >= 0.14 - 1e-6
    files = sorted(p.name for p in cache.glob("result_*.npz"))
    assert len(files) == 2 and sum("_scene" in name for name in files) == 1

    def refuse(*args, **kwargs):
        raise AssertionError("evaluated afresh")

    monkeypatch.setattr(evaluate_module, "evaluate_checkpoint", refuse)
    again = cached_evaluate_checkpoint(run, scene=spec, **protocol)  # the same scene: its own cache
    np.testing.assert_array_equal(again.sphere_centers, moving.sphere_centers)
    np.testing.assert_array_equal(again.rewards, moving.rewards)
    with pytest.raises(AssertionError, match="afresh"):  # another scene never reads either cache
        cached_evaluate_checkpoint(run, scene=SceneSpec(spheres=3, radius=0.06, motion="sinusoidal"), **protocol)
    # a file holding the paper scene's result under the scene's name is refused: the stored scene is compared
    scene_file = next(cache.glob("result_*_scene*.npz"))
    paper_file = next(p for p in cache.glob("result_*.npz") if "_scene" not in p.name)
    scene_file.write_bytes(paper_file.read_bytes())
    with pytest.raises(AssertionError, match="afresh"):
        cached_evaluate_checkpoint(run, scene=spec, **protocol)


def test_evaluate_cli_with_out_dir_writes_only_there(results_dir, tmp_path):
    run = results_dir / "traj" / "vices" / "seed0"
    before = _snapshot(run)
    out_dir = tmp_path / "ev"
    stdout = io.StringIO()
    scene = ["scene.spheres=3", "scene.radius=0.07", "scene.motion=sinusoidal"]
    with redirect_stdout(stdout):
        assert main(["evaluate", f"checkpoint={run}", *EVAL, f"out_dir={out_dir}", *scene]) == 0
        assert main(["evaluate", f"checkpoint={run}", *EVAL, f"out_dir={out_dir}"]) == 0  # the paper's scene too
    assert _snapshot(run) == before
    assert len(list((out_dir / "cache").glob("result_*.npz"))) == 2
    assert (out_dir / "table_i.md").is_file() and (out_dir / "episodes.csv").is_file()
    assert "Scene: 3 spheres of radius 0.07 m, sinusoidal (amplitude 0.05 m, 0.5 Hz)." in stdout.getvalue()


@pytest.mark.parametrize(
    "override, field",
    [("scene.radius=-1", "scene.radius"), ("scene.motion=wobble", "scene.motion"), ("scene.volume=[[0,0,0],[1,1]]", "scene.volume")],
)
def test_bad_scene_configs_name_the_field(results_dir, override, field, capsys):
    run = results_dir / "traj" / "vices" / "seed0"
    with pytest.raises(ConfigError, match=field):
        validate_eval_config(compose_config("evaluate", [f"checkpoint={run}", override]))
    assert main(["evaluate", f"checkpoint={run}", override]) == 2
    assert field in capsys.readouterr().err


# ---- figures ----------------------------------------------------------------------------------------------
def _fake_result(task, controller, frames, forces, tree_options="null", variant="", seed=0):
    e = np.zeros(2)
    return EvalResult(
        task,
        controller,
        seed,
        f"/runs/{task}/{controller}/{variant or 'default'}/{seed}/checkpoints/last.pt",
        frames,
        e + 1,
        e + 5,
        e,
        e,
        np.asarray(forces, dtype=float),
        np.zeros((2, 2, 3)),
        tree_options=tree_options,
        variant=variant,
    )


def test_figure_groups_show_the_default_rows_in_fig_4_and_5():
    from trainers.evaluate import figure_groups, task_default_tree

    door_tree = task_default_tree("door")
    assert door_tree != task_default_tree("traj")  # the door trains with a tree of its own
    results = [
        _fake_result("traj", "vices", 1503232, [1.0]),
        _fake_result("traj", "rmp_vices", 1503232, [2.0], task_default_tree("traj")),
        _fake_result("traj", "rmp_vices", 1503232, [3.0], '{"planes": false}', "planes=False"),
        _fake_result("traj", "vices", 163840, [4.0]),
        _fake_result("door", "vices", 1503232, [5.0]),
        _fake_result("door", "rmp_vices", 1503232, [6.0], task_default_tree("traj")),  # the global tree: a door variant
        _fake_result("door", "rmp_vices", 1503232, [7.0], door_tree, "moving_planes=True"),
        _fake_result("door", "rmp_vices_metric_action", 1503232, [8.0]),
    ]
    results += [
        _fake_result("door", "rmp_vices", 1503232, [9.0], door_tree, "training: loss.entropy_coef=0.01"),
        _fake_result("traj", "vices", 1503232, [10.0], None, "task: progress_reward=True"),
        _fake_result("door", "rmp_vices", 1503232, [11.0], '{"planes": false}', "planes=False, task: wide=True"),
        _fake_result("traj", "rmp_vices", 163840, [12.0], '{"planes": false}', "planes=False"),
        _fake_result("block", "vices", 655360, [13.0]),
        _fake_result("block", "vices", 1503232, [14.0]),
    ]
    main, variants = figure_groups(results)
    assert main == [0, 1, 4, 6, 13]
    # one figure per budget and question, with the default rows of that budget and of its tasks for reference; a
    # tree variant trained on other task options belongs to the task options; a default row of a smaller budget
    # that no variants figure holds gets one of its own
    assert variants == {
        (163840, "tree"): [3, 11],
        (655360, "default"): [12],
        (1503232, "metric"): [4, 6, 7],
        (1503232, "training"): [4, 6, 8],
        (1503232, "task"): [0, 1, 4, 6, 9, 10],
        (1503232, "tree"): [0, 1, 2, 4, 5, 6],
    }
    assert [key[1] for key in variants][2:] == ["metric", "training", "task", "tree"]  # the order of the files


def test_figures_hold_the_forces_and_curves_of_their_runs(tmp_path, monkeypatch):
    """The figures' data are the inputs: each histogram sums to its group's collisions, each curve is its log."""
    import matplotlib.axes

    from trainers import plots

    results = [_fake_result("traj", "vices", 1000, [1.0, 2.0, 30.0]), _fake_result("traj", "rmp_vices", 1000, [4.0])]
    hists, lines = [], []
    original_hist, original_plot = matplotlib.axes.Axes.hist, matplotlib.axes.Axes.plot

    hist_axes = []

    def hist(self, x, *args, **kwargs):
        hists.append((kwargs.get("label"), np.asarray(x)))
        hist_axes.append(self)
        return original_hist(self, x, *args, **kwargs)

    def plot(self, x, y, *args, **kwargs):
        lines.append((self.get_ylabel(), kwargs.get("label"), np.asarray(x), np.asarray(y)))
        return original_plot(self, x, y, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "hist", hist)
    monkeypatch.setattr(matplotlib.axes.Axes, "plot", plot)
    plots.plot_collision_forces(results, tmp_path / "f.png", titles={"traj": "1k frames"})
    assert sorted((label, x.tolist()) for label, x in hists) == [
        ("RMP-VICES (1 collisions, 1 run)", [4.0]),
        ("VICES (3 collisions, 1 run)", [1.0, 2.0, 30.0]),
    ]
    # one collision per bin at most: the count axis still steps in whole collisions
    assert all(float(tick).is_integer() for tick in hist_axes[0].get_yticks())
    runs = []
    for seed, offset in enumerate((0.0, 2.0)):
        run = tmp_path / f"seed{seed}"
        (run / "logs" / "scalars" / "train").mkdir(parents=True)
        (run / "logs" / "scalars" / "train" / "step_reward.csv").write_text(f"8,{1 + offset}\n16,{3 + offset}\n")
        (run / "config.yaml").write_text("env:\n  episode_steps: 1024\n")
        runs.append(("traj", "rmp_vices", seed, run))
    plots.plot_training_curves(runs, tmp_path / "c.png")
    ((_, label, x, y),) = [line for line in lines if line[1]]  # the step reward: the one scalar logged
    assert label == "RMP-VICES (2 seeds)"
    np.testing.assert_array_equal(x, [8, 16])
    np.testing.assert_allclose(y, [2.0, 4.0])  # the mean over the two seeds
    # a seed trained twice (e.g. also with collector workers) is a third run, not a third seed
    lines.clear()
    plots.plot_training_curves([*runs, ("traj", "rmp_vices", 0, runs[1][3])], tmp_path / "c.png")
    ((_, label, _, y),) = [line for line in lines if line[1]]
    assert label == "RMP-VICES (3 runs, 2 seeds)"
    np.testing.assert_allclose(y, [(1 + 3 + 3) / 3, (3 + 5 + 5) / 3])


def test_training_curves_say_why_the_episode_reward_is_empty(tmp_path, monkeypatch):
    """A run shorter than an episode (the README quickstart) logs no episode reward: the panel says why."""
    import matplotlib.axes

    from trainers import plots

    texts = []
    original = matplotlib.axes.Axes.text
    monkeypatch.setattr(matplotlib.axes.Axes, "text", lambda self, x, y, s, *a, **k: texts.append(s) or original(self, x, y, s, *a, **k))
    run = tmp_path / "run"
    (run / "logs" / "scalars" / "train").mkdir(parents=True)
    (run / "logs" / "scalars" / "train" / "step_reward.csv").write_text("4096,0.5\n")
    (run / "config.yaml").write_text("env:\n  episode_steps: 1024\n")
    plots.plot_training_curves([("traj", "rmp_vices", 0, run)], tmp_path / "c.png")
    assert texts == ["no episode finished yet\n(episodes are 1024 agent steps)"]
    texts.clear()
    (run / "logs" / "scalars" / "train" / "reward.csv").write_text("4096,12.0\n")
    plots.plot_training_curves([("traj", "rmp_vices", 0, run)], tmp_path / "c.png")
    assert texts == []


def test_smoothing_keeps_short_curves_and_averages_long_ones():
    from trainers.plots import smooth, smoothing_window

    assert smoothing_window(59) == 1 and smoothing_window(367) == 9
    np.testing.assert_array_equal(smooth(np.array([1.0, 5.0]), 1), [1.0, 5.0])
    np.testing.assert_allclose(smooth(np.array([0.0, 3.0, 6.0, 3.0]), 3), [1.5, 3.0, 4.0, 4.5])


def test_runs_trained_with_task_options_get_their_own_table_row():
    """A run whose task options differ (another reward, another episode end) is labelled by them, so Table I never
    pools it with the task's default runs; a run without any keeps the bare label."""
    from trainers.config import compose_config
    from trainers.evaluate import _tree_fields

    default = _tree_fields(compose_config("train", ["task=block", "controller=vices"]))
    options = ["+task.env_kwargs.h2c_scale=5.0", "+task.env_kwargs.terminate_on_success=false"]
    shaped = _tree_fields(compose_config("train", ["task=block", "controller=vices", *options]))
    assert default["variant"] == ""
    assert shaped["variant"] == "task: h2c_scale=5, terminate_on_success=False"
    frames = 1_503_232
    results = [_fake_result("block", "vices", frames, [], seed=0, **default), _fake_result("block", "vices", frames, [], seed=1, **shaped)]
    assert len({row["controller"] for row in table_rows(results)}) == 2
    # and the figures of the default rows leave it out
    trees = {"block": evaluate_module.task_default_tree("block")}
    assert [evaluate_module.is_default_row(r, trees) for r in results] == [True, False]
    # a run with another episode length is evaluated on episodes of that length: another row, never a default one
    short = _tree_fields(compose_config("train", ["task=block", "controller=vices", *options, "env.episode_steps=256"]))
    assert short["variant"] == "task: h2c_scale=5, terminate_on_success=False, episode: 256 steps"
    results.append(_fake_result("block", "vices", frames, [], seed=2, **short))
    assert len({row["controller"] for row in table_rows(results)}) == 3
    assert not evaluate_module.is_default_row(results[-1], trees)
    paper = _tree_fields(compose_config("train", ["task=block", "controller=vices", "env.episode_steps=1024"]))
    assert paper["variant"] == ""  # the trainer's default length, spelled out, is the default row
    # a run trained with other controller options (another torque law, a held goal) is another row, never a default one
    coupled = _tree_fields(compose_config("train", ["task=block", "controller=vices", "+controller.kwargs.uncouple_pos_ori=false"]))
    assert coupled["variant"] == "controller: uncouple_pos_ori=False"
    held = _tree_fields(compose_config("train", ["task=block", "controller=rmp_vices", "+controller.kwargs.hold_rotation_goal=true"]))
    assert "controller: hold_rotation_goal=True" in held["variant"]
    uncoupled = _tree_fields(compose_config("train", ["task=block", "controller=rmp_vices", "+controller.kwargs.uncouple_pos_ori=true"]))
    assert "controller: uncouple_pos_ori=True" in uncoupled["variant"]
    results += [_fake_result("block", "vices", frames, [], seed=3, **coupled)]
    assert len({row["controller"] for row in table_rows(results)}) == 4
    assert not evaluate_module.is_default_row(results[-1], trees)
    compiled = _tree_fields(compose_config("train", ["task=block", "controller=rmp_vices", "+controller.kwargs.compile_tree=true"]))
    assert "controller" not in compiled["variant"]  # the same tree, compiled
    # a learned metric kept to its shape is another row than the full learned metric
    for controller, group in (("rmp_vices_metric_action", "kwargs"), ("rmp_vices_metric_grad", "policy")):
        full = _tree_fields(compose_config("train", ["task=door", f"controller={controller}"]))
        shape = _tree_fields(
            compose_config("train", ["task=door", f"controller={controller}", f"+controller.{group}.metric_shape_only=true"])
        )
        assert shape["variant"] == ", ".join(part for part in ("metric shape only", full["variant"]) if part)


def test_runs_trained_with_other_learning_settings_get_their_own_table_row():
    """A run trained with another PPO (an entropy bonus, another learning rate) is labelled by the settings that differ
    from configs/train.yaml, never pooled with the default runs; how the update or the collection is computed is not a
    difference, and a key missing from an old run's config counts as the default."""
    from omegaconf import open_dict

    from trainers.config import compose_config
    from trainers.evaluate import _tree_fields

    base = ["task=door", "controller=vices"]
    default = _tree_fields(compose_config("train", base))
    entropy = _tree_fields(compose_config("train", [*base, "loss.entropy_coef=0.01", "optim.lr=1e-4"]))
    assert default["variant"] == ""
    assert entropy["variant"] == "training: loss.entropy_coef=0.01, optim.lr=0.0001"
    same = _tree_fields(compose_config("train", [*base, "loss.compile_update=false", "collector.workers=0", "loss.entropy_coef=0.0"]))
    assert same == default
    old = compose_config("train", base)
    with open_dict(old):
        del old.loss["anneal_clip_epsilon"]  # a key the trainer gained later
    assert _tree_fields(old) == default
    frames = 1_503_232
    results = [_fake_result("door", "vices", frames, [], seed=0, **default), _fake_result("door", "vices", frames, [], seed=1, **entropy)]
    assert len({row["controller"] for row in table_rows(results)}) == 2
    trees = {"door": evaluate_module.task_default_tree("door")}
    assert [evaluate_module.is_default_row(r, trees) for r in results] == [True, False]
