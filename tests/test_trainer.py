"""PPO trainer: configs and their validation, the CLI, logged metrics, GAE / loss wiring, exact resume.

Everything runs on a tiny budget (2 envs, 2 control ticks per agent step, 8 frames per batch) on the
real MuJoCo envs and TorchRL modules.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import assert_same_training_state, train_killed_after
from tensordict import TensorDict

from trainers.cli import main
from trainers.config import CONTROLLERS, TASKS, ConfigError, checkpoint_every, compose_config, total_batches, validate_train_config
from trainers.environment import make_env
from trainers.logs import read_scalar, scalars_dir
from trainers.metrics import batch_metrics
from trainers.ppo import PPOTrainer

TINY = [
    "env.compile_tree=false",  # tiny runs: compiling the tree would cost more than it saves
    "env.num_envs=2",
    "env.episode_steps=6",
    "env.ticks=2",
    "collector.frames_per_batch=8",
    "collector.batches=4",
    "loss.mini_batch_size=4",
    "loss.ppo_epochs=2",
    "checkpoint.every=2",
]
#: Logged scalars that depend only on the seed (not on timings).
DETERMINISTIC = ("step_reward", "collisions", "joint_limits", "episodes", "loss_objective", "loss_critic", "lr", "clipped_fraction")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run A: 4 batches straight through the CLI.  Run B: killed after batch 3 (mid-segment), then resumed."""
    root = tmp_path_factory.mktemp("runs")
    capture = {}
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["train", *TINY, f"run_dir={root / 'a'}"]) == 0
    capture["stderr"] = err.getvalue()
    killed = PPOTrainer(compose_config("train", [*TINY, f"run_dir={root / 'b'}", "logger.progress=false"]))
    train_killed_after(killed, 3)
    resumed = PPOTrainer(compose_config("train", [*TINY, f"run_dir={root / 'b'}", "logger.progress=false"]))
    resumed.train()
    straight = PPOTrainer(compose_config("train", [*TINY, f"run_dir={root / 'a'}", "logger.progress=false"]))
    assert straight.maybe_resume()  # loads run A's final checkpoint
    return {"root": root, "straight": straight, "killed": killed, "resumed": resumed, **capture}


# ---- configs -------------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_every_task_and_controller_composes(task, controller):
    cfg = compose_config("train", [f"task={task}", f"controller={controller}", "seed=7", "collector.batches=5"])
    validate_train_config(cfg)
    assert (cfg.task.name, cfg.controller.name, cfg.seed, total_batches(cfg)) == (task, controller, 7, 5)


def test_defaults_are_the_paper_and_the_recipe():
    cfg = compose_config("train")
    # paper: 2 x 64 tanh, 1024-step episodes, 4096 frames per batch, 367 batches
    assert list(cfg.model.hidden) == [64, 64] and cfg.env.episode_steps == 1024
    assert cfg.env.ticks * cfg.env.substeps * 2 == 50  # a 20 Hz agent step in 2 ms MuJoCo steps
    assert cfg.collector.frames_per_batch == 4096 and total_batches(cfg) == 367
    # TorchRL MuJoCo PPO recipe (config_mujoco.yaml), where ClipPPOLoss's defaults differ
    assert (cfg.loss.entropy_coef, cfg.loss.critic_coef, cfg.loss.loss_critic_type) == (0.0, 0.25, "l2")
    assert (cfg.optim.lr, cfg.loss.gamma, cfg.loss.gae_lambda, cfg.loss.clip_epsilon) == (3e-4, 0.99, 0.95, 0.2)
    assert (cfg.loss.mini_batch_size, cfg.loss.ppo_epochs) == (64, 10)
    # a checkpoint segment is a whole number of episodes per env (no episode cut at the env resets)
    steps_per_env = checkpoint_every(cfg) * cfg.collector.frames_per_batch // cfg.env.num_envs
    assert steps_per_env % cfg.env.episode_steps == 0


@pytest.mark.parametrize(
    "overrides, field",
    [
        (["task=foo"], "task"),
        (["controller=osc"], "controller"),
        (["env.num_envs=3"], "collector.frames_per_batch"),  # 4096 is not a multiple of 3
        (["collector.total_frames=1000"], "collector.total_frames"),  # < frames_per_batch
        (["collector.total_frames=6000"], "collector.total_frames"),  # not a multiple
        (["collector.batches=0"], "collector.batches"),
        (["env.ticks=-1"], "env.ticks"),
        (["env.num_envs=0"], "env.num_envs"),
        (["env.compile_tree=3"], "env.compile_tree"),
        (["env.backend=bullet"], "env.backend"),
        (["env.backend=warp", "collector.workers=2"], "env.backend"),  # warp collects in the trainer's process
        (["optim.lr=0"], "optim.lr"),
        (["loss.gamma=1.5"], "loss.gamma"),
        (["loss.mini_batch_size=8192"], "loss.mini_batch_size"),
        (["loss.loss_critic_type=huber"], "loss.loss_critic_type"),
        (["logger.backend=wandb"], "logger.backend"),
        (["seed=-2"], "seed"),
        (["model.hidden=[64,0]"], "model.hidden"),
        (["no_such_key=1"], "no_such_key"),
        (["+task.env_kwargs.max_tick=5"], "task.env_kwargs.max_tick"),  # a typo of an env option
        (["+task.env_kwargs.seed=5"], "task.env_kwargs.seed"),  # set by the trainer
        (["+controller.kwargs.null_stifness=5"], "controller.kwargs.null_stifness"),
        # rmp_vices_metric_grad: InverseDynamicsTransform's own options, StructuredRMPPolicy's under controller.policy
        (["controller=rmp_vices_metric_grad", "controller.kind=inverse"], "controller.kind"),
        (["controller=rmp_vices_metric_grad", "+controller.kwargs.position_scale=0.1"], "controller.kwargs.position_scale"),
        (["controller=rmp_vices_metric_grad", "+controller.policy.init_sdt=2"], "controller.policy.init_sdt"),
        (["controller=rmp_vices_metric_grad", "+controller.policy.hidden=[8]"], "controller.policy.hidden"),  # model.hidden
        (["controller=rmp_vices_metric_grad", "controller.policy.init_std=0"], "controller.policy.init_std"),
        (["+controller.policy.init_std=1"], "controller.policy"),  # the MLP actor does not read it
        # a shape-only metric needs a learned one, and is a bool
        (["controller=rmp_vices", "+controller.kwargs.metric_shape_only=true"], "controller.kwargs.metric_shape_only"),
        (["controller=rmp_vices_metric_action", "+controller.kwargs.metric_shape_only=1"], "controller.kwargs.metric_shape_only"),
        (["controller=rmp_vices_metric_grad", "+controller.policy.metric_shape_only=yes"], "controller.policy.metric_shape_only"),
    ],
)
def test_bad_configs_fail_naming_the_field(overrides, field, tmp_path, capsys):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        validate_train_config(compose_config("train", overrides))
    # the CLI reports it (exit code 2) before building anything
    assert main(["train", *overrides, f"run_dir={tmp_path / 'run'}"]) == 2
    assert field in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_controller_option_of_the_controller_class_is_accepted():
    """``controller.kwargs`` may name the controller's own keywords, which the transform passes on to it (VICES's
    ``uncouple_pos_ori``, ``null_stiffness``); the transform built from the config carries them, and a typo is refused."""
    from trainers.environment import make_env

    options = ["+controller.kwargs.uncouple_pos_ori=false", "+controller.kwargs.null_stiffness=5.0"]
    cfg = compose_config("train", ["controller=vices", *options])
    validate_train_config(cfg)
    env = make_env(cfg, 1, seed=0)
    controller = next(t for t in env.transform if hasattr(t, "controller")).controller
    assert controller.uncouple_pos_ori is False and controller.null_stiffness == 5.0
    with pytest.raises(ConfigError, match=r"controller\.kwargs\.uncouple_pos"):
        validate_train_config(compose_config("train", ["controller=vices", "+controller.kwargs.uncouple_pos=false"]))


def test_a_task_env_option_of_the_task_class_is_accepted():
    """``task.env_kwargs`` may name the task env's own keywords (not only the base env's): the block's reward options."""
    overrides = ["task=block", "+task.env_kwargs.h2c_scale=5.0", "+task.env_kwargs.terminate_on_success=false"]
    validate_train_config(compose_config("train", overrides))
    with pytest.raises(ConfigError, match=r"task\.env_kwargs\.h2c_scale"):
        validate_train_config(compose_config("train", ["task=block", "+task.env_kwargs.h2c_scale=-1"]))
    with pytest.raises(ConfigError, match=r"task\.env_kwargs\.c2g_scale"):
        validate_train_config(compose_config("train", ["task=block", "+task.env_kwargs.c2g_scale=0"]))


def test_resume_with_a_changed_config_names_the_field(runs):
    cfg = compose_config("train", [*TINY, f"run_dir={runs['root'] / 'a'}", "loss.clip_epsilon=0.3"])
    with pytest.raises(ConfigError, match=r"loss\.clip_epsilon"):
        PPOTrainer(cfg).maybe_resume()


# ---- the run ---------------------------------------------------------------------------------------
def test_resume_is_exact(runs):
    straight, resumed = runs["straight"], runs["resumed"]
    assert straight.state.batch == resumed.state.batch == 4
    assert straight.state.frames == resumed.state.frames == 32
    assert straight.state.updates == resumed.state.updates == 4 * 2 * 2
    assert len(resumed.state.history) == 2  # resumed from the batch-2 checkpoint, not from scratch
    a = dict(straight.loss.named_parameters())
    b = dict(resumed.loss.named_parameters())
    assert a.keys() == b.keys() and len(a) > 0
    for name in a:
        assert torch.equal(a[name], b[name]), name
    # the modules the collector runs and the checkpoint saves are the ones the loss updated
    assert_same_training_state(straight, resumed)
    assert torch.equal(
        straight.obs_norm_state["_extra_state"]["loc.-|-.observation"], resumed.obs_norm_state["_extra_state"]["loc.-|-.observation"]
    )
    # training moved the parameters: the comparison is not between two untouched initialisations
    fresh = PPOTrainer(compose_config("train", [*TINY, f"run_dir={runs['root'] / 'fresh'}", "resume=never"]))
    moved = [not torch.equal(p, dict(fresh.loss.named_parameters())[n]) for n, p in a.items()]
    assert all(moved)


def test_a_run_starts_from_another_runs_checkpoint(runs, tmp_path):
    """``init_from``: before its first batch a new run holds run A's final actor, critic and observation statistics,
    with its own fresh optimiser and counters; it trains, and killed mid-way it resumes exactly (the start is not
    applied again over its own checkpoint); its Table I label names the start."""
    from trainers.evaluate import training_label

    source, a = runs["root"] / "a", runs["straight"]
    args = [*TINY, f"init_from={source}", "logger.progress=false"]
    started = PPOTrainer(compose_config("train", [*args, f"run_dir={tmp_path / 'c'}"]))
    started.initialise_from(source)
    for module in ("actor", "critic"):
        theirs, ours = getattr(a, module).state_dict(), getattr(started, module).state_dict()
        assert all(torch.equal(theirs[k], ours[k]) for k in theirs), module
    key = "loc.-|-.observation"
    assert torch.equal(started.obs_norm_state["_extra_state"][key], a.obs_norm_state["_extra_state"][key])
    assert not started.optim.state_dict()["state"] and (started.state.batch, started.state.frames) == (0, 0)
    assert f"init_from={source}" in training_label(started.cfg)
    # on collector workers (A ran in the trainer's process): every worker starts from A's statistics
    on_workers = PPOTrainer(compose_config("train", [*args, "collector.workers=2", f"run_dir={tmp_path / 'g'}"]))
    on_workers.initialise_from(source)
    assert len(on_workers.obs_norm_workers) == 2
    assert all(torch.equal(s["_extra_state"][key], a.obs_norm_state["_extra_state"][key]) for s in on_workers.obs_norm_workers)

    straight = PPOTrainer(compose_config("train", [*args, f"run_dir={tmp_path / 'd'}"]))
    straight.train()
    killed = PPOTrainer(compose_config("train", [*args, f"run_dir={tmp_path / 'e'}"]))
    train_killed_after(killed, 3)
    resumed = PPOTrainer(compose_config("train", [*args, f"run_dir={tmp_path / 'e'}"]))
    resumed.train()
    assert straight.state.batch == resumed.state.batch == 4
    assert_same_training_state(straight, resumed)
    # the start mattered: the run trained from A's weights, not from its seed's initialisation
    plain = PPOTrainer(compose_config("train", [*TINY, "logger.progress=false", f"run_dir={tmp_path / 'f'}"]))
    plain.train()
    assert not np.array_equal(read_scalar(tmp_path / "d", "train/loss_critic")[1], read_scalar(tmp_path / "f", "train/loss_critic")[1])


def test_init_from_names_what_does_not_fit(runs, tmp_path):
    source = runs["root"] / "a"
    for extra, match in (
        (["task=door"], r"init_from.*task\.name='traj'"),
        (["model.hidden=[32,32]"], r"init_from.*model\.hidden"),
    ):
        trainer = PPOTrainer(compose_config("train", [*TINY, *extra, f"init_from={source}", f"run_dir={tmp_path / 'x'}"]))
        with pytest.raises(ConfigError, match=match):
            trainer.initialise_from(source)
    trainer = PPOTrainer(compose_config("train", [*TINY, f"run_dir={tmp_path / 'y'}"]))
    with pytest.raises(ConfigError, match=r"'init_from'.*no checkpoint"):
        trainer.initialise_from(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match=r"'init_from' must be"):
        validate_train_config(compose_config("train", [*TINY, "init_from=5"]))


def test_resumed_logs_match_the_straight_run(runs):
    root = runs["root"]
    for name in DETERMINISTIC:
        steps_a, values_a = read_scalar(root / "a", f"train/{name}")
        # the raw file of the resumed run: the killed run's batch-3 row was dropped, then logged again once
        lines = (scalars_dir(root / "b") / "train" / f"{name}.csv").read_text().splitlines()
        steps_b = np.array([int(line.split(",")[0]) for line in lines])
        values_b = np.array([float(line.split(",")[1]) for line in lines])
        np.testing.assert_array_equal(steps_a, [8, 16, 24, 32])
        np.testing.assert_array_equal(steps_b, steps_a)
        np.testing.assert_array_equal(values_b, values_a, err_msg=name)


def test_logged_metrics_are_plausible(runs):
    root = runs["root"] / "a"
    for name in ("collisions", "joint_limits", "episodes"):
        _, values = read_scalar(root, f"train/{name}")
        assert len(values) == 4 and np.all(values >= 0) and np.all(values == np.round(values)), name
    for name in ("collision_force_mean", "collision_force_max", "collision_force_p50", "collision_force_p90", "collision_force_p99"):
        _, values = read_scalar(root, f"train/{name}")
        assert len(values) == 4 and np.all(np.isfinite(values)) and np.all(values >= 0), name
    # episodes of 6 agent steps, 4 steps per env per batch: 2 envs end an episode in batches 2 and 3
    _, episodes = read_scalar(root, "train/episodes")
    np.testing.assert_array_equal(episodes, [0, 2, 0, 2])
    steps, reward = read_scalar(root, "train/reward")
    np.testing.assert_array_equal(steps, [16, 32])
    assert np.all(np.isfinite(reward))
    _, length = read_scalar(root, "train/episode_length")
    np.testing.assert_array_equal(length, [6, 6])
    _, lr = read_scalar(root, "train/lr")
    # linear decay over 4 batches x 2 epochs x 2 mini-batches = 16 updates; the last lr of batch k is 3e-4 (1 - (4k - 1)/16)
    np.testing.assert_allclose(lr, [3e-4 * (1 - (4 * k - 1) / 16) for k in (1, 2, 3, 4)], rtol=1e-6)
    _, frames_per_s = read_scalar(root, "train/collection_frames_per_s")
    assert np.all(frames_per_s > 0)
    # the progress bar shows the live reward and safety counts
    err = runs["stderr"]
    assert "traj/rmp_vices/seed0" in err and "32/32" in err
    for key in ("reward=", "collisions=", "joint_limits="):
        assert key in err


def test_checkpoints_are_written_every_segment(runs):
    files = sorted(p.name for p in (runs["root"] / "a" / "checkpoints").iterdir())
    assert files == ["batch_000002.pt", "batch_000004.pt", "last.pt"]
    assert (runs["root"] / "a" / "config.yaml").is_file()


# ---- GAE and loss wiring -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def collected(runs):
    """A batch ``[2, 6]`` of the trained actor on the tiny env (6 steps: one whole episode per env, done at t = 5)."""
    trainer = runs["straight"]
    env = make_env(trainer.cfg, num_envs=2, seed=3)
    with torch.no_grad():
        data = env.rollout(6, trainer.actor, break_when_any_done=False)
    return trainer, data


def test_gae_matches_a_hand_recursion(collected):
    trainer, data = collected
    out = trainer.compute_advantage(data.clone())
    with torch.no_grad():
        value = trainer.critic(data.select("observation")).get("state_value")[..., 0].double().numpy()
        next_value = trainer.critic(data.get("next").select("observation")).get("state_value")[..., 0].double().numpy()
    reward = data.get(("next", "reward"))[..., 0].double().numpy()
    terminated = data.get(("next", "terminated"))[..., 0].numpy()
    done = data.get(("next", "done"))[..., 0].numpy()
    gamma, lmbda = 0.99, 0.95
    expected = np.zeros_like(reward)
    for i in range(reward.shape[0]):
        running = 0.0
        for t in reversed(range(reward.shape[1])):
            delta = reward[i, t] + gamma * next_value[i, t] * (1.0 - terminated[i, t]) - value[i, t]
            running = delta + gamma * lmbda * (1.0 - done[i, t]) * running
            expected[i, t] = running
    np.testing.assert_allclose(out.get("advantage")[..., 0].double().numpy(), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(out.get("value_target")[..., 0].double().numpy(), expected + value, rtol=1e-4, atol=1e-4)


def test_clip_ppo_loss_matches_a_hand_calculation(collected):
    trainer, data = collected
    batch = trainer.compute_advantage(data.clone()).reshape(-1)
    # move the stored log-probs so that some ratios leave the clip range [0.8, 1.2] on both sides
    shift = torch.linspace(-0.6, 0.6, batch.numel())
    batch.set("action_log_prob", batch.get("action_log_prob") + shift)
    losses = trainer.loss(batch)
    with torch.no_grad():
        dist = trainer.actor.get_dist(batch.select("observation").clone())
        log_prob = dist.log_prob(batch.get("action"))
        ratio = (log_prob - batch.get("action_log_prob")).exp()
        adv = batch.get("advantage")[..., 0]
        adv = (adv - adv.mean()) / adv.std()  # normalize_advantage=True (torchrl: unbiased std)
        objective = -torch.minimum(ratio * adv, ratio.clamp(0.8, 1.2) * adv).mean()
        value = trainer.critic(batch.select("observation").clone()).get("state_value")[..., 0]
        critic = 0.25 * ((value - batch.get("value_target")[..., 0]) ** 2).mean()  # critic_coef 0.25, l2
    assert ((ratio < 0.8) | (ratio > 1.2)).any()
    torch.testing.assert_close(losses["loss_objective"], objective, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(losses["loss_critic"], critic, rtol=1e-4, atol=1e-5)
    assert "loss_entropy" not in losses.keys()  # entropy_coef 0 (recipe)


# ---- metrics -----------------------------------------------------------------------------------------
def test_batch_metrics_count_onsets_across_resets():
    """Safety counters of 1 env over 4 steps, an episode ending (with its collision) at step 1, then a reset."""
    count_before = torch.tensor([[0, 1, 0, 0]])[..., None]  # the root entry: 0 again after the reset
    count_after = torch.tensor([[1, 1, 0, 2]])[..., None]  # step 3 has 2 onsets (termination switched off)
    collision = torch.tensor([[True, False, False, True]])[..., None]
    force = torch.tensor([[10.0, 0.0, 0.0, 30.0]])[..., None]
    done = torch.tensor([[False, True, False, False]])[..., None]

    def safety(count, jl):
        return {
            "collision_count": count,
            "joint_limit_count": jl,
            "collision": collision,
            "collision_force": force,
            "diverged": done & False,
        }

    batch = TensorDict(
        {
            "safety": safety(count_before, torch.tensor([[0, 0, 0, 1]])[..., None]),
            "next": {
                "safety": safety(count_after, torch.tensor([[0, 0, 1, 1]])[..., None]),
                "done": done,
                "reward": torch.tensor([[1.0, 2.0, 3.0, 4.0]])[..., None],
                "episode_reward": torch.tensor([[1.0, 3.0, 3.0, 7.0]])[..., None],
                "step_count": torch.tensor([[1, 2, 1, 2]])[..., None],
            },
        },
        batch_size=[1, 4],
    )
    m = batch_metrics(batch)
    assert (m["collisions"], m["joint_limits"], m["episodes"], m["reward"], m["episode_length"]) == (3.0, 1.0, 1.0, 3.0, 2.0)
    assert m["step_reward"] == 2.5
    assert (m["collision_force_mean"], m["collision_force_max"]) == (20.0, 30.0)
    assert math.isclose(m["collision_force_p50"], 20.0) and math.isclose(m["collision_force_p90"], 28.0)


@pytest.mark.parametrize("task, obs_size", [("door", 18), ("block", 13)])
def test_one_batch_of_every_other_task(task, obs_size, tmp_path):
    cfg = compose_config(
        "train", [*TINY, f"task={task}", "collector.batches=1", "loss.ppo_epochs=1", f"run_dir={tmp_path}", "logger.progress=false"]
    )
    trainer = PPOTrainer(cfg)
    assert trainer.actor.module[0].module[0][0].in_features == obs_size  # the task's agent observation
    state = trainer.train()
    assert (state.batch, state.frames, state.updates) == (1, 8, 2)
    metrics = state.history[0]
    assert all(math.isfinite(v) for v in metrics.values())
    assert (tmp_path / "checkpoints" / "last.pt").is_file()


def test_metric_action_controller_trains_with_a_25_d_action(tmp_path):
    """controller=rmp_vices_metric_action builds RMPVICESTransform(learn_metric=True): the agent acts in [-1, 1]^25
    and a tiny run trains and checkpoints under its own run directory."""
    from trainers.config import compose_config
    from trainers.environment import make_env

    cfg = compose_config("train", ["controller=rmp_vices_metric_action", "env.num_envs=2", "env.ticks=2"])
    env = make_env(cfg, num_envs=2, seed=0)
    assert env.action_spec.shape == (2, 25)
    assert float(env.action_spec.space.low.min()) == -1.0 and float(env.action_spec.space.high.max()) == 1.0
    env.close()
    tiny = ["env.num_envs=2", "env.episode_steps=6", "env.ticks=2", "collector.frames_per_batch=8", "collector.batches=1"]
    tiny += ["env.compile_tree=false", "loss.mini_batch_size=4", "loss.ppo_epochs=1", "checkpoint.every=1", "logger.progress=false"]
    assert main(["train", *tiny, "controller=rmp_vices_metric_action", f"output_dir={tmp_path}"]) == 0
    assert (tmp_path / "traj" / "rmp_vices_metric_action" / "seed0" / "checkpoints" / "last.pt").exists()


@pytest.mark.parametrize("controller", ["rmp_vices", "rmp_vices_metric_action", "vices"])
def test_env_compile_tree_reaches_the_rmp_transform(controller):
    """``env.compile_tree`` (default true) compiles the RMP-VICES transforms' tree; false, or VICES, stays eager."""
    for flag in (True, False):
        cfg = compose_config("train", [f"controller={controller}", f"env.compile_tree={str(flag).lower()}"])
        env = make_env(cfg, num_envs=2, seed=0)
        tree = getattr(env.transform[0], "tree", None)
        assert (tree is not None and tree.is_compiled) == (flag and controller != "vices")
        env.close()


def test_observation_norm_stays_finite_for_a_constant_component():
    """The moments at the NaN of a door run whose door stayed shut (the handle's y, observation 14, batch 262 of
    ``results/b367_hand/door/rmp_vices/seed1``): ``E[x²] − E[x]²`` rounds to −1.5e-8 in float32.

    TorchRL's ``VecNormV2`` turns that into NaN; ``FiniteVecNorm`` gives the ``eps`` scale, and where the moments
    are consistent (the other component) normalises exactly as ``VecNormV2``.
    """
    from torchrl.envs import VecNormV2

    from trainers.environment import FiniteVecNorm

    loc = torch.tensor([0.41997671127319336, 0.0286727324], dtype=torch.float32)
    second = loc.pow(2) + torch.tensor([-1.4901161193847656e-08, 0.13719211518764496])
    assert float(second[0] - loc[0].pow(2)) < 0
    data = TensorDict({"observation": torch.tensor([[0.41999998688697815, 0.062316928058862686]])}, [1])
    moments = [TensorDict({"observation": value}, []) for value in (loc, second, torch.tensor(1081536))]
    kwargs = {"in_keys": ["observation"], "decay": 0.99999, "eps": 1e-2}
    stock = VecNormV2(**kwargs)._norm(data, *moments)["observation"]
    finite = FiniteVecNorm(**kwargs)._norm(data, *moments)["observation"]
    assert torch.isnan(stock[0, 0])  # the TorchRL behaviour this guards against (a TorchRL fix would flip it)
    bias = 1 - math.exp(1081536 * math.log(0.99999))
    torch.testing.assert_close(finite[0, 0], (data["observation"][0, 0] - loc[0] / bias) / 1e-2)
    torch.testing.assert_close(finite[0, 1], stock[0, 1])


def test_progress_bar_shows_no_nan_before_the_first_episode_ends():
    from trainers.ppo import _postfix

    metrics = {"step_reward": 0.1234, "collisions": 2.0, "joint_limits": 0.0}
    assert _postfix(metrics, math.nan) == {"reward": "—", "step_r": "0.12", "collisions": "2", "joint_limits": "0"}
    assert _postfix(metrics, 12.34)["reward"] == "12.3"
