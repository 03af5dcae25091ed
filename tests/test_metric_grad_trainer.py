"""Trainer wiring of ``controller=rmp_vices_metric_grad``: the structured actor trained end to end.

The env is ``InverseDynamicsTransform`` + ``AgentRateTransform`` (the agent's action is ``q̈``), the actor is
``trainers.structured.make_structured_actor`` (the RMP tree inside the policy), and the PPO batch keeps the robot
state and scene the actor reads, so the loss differentiates through the tree into the metric head.

Oracles: the base env's own (unnormalised) state; the metric head's zero initialisation (it must move after one
PPO update, which only a gradient through the tree can do); an uninterrupted run (exact resume).  Tiny budgets on
the real door env (2 envs, 2 ticks per agent step, 8 frames per batch), as tests/test_trainer.py.
"""

from __future__ import annotations

import csv
import io
import math
from contextlib import redirect_stdout

import pytest
import torch
from conftest import assert_same_training_state, train_killed_after
from torchrl.data import Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tree_torques import tree_context

from envs.door_env import DoorEnv
from rmp_torch.controllers import POSITION_SCALE, ROTATION_SCALE, STIFFNESS_RANGE, goal_command
from rmp_torch.metric import scale_metric_action
from rmp_torch.transforms import InverseDynamicsTransform
from trainers.checkpoint import load_checkpoint
from trainers.cli import main
from trainers.config import ConfigError, compose_config, validate_train_config
from trainers.environment import make_env
from trainers.evaluate import load_policy
from trainers.logs import read_scalar
from trainers.models import build_actor, make_critic
from trainers.ppo import PPO_KEYS, PPOTrainer, ppo_keys
from trainers.structured import METRIC_KEY, POLICY_IN_KEYS, MetricShapedNormal, StructuredRMPPolicy

TINY = ["task=door", "controller=rmp_vices_metric_grad", "env.num_envs=2", "env.episode_steps=4", "env.ticks=2"]
TINY += ["collector.frames_per_batch=8", "collector.batches=2", "loss.mini_batch_size=4", "loss.ppo_epochs=2"]
TINY += ["checkpoint.every=1", "logger.progress=false"]
METRIC_HEAD = ("module.0.module.metric_head.weight", "module.0.module.metric_head.bias")


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def _policy(actor) -> StructuredRMPPolicy:
    return actor.module[0].module


def test_env_holds_raw_state_and_the_actor_is_structured():
    """The env's controller is the inverse-dynamics transform (a 7-D ``q̈`` action); only ``"observation"`` is
    normalised, so the tree reads the base env's raw robot state and scene."""
    cfg = compose_config("train", TINY)
    env = make_env(cfg, num_envs=2, seed=4)
    assert isinstance(env.transform[0], InverseDynamicsTransform)
    assert isinstance(env.full_action_spec_unbatched["action"], Unbounded) and env.action_spec.shape == (2, 7)
    td = env.reset()
    raw = env.base_env.current_state()
    for key in POLICY_IN_KEYS[1:]:
        assert torch.equal(td.get(key), raw.get(key)), key
    assert not torch.allclose(td.get("observation"), raw.get("observation")), "the observation must be normalised"
    actor = build_actor(cfg, env)
    policy = _policy(actor)
    assert isinstance(policy, StructuredRMPPolicy) and policy.robot is env.base_env.robot
    assert policy.trunk[0].in_features == 18 and policy.trunk[0].out_features == 64  # door observation, model.hidden
    assert all(float(getattr(policy.metric_head, n).detach().abs().max()) == 0 for n in ("weight", "bias"))  # the paper's metrics
    # the loss keeps what the actor reads; for the other controllers the kept keys are unchanged
    critic = make_critic(18, cfg.model)
    kept = ppo_keys(actor, critic)
    assert set(POLICY_IN_KEYS) <= set(kept) and set(PPO_KEYS) <= set(kept)
    plain = compose_config("train", [k for k in TINY if not k.startswith("controller=")])
    assert ppo_keys(build_actor(plain, make_env(plain, num_envs=1, seed=0, episode_steps=1)), critic) == PPO_KEYS
    env.close()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``rmp-vices train`` (2 batches, door, this controller), then ``rmp-vices evaluate`` of its checkpoint.

    With the paper's planes (``task.tree_options=null``): their dampers weigh every distance, so the collision
    scale gets a gradient in these few states near home; the door's own plane dampers act within 10-20 cm only."""
    root = tmp_path_factory.mktemp("metric_grad")
    with redirect_stdout(io.StringIO()):
        assert main(["train", *TINY, "task.tree_options=null", f"run_dir={root / 'run'}"]) == 0
        assert main(["evaluate", f"checkpoint={root / 'run'}", "episodes=2", "num_envs=2", "seed=3", f"out_dir={root / 'eval'}"]) == 0
    return root


def test_one_ppo_update_moves_the_metric_head(trained):
    state = load_checkpoint(trained / "run")
    assert (state["batch"], state["frames"], state["updates"]) == (2, 16, 2 * 2 * 2)
    for name in METRIC_HEAD:  # initialised at exactly 0 (test above): only PPO's gradient through the tree moves it
        value = state["actor"][name]
        assert bool(torch.isfinite(value).all()) and float(value.abs().max()) > 0, name
    # every metric — position factor, orientation factor, collision scale — moved, each through its own leaf
    bias = state["actor"][METRIC_HEAD[1]]
    assert float(bias[:6].abs().min()) > 0 and float(bias[6:12].abs().min()) > 0 and float(bias[12].abs()) > 0
    for name in ("loss_objective", "loss_critic", "kl_approx"):
        _, values = read_scalar(trained / "run", f"train/{name}")
        assert len(values) == 2 and all(math.isfinite(v) for v in values), name
    # the evaluation rebuilt the structured actor from the checkpoint
    cfg, actor = load_policy(state)
    assert isinstance(_policy(actor), StructuredRMPPolicy)
    assert torch.equal(_policy(actor).metric_head.bias, bias)


def test_evaluate_writes_a_table_i_row(trained):
    with (trained / "eval" / "table_i.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1
    row = rows[0]
    label = (
        "episode: 4 steps, training: collector.frames_per_batch=8, env.num_envs=2, env.ticks=2, loss.mini_batch_size=4, loss.ppo_epochs=2"
    )
    assert (row["controller"], row["task"], row["runs"], row["episodes"]) == (f"rmp_vices_metric_grad [{label}]", "door", "1", "2")
    assert math.isfinite(float(row["reward_mean"])) and float(row["reward_std"]) >= 0
    assert f"| RMP-VICES + metric (PPO gradient) [{label}] | door-open |" in (trained / "eval" / "table_i.md").read_text()


def test_resume_is_exact(tmp_path):
    """Killed after batch 2 (its checkpoint not written), resumed from batch 1's: identical to 2 batches straight."""
    straight = PPOTrainer(compose_config("train", [*TINY, f"run_dir={tmp_path / 'a'}"]))
    fresh = {n: p.detach().clone() for n, p in straight.loss.named_parameters() if p.requires_grad}
    straight.train()
    killed = PPOTrainer(compose_config("train", [*TINY, f"run_dir={tmp_path / 'b'}"]))
    train_killed_after(killed, 2)
    resumed = PPOTrainer(compose_config("train", [*TINY, f"run_dir={tmp_path / 'b'}"]))
    resumed.train()
    assert len(resumed.state.history) == 1 and resumed.state.updates == straight.state.updates == 8
    assert_same_training_state(straight, resumed)
    # every trainable parameter moved (metric head included), so the comparison is not of two initialisations
    trained_params = dict(straight.loss.named_parameters())
    assert len(fresh) > 0 and all(not torch.equal(trained_params[n], p) for n, p in fresh.items())
    assert any("metric_head" in n for n in fresh)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        (["controller.policy.noise=gaussian"], "controller.policy.noise"),
        (["controller.policy.noise=null"], "controller.policy.noise"),
        (["controller.policy.noise=metric", "controller.policy.metric_scale=0"], "controller.policy.metric_scale"),
        (["controller.policy.metric_scale=-1"], "controller.policy.metric_scale"),
    ],
)
def test_bad_noise_options_fail_naming_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        validate_train_config(compose_config("train", [*TINY, *overrides]))
    with pytest.raises(ValueError, match="noise"):
        StructuredRMPPolicy(18, noise="gaussian")


def test_structured_policy_feeds_the_door_tree_its_optional_keys():
    """With the door's tree options (the hand free of the panel, moving planes) the structured policy's ``q̈`` is
    its tree's on the env's whole scene, the hand-contact flags and the plane rates included.  The oracle builds the
    context from the state directly; the same call with the panel's rate zeroed differs, so the rate is read."""
    env = DoorEnv(2, seed=5, dtype=torch.float64)
    state = env.current_state()
    rates = torch.zeros(2, 2, 3, dtype=torch.float64)
    rates[:, 1, 2] = -1.0  # the panel closes in on the arm at home (tests/test_moving_planes.py)
    state["obstacles", "plane_angular_velocities"] = rates
    options = {"hand_geoms": ["hand_geom"], "contact_plane_collision": {"cutoff": 0.5}, "moving_planes": True}
    torch.manual_seed(0)
    policy = StructuredRMPPolicy(state["observation"].shape[-1], env.robot, tree_options=options).double()
    assert {"plane_hand_contact", "plane_angular_velocities"} <= set(policy.tree.context_spec()[0])

    def policy_qdd(td):
        return policy(td["observation"], *[td.get(key) for key in POLICY_IN_KEYS[1:]])[0]

    vices, metric = policy.agent_command(state["observation"])
    robot = {k: state["robot", k] for k in ("ee_position", "ee_rotation")}
    command = goal_command(vices, robot["ee_position"], robot["ee_rotation"], POSITION_SCALE, ROTATION_SCALE, STIFFNESS_RANGE)
    context = tree_context(state, {**command, **scale_metric_action(metric).as_context()})
    expected = policy.tree(state["robot", "q"], state["robot", "qd"], context).qdd
    torch.testing.assert_close(policy_qdd(state), expected, rtol=0, atol=0)
    resting = state.clone()
    resting["obstacles", "plane_angular_velocities"] = torch.zeros_like(rates)
    assert float((policy_qdd(resting) - expected).abs().max()) > 1e-6


def test_metric_noise_trains_and_evaluates_deterministically(tmp_path):
    """One PPO batch with ``noise=metric``: finite KL, the metric head moved; the rebuilt actor's deterministic
    action is the tree's ``q̈`` (the mean)."""
    cfg = compose_config("train", [*TINY, "collector.batches=1", "controller.policy.noise=metric", f"run_dir={tmp_path}"])
    validate_train_config(cfg)
    trainer = PPOTrainer(cfg)
    assert METRIC_KEY not in trainer.ppo_keys  # the loss recomputes the metric from the stored state
    trainer.train()
    _, kl = read_scalar(tmp_path, "train/kl_approx")
    assert len(kl) == 1 and math.isfinite(float(kl[0]))
    state = load_checkpoint(tmp_path)
    assert float(state["actor"][METRIC_HEAD[1]].abs().max()) > 0
    _, actor = load_policy(state)
    assert _policy(actor).noise == "metric"
    env = make_env(cfg, num_envs=2, seed=1)
    td = env.reset()
    with torch.no_grad():
        assert isinstance(actor.get_dist(td.clone()), MetricShapedNormal)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = actor(td.clone())
    assert torch.equal(out["action"], out["loc"])
    env.close()
