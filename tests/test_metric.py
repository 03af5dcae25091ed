"""Learned metrics: ``rmp_torch.metric``, the metric inputs of the leaves, the 25-D
``RMPVICESTransform(learn_metric=True)``, and the structured actor of ``trainers/structured.py``.

Oracles: a Cholesky factor written here in numpy; the fixed-metric tree / transform (neutral parameters must
reproduce them bit for bit); pullbacks ``Jᵀ M (a − J̇q̇)``, ``Jᵀ M J`` formed here from the tree's own
Jacobians; hand-written control-tick loops on the base env; ``gradcheck`` (float64) for derivatives.
All states are real env states (``TrajFollowEnv(...).current_state()``, float64).
"""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch.autograd import gradcheck
from torchrl.data import Bounded
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from tree_torques import tree_context

from envs.traj_follow import TrajFollowEnv
from rmp_torch.leaves import CollisionDamper, ImpedanceAttractor, OrientationAttractor
from rmp_torch.metric import COLLISION_SCALE, DIAGONAL_SCALE, OFF_DIAGONAL_SCALE, scale_metric_action, spd_metric
from rmp_torch.state import TaskState
from rmp_torch.transforms import CLIPPED_KEY, GOAL_KEYS, AgentRateTransform, InverseDynamicsTransform, RMPVICESTransform
from rmp_torch.tree import leaf_blocks
from trainers.structured import (
    METRIC_KEY,
    POLICY_IN_KEYS,
    MetricShapedNormal,
    StructuredRMPPolicy,
    make_structured_actor,
    metric_noise_scale_tril,
)

DT = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def make_base(num_envs: int = 2, seed: int = 0, **kwargs) -> TrajFollowEnv:
    return TrajFollowEnv(num_envs=num_envs, seed=seed, dtype=DT, reset_noise=0.2, **kwargs)


def moving_state(num_envs: int = 3, seed: int = 5) -> tuple[TrajFollowEnv, TensorDict]:
    """A real env state with non-zero joint velocities (a few ticks of a constant torque)."""
    env = make_base(num_envs, seed)
    td = env.current_state()
    torque = 0.5 * torch.as_tensor(env.robot.torque_limits) * torch.tensor([1.0, -0.5, 0.5, 0.5, -1.0, 0.5, -1.0])
    for _ in range(3):
        td = env.step(td.set("action", td["robot", "bias"] + 0.3 * torque))["next"]
    return env, env.current_state()


def numpy_metric(a: np.ndarray, sd: float = DIAGONAL_SCALE, so: float = OFF_DIAGONAL_SCALE) -> np.ndarray:
    """``L Lᵀ`` with ``L = [[e^{sd a0}, 0, 0], [so a3, e^{sd a1}, 0], [so a4, so a5, e^{sd a2}]]`` (one sample)."""
    a = np.clip(a, -1, 1)
    low = np.array([[np.exp(sd * a[0]), 0, 0], [so * a[3], np.exp(sd * a[1]), 0], [so * a[4], so * a[5], np.exp(sd * a[2])]])
    return low @ low.T


# ---------------------------------------------------------------------------------------------
# §1 the metric parametrisation
# ---------------------------------------------------------------------------------------------
def test_metric_parameters_identity_at_zero_and_numpy_cholesky() -> None:
    zero = scale_metric_action(torch.zeros(4, 13, dtype=DT))
    eye = torch.eye(3, dtype=DT).expand(4, 3, 3)
    assert torch.equal(zero.metric_position, eye) and torch.equal(zero.metric_rotation, eye)
    assert torch.equal(zero.collision_metric_scale, torch.ones(4, dtype=DT))
    a = torch.tensor(np.random.default_rng(0).uniform(-1.5, 1.5, (5, 13)))
    cmd = scale_metric_action(a)
    for i in range(5):
        np.testing.assert_allclose(cmd.metric_position[i].numpy(), numpy_metric(a[i, 0:6].numpy()), rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(cmd.metric_rotation[i].numpy(), numpy_metric(a[i, 6:12].numpy()), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(cmd.collision_metric_scale.numpy(), np.exp(COLLISION_SCALE * np.clip(a[:, 12].numpy(), -1, 1)), rtol=1e-14)
    # SPD with a bounded spectrum at the extreme corners of the box
    corners = torch.tensor(np.random.default_rng(1).choice([-1.0, 1.0], (64, 6)))
    eig = torch.linalg.eigvalsh(spd_metric(corners))
    assert bool((eig > 1e-3).all()) and bool((eig < 20).all())
    with pytest.raises(ValueError, match="metric action"):
        scale_metric_action(torch.zeros(2, 12, dtype=DT))


def test_shape_only_metrics_have_unit_determinant_and_the_dampers_keep_their_weight() -> None:
    a = torch.tensor(np.random.default_rng(3).uniform(-1.5, 1.5, (64, 13)))
    shape = scale_metric_action(a, shape_only=True)
    for metric in (shape.metric_position, shape.metric_rotation):
        torch.testing.assert_close(torch.linalg.det(metric), torch.ones(64, dtype=DT), rtol=1e-12, atol=1e-12)
        assert bool((torch.linalg.eigvalsh(metric) > 0).all())
    assert torch.equal(shape.collision_metric_scale, torch.ones(64, dtype=DT))  # whatever a[12] says
    # the oracle: with no off-diagonals the shape-only metric is the full one divided by det^(1/3)
    diagonal = a.clone()
    diagonal[:, 3:6] = diagonal[:, 9:12] = 0.0
    full = scale_metric_action(diagonal).metric_position
    expected = full / torch.linalg.det(full)[:, None, None] ** (1 / 3)
    torch.testing.assert_close(scale_metric_action(diagonal, shape_only=True).metric_position, expected, rtol=1e-12, atol=1e-12)
    # with off-diagonals: the numpy Cholesky of the centred log-diagonal
    clipped = np.clip(a.numpy(), -1, 1)
    for i in range(4):
        centred = clipped[i, 6:12].copy()
        centred[0:3] -= centred[0:3].mean()
        # centred entries reach ±2: halved, with the scales doubled, they pass numpy_metric's clip to [−1, 1] unchanged
        half = numpy_metric(centred / 2, sd=2 * DIAGONAL_SCALE, so=2 * OFF_DIAGONAL_SCALE)
        np.testing.assert_allclose(shape.metric_rotation[i].numpy(), half, rtol=1e-12, atol=1e-13)
    # neutral at 0, exactly, and a log-diagonal that is already equal is the identity's shape
    zero = scale_metric_action(torch.zeros(2, 13, dtype=DT), shape_only=True)
    assert torch.equal(zero.metric_position, torch.eye(3, dtype=DT).expand(2, 3, 3))
    uniform = torch.zeros(1, 13, dtype=DT)
    uniform[:, 0:3] = 0.7
    eye = torch.eye(3, dtype=DT)[None]
    torch.testing.assert_close(scale_metric_action(uniform, shape_only=True).metric_position, eye, rtol=0, atol=1e-15)


def test_shape_only_metric_gradcheck() -> None:
    a = torch.tensor(np.random.default_rng(4).uniform(-0.9, 0.9, (3, 13)), requires_grad=True)

    def metrics(x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        cmd = scale_metric_action(x, shape_only=True)
        return cmd.metric_position, cmd.metric_rotation

    assert gradcheck(metrics, (a,), eps=1e-6, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# §1 leaves: metric inputs, natural-form force, pullback, gradcheck
# ---------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _state_and_contexts():
    env, state = moving_state()
    fixed = RMPVICESTransform(env.robot)
    learned = RMPVICESTransform(env.robot, learn_metric=True)
    action = torch.tensor(np.random.default_rng(2).uniform(-0.8, 0.8, (3, 25)))
    s = {k: state["robot", k] for k in ("q", "qd", "ee_position", "ee_rotation")}
    context = tree_context(state, learned.command_from_action(action, s))
    return env, state, fixed, learned, action, context


def test_attractor_metric_natural_force_and_pullback_on_env_states() -> None:
    _, state, fixed, learned, _, context = _state_and_contexts()
    q, qd = state["robot", "q"], state["robot", "qd"]
    res = learned.tree(q, qd, context, keep=True)
    ref = fixed.tree(q, qd, {k: v for k, v in context.items() if "metric" not in k}, keep=True)
    for leaf, node, key in (("ee_attractor", "ee_position", "metric_position"), ("ee_orientation", "ee_rotation", "metric_rotation")):
        out, st = res.leaf_outputs[leaf], res.states[node]
        metric = context[key]
        assert out.metric.shape == (3, 1, 3, 3) and torch.equal(out.metric[:, 0], metric)
        torch.testing.assert_close(out.accel, ref.leaf_outputs[leaf].accel, rtol=0, atol=0)  # the metric leaves a unchanged
        force, _ = leaf_blocks(st, out)
        torch.testing.assert_close(force[:, 0], torch.einsum("bij,bj->bi", metric, out.accel[:, 0]), rtol=1e-14, atol=1e-12)
        jac, jdqd = st.J[:, 0], st.Jdqd[:, 0]  # [B, 3, 7], [B, 3]
        f_expect = torch.einsum("bmi,bmk,bk->bi", jac, metric, out.accel[:, 0] - jdqd)
        m_expect = torch.einsum("bmi,bmk,bkj->bij", jac, metric, jac)
        torch.testing.assert_close(res.leaf_terms[leaf][0], f_expect, rtol=1e-12, atol=1e-10)
        torch.testing.assert_close(res.leaf_terms[leaf][1], m_expect, rtol=1e-12, atol=1e-10)
    # collision dampers: pulled-back terms are the fixed ones times the scale (linear in the leaf's f and M)
    scale = context["collision_metric_scale"][:, None]
    for leaf in ("sphere_damper", "plane_damper"):
        torch.testing.assert_close(res.leaf_terms[leaf][0], scale * ref.leaf_terms[leaf][0], rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(res.leaf_terms[leaf][1], scale[..., None] * ref.leaf_terms[leaf][1], rtol=1e-12, atol=1e-12)
    assert float(ref.leaf_terms["plane_damper"][1].abs().max()) + float(ref.leaf_terms["sphere_damper"][1].abs().max()) > 0
    # the root metric and q̈ change with the metrics
    assert not torch.allclose(res.qdd, ref.qdd)


def _task_state(x: torch.Tensor, xd: torch.Tensor) -> TaskState:
    return TaskState(x=x, xd=xd)


def test_leaf_gradcheck_with_metric_inputs() -> None:
    gen = torch.Generator().manual_seed(3)
    b = 2

    def rnd(*shape: int) -> torch.Tensor:
        return (2 * torch.rand(*shape, generator=gen, dtype=DT) - 1).requires_grad_()

    metric = spd_metric(torch.rand(b, 6, generator=gen, dtype=DT)).detach().requires_grad_()
    x, xd, goal = rnd(b, 1, 3), rnd(b, 1, 3), rnd(b, 3)
    kp = (50 + 100 * torch.rand(b, 3, generator=gen, dtype=DT)).requires_grad_()
    pos = ImpedanceAttractor(metric_key="m")

    def pos_fn(x, xd, goal, kp, metric):
        out = pos(_task_state(x, xd), {"goal_position": goal, "stiffness_position": kp, "m": metric})
        return out.accel, out.metric, leaf_blocks(_task_state(x, xd), out)[0]

    assert gradcheck(pos_fn, (x, xd, goal, kp, metric))
    rot = OrientationAttractor(metric_key="m")
    r0 = torch.linalg.matrix_exp(torch.tensor([[0, -0.3, 0.2], [0.3, 0, -0.1], [-0.2, 0.1, 0]], dtype=DT)).expand(b, 1, 3, 3)
    goal_rot = torch.linalg.matrix_exp(torch.tensor([[0, 0.1, 0.4], [-0.1, 0, 0.2], [-0.4, -0.2, 0]], dtype=DT)).expand(b, 3, 3)

    def rot_fn(xd, kp, metric):
        state = _task_state(r0, xd)
        out = rot(state, {"goal_rotation": goal_rot, "stiffness_rotation": kp, "m": metric})
        return leaf_blocks(state, out)[0]

    assert gradcheck(rot_fn, (xd, kp, metric))
    # collision damper with a scale, with and without GDS curvature, at approaching, clear distances
    dist = (0.05 + 0.2 * torch.rand(b, 4, 1, generator=gen, dtype=DT)).requires_grad_()
    rate = (-0.1 - 0.3 * torch.rand(b, 4, 1, generator=gen, dtype=DT)).requires_grad_()
    scale = (0.5 + torch.rand(b, generator=gen, dtype=DT)).requires_grad_()
    for curvature in (False, True):
        damper = CollisionDamper(curvature=curvature, scale_key="s")

        def col_fn(dist, rate, scale, damper=damper):
            state = _task_state(dist, rate)
            out = damper(state, {"s": scale})
            return out.metric, leaf_blocks(state, out)[0]

        assert gradcheck(col_fn, (dist, rate, scale))
        plain = CollisionDamper(curvature=curvature)(_task_state(dist, rate), {})
        scaled = damper(_task_state(dist, rate), {"s": scale})
        torch.testing.assert_close(scaled.metric, scale[:, None, None] * plain.metric, rtol=1e-15, atol=0)
        # without the key the leaf is the plain one, bit for bit
        unscaled = damper(_task_state(dist, rate), {})
        assert torch.equal(unscaled.metric, plain.metric)


# ---------------------------------------------------------------------------------------------
# §1 the 25-D transform
# ---------------------------------------------------------------------------------------------
def test_learn_metric_transform_neutral_parameters_are_exactly_the_fixed_metric() -> None:
    env, state, fixed, learned, _, _ = _state_and_contexts()
    vices = torch.tensor(np.random.default_rng(7).uniform(-1, 1, (3, 12)))
    out_fixed = fixed.inv(state.clone().set("action", vices))
    out_learned = learned.inv(state.clone().set("action", torch.cat([vices, torch.zeros(3, 13, dtype=DT)], -1)))
    assert torch.equal(out_learned.get("action"), out_fixed.get("action"))
    assert torch.equal(out_learned.get(CLIPPED_KEY), out_fixed.get(CLIPPED_KEY))
    # spec: Bounded [-1, 1]^25
    spec = learned.transform_action_spec(env.full_action_spec.clone())["action"]
    assert isinstance(spec, Bounded) and spec.shape == (3, 25)
    assert bool((spec.space.low == -1).all()) and bool((spec.space.high == 1).all())
    with pytest.raises(ValueError, match="action"):
        learned.inv(state.clone().set("action", vices))
    with pytest.raises(ValueError, match="learned_metric"):  # a tree that would ignore the metric part
        RMPVICESTransform(env.robot, tree=fixed.tree, learn_metric=True)


def test_learn_metric_transform_matches_tree_with_numpy_metrics() -> None:
    _, state, _, learned, action, _ = _state_and_contexts()
    out = learned.inv(state.clone().set("action", action))
    command = {key[-1]: out.get(key) for key in GOAL_KEYS}
    a = action.numpy()
    command["metric_position"] = torch.tensor(np.stack([numpy_metric(r[12:18]) for r in a]))
    command["metric_rotation"] = torch.tensor(np.stack([numpy_metric(r[18:24]) for r in a]))
    command["collision_metric_scale"] = torch.tensor(np.exp(COLLISION_SCALE * a[:, 24]))
    qdd = learned.tree(state["robot", "q"], state["robot", "qd"], tree_context(state, command)).qdd
    torque = (state["robot", "mass_matrix"] @ qdd[..., None])[..., 0] + state["robot", "bias"]
    limits = torch.as_tensor(learned.robot.torque_limits)
    torch.testing.assert_close(out.get("action"), torque.clamp(-limits, limits), rtol=1e-10, atol=1e-10)


def test_shape_only_transform_is_the_full_transform_on_the_normalised_action() -> None:
    """The shape-only transform's torques at an action are the full-metric transform's at the same action with each
    factor's log-diagonal centred and the collision entry 0; its collision entry changes nothing."""
    env, state, _, learned, action, _ = _state_and_contexts()
    shape = RMPVICESTransform(env.robot, learn_metric=True, metric_shape_only=True)
    assert shape.metric_shape_only and not learned.metric_shape_only
    normalised = action.clone()
    for start in (12, 18):
        normalised[:, start : start + 3] -= normalised[:, start : start + 3].mean(-1, keepdim=True)
    normalised[:, 24] = 0.0
    out = shape.inv(state.clone().set("action", action))
    torch.testing.assert_close(
        out.get("action"), learned.inv(state.clone().set("action", normalised)).get("action"), rtol=1e-12, atol=1e-12
    )
    assert not torch.allclose(out.get("action"), learned.inv(state.clone().set("action", action)).get("action"))
    turned_down = action.clone()
    turned_down[:, 24] = -1.0
    assert torch.equal(shape.inv(state.clone().set("action", turned_down)).get("action"), out.get("action"))
    with pytest.raises(ValueError, match="metric_shape_only"):
        RMPVICESTransform(env.robot, metric_shape_only=True)  # no learned metric to normalise
    with pytest.raises(ValueError, match="metric_shape_only"):
        RMPVICESTransform(env.robot, learn_metric=True, metric_shape_only="yes")


def test_learn_metric_env_holds_the_metric_over_the_ticks() -> None:
    ticks = 3
    check_env_specs(TransformedEnv(make_base(2, seed=4), Compose(RMPVICESTransform(learn_metric=True), AgentRateTransform(ticks))))
    env = TransformedEnv(make_base(2, seed=4), Compose(RMPVICESTransform(learn_metric=True), AgentRateTransform(ticks)))
    manual = make_base(2, seed=4)
    learned = RMPVICESTransform(manual.robot, learn_metric=True)
    action = torch.tensor(np.random.default_rng(9).uniform(-1, 1, (2, 25)))
    td = env.reset()
    manual_td = manual.reset()
    held = learned.inv(manual_td.clone().set("action", action))
    command = {key[-1]: held.get(key) for key in GOAL_KEYS}
    command.update(scale_metric_action(action[:, 12:]).as_context())  # metrics from the first tick's action, held
    limits = torch.as_tensor(manual.robot.torque_limits)
    for _ in range(ticks):
        qdd = learned.tree(manual_td["robot", "q"], manual_td["robot", "qd"], tree_context(manual_td, command)).qdd
        torque = (manual_td["robot", "mass_matrix"] @ qdd[..., None])[..., 0] + manual_td["robot", "bias"]
        manual_td = manual.step(manual_td.clone().set("action", torque.clamp(-limits, limits)))["next"]
    out = env.step(td.set("action", action))["next"]
    torch.testing.assert_close(out["robot", "q"], manual_td["robot", "q"], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out["robot", "qd"], manual_td["robot", "qd"], rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# §2 inverse dynamics transform and the structured actor
# ---------------------------------------------------------------------------------------------
def test_inverse_dynamics_transform_holds_the_acceleration() -> None:
    ticks = 3
    check_env_specs(TransformedEnv(make_base(2, seed=6), Compose(InverseDynamicsTransform(), AgentRateTransform(ticks))))
    env = TransformedEnv(make_base(2, seed=6), Compose(InverseDynamicsTransform(), AgentRateTransform(ticks)))
    manual = make_base(2, seed=6)
    qdd = torch.tensor(np.random.default_rng(1).normal(0, 300, (2, 7)))  # large enough that some torques clip
    limits = torch.as_tensor(manual.robot.torque_limits)
    manual_td = manual.reset()
    for _ in range(ticks):
        torque = (manual_td["robot", "mass_matrix"] @ qdd[..., None])[..., 0] + manual_td["robot", "bias"]
        manual_td = manual.step(manual_td.clone().set("action", torque.clamp(-limits, limits)))["next"]
    out = env.step(env.reset().set("action", qdd))["next"]
    torch.testing.assert_close(out["robot", "q"], manual_td["robot", "q"], rtol=1e-12, atol=1e-12)
    assert float(out.get(CLIPPED_KEY).max()) > 0, "pick an acceleration that clips some torques"


def _policy(obs_size: int, robot, seed: int = 0, **options) -> StructuredRMPPolicy:
    torch.manual_seed(seed)
    return StructuredRMPPolicy(obs_size, robot, **options).double()


def test_structured_actor_with_neutral_metric_reproduces_rmp_vices() -> None:
    env, state, fixed, _, _, _ = _state_and_contexts()
    policy = _policy(state["observation"].shape[-1], env.robot)
    actor = make_structured_actor(policy, env.full_action_spec_unbatched)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = actor(state.clone())
    vices, metric = policy.agent_command(state["observation"])
    assert torch.equal(metric, torch.zeros_like(metric))
    s = {k: state["robot", k] for k in ("q", "qd", "ee_position", "ee_rotation")}
    qdd = fixed.tree(state["robot", "q"], state["robot", "qd"], tree_context(state, fixed.command_from_action(vices, s))).qdd
    # the learned-metric tree multiplies by its neutral metric (exactly 1) where the fixed tree does not, so BLAS may
    # group the float64 products differently: bit-equal on some CPUs, 4e-13 apart (5e-13 relative) on others
    torch.testing.assert_close(out["loc"], qdd, rtol=1e-11, atol=1e-11)
    assert torch.equal(out["action"], out["loc"])  # the deterministic policy is the tree's q̈


def test_structured_actor_with_a_shape_only_metric_feeds_the_tree_unit_determinant_metrics() -> None:
    env, state, _, _, _, _ = _state_and_contexts()
    policy = _policy(state["observation"].shape[-1], env.robot, metric_shape_only=True)
    full = _policy(state["observation"].shape[-1], env.robot)
    with torch.no_grad():  # the same metric head, away from 0
        for p in (policy, full):
            p.metric_head.bias.uniform_(-0.9, 0.9, generator=torch.Generator().manual_seed(6))
    vices, metric = policy.agent_command(state["observation"])
    inputs = {key[-1]: state.get(key) for key in POLICY_IN_KEYS[1:] if key in state.keys(include_nested=True)}
    shaped, unshaped = (p.tree_context(vices, metric, inputs) for p in (policy, full))
    for key in ("metric_position", "metric_rotation"):
        torch.testing.assert_close(torch.linalg.det(shaped[key]), torch.ones(3, dtype=DT), rtol=1e-12, atol=1e-12)
        assert not torch.allclose(torch.linalg.det(unshaped[key]), torch.ones(3, dtype=DT))
    assert torch.equal(shaped["collision_metric_scale"], torch.ones(3, dtype=DT))


@functools.lru_cache(maxsize=2)
def _collected(noise: str = "isotropic"):
    """2 envs × 3 agent steps (2 ticks each) collected without gradients, as a Collector does."""
    base = make_base(2, seed=11)
    env = TransformedEnv(base, Compose(InverseDynamicsTransform(base.robot), AgentRateTransform(2)))
    obs_size = env.observation_spec["observation"].shape[-1]
    policy = _policy(obs_size, base.robot, seed=1, noise=noise)
    with torch.no_grad():  # a metric head away from 0, so the checks are not only at the neutral point
        policy.metric_head.weight.normal_(0.0, 0.1, generator=torch.Generator().manual_seed(2))
        policy.metric_head.bias.uniform_(-0.5, 0.5, generator=torch.Generator().manual_seed(3))
    actor = make_structured_actor(policy, env.full_action_spec_unbatched)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        data = env.rollout(3, actor, break_when_any_done=False)
    return env, policy, actor, data


@pytest.mark.parametrize("noise", ["isotropic", "metric"])
def test_ppo_loss_backward_reaches_the_metric_parameters(noise: str) -> None:
    _, policy, actor, data = _collected(noise)
    obs_size = data["observation"].shape[-1]
    torch.manual_seed(0)
    critic = ValueOperator(
        MLP(in_features=obs_size, out_features=1, num_cells=[64, 64], activation_class=torch.nn.Tanh), in_keys=["observation"]
    )
    critic = critic.double()
    with torch.no_grad():
        GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)(data)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_bonus=False, normalize_advantage=False)
    policy.zero_grad(set_to_none=True)
    losses = loss(data.reshape(-1))
    (losses["loss_objective"] + losses["loss_critic"]).backward()
    for name in ("weight", "bias"):
        grad = getattr(policy.metric_head, name).grad
        assert grad is not None and bool(torch.isfinite(grad).all()), name
        assert float(grad.abs().max()) > 0, name
    # each metric (position factor, orientation factor, collision scale) gets a gradient of its own, through the tree
    grad = policy.metric_head.bias.grad
    assert float(grad[:6].abs().max()) > 0 and float(grad[6:12].abs().max()) > 0
    assert float(grad[12].abs()) > 0, "the collision scale got no gradient: no damper was active in the collected states"


@pytest.mark.parametrize("noise", ["isotropic", "metric"])
def test_actor_log_prob_gradcheck_wrt_metric_parameters(noise: str) -> None:
    """The log-probability PPO re-scores (``actor.get_dist(stored state).log_prob(stored q̈)``) as a function of
    the metric head's parameters, swapped into the actor functionally (as torchrl's losses do).  With
    ``noise="metric"`` the gradient runs through the mean and through the root metric in the precision."""
    _, policy, actor, data = _collected(noise)
    batch = data[:, :2].reshape(-1).exclude("loc", "scale", METRIC_KEY, "action_log_prob")  # 4 stored samples
    params = TensorDict.from_module(actor)
    key_w, key_b = ("module", "0", "module", "metric_head", "weight"), ("module", "0", "module", "metric_head", "bias")
    assert params.get(key_w) is policy.metric_head.weight, "the functional key must name the metric head"
    weight0, bias0 = policy.metric_head.weight.detach().clone(), policy.metric_head.bias.detach().clone()

    def log_prob(weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        swapped = params.detach().clone()
        swapped.set(key_w, weight)
        swapped.set(key_b, bias)
        with swapped.to_module(actor):
            return actor.get_dist(batch.clone()).log_prob(batch["action"])

    assert log_prob(weight0, bias0).shape == (4,)
    bias = bias0.clone().requires_grad_()
    (grad,) = torch.autograd.grad(log_prob(weight0, bias).sum(), bias)
    assert float(grad.abs().max()) > 1e-6, "the log-probability must depend on the metric parameters"
    bias = bias0.clone().requires_grad_()
    weight = weight0.clone().requires_grad_()
    assert gradcheck(lambda b: log_prob(weight0, b), (bias,), eps=1e-6, atol=1e-6)
    assert gradcheck(lambda w: log_prob(w, bias0), (weight,), eps=1e-6, atol=1e-6, fast_mode=True)


# ---------------------------------------------------------------------------------------------
# §2 metric-shaped exploration noise (noise="metric")
# ---------------------------------------------------------------------------------------------
def _numpy_log_density(x: np.ndarray, loc: np.ndarray, std: np.ndarray, metric: np.ndarray, m0: float) -> float:
    """``log N(x; loc, Σ)`` with the precision ``P = D⁻¹ (I + M/m0) D⁻¹`` written out (no Cholesky, no inverse)."""
    n = loc.shape[-1]
    d_inv = np.diag(1.0 / std)
    precision = d_inv @ (np.eye(n) + 0.5 * (metric + metric.T) / m0) @ d_inv
    sign, logdet = np.linalg.slogdet(precision)
    assert sign > 0
    r = x - loc
    return float(-0.5 * r @ precision @ r + 0.5 * logdet - 0.5 * n * np.log(2 * np.pi))


def test_metric_noise_log_prob_is_the_closed_form_density_and_the_mean_is_the_tree() -> None:
    """At real env states (metric head away from 0): ``log_prob`` against numpy's closed form, the covariance against
    ``D (I + M/m0)⁻¹ D`` by ``torch.linalg.inv``, ``M`` the tree's own root metric, and loc / scale (so the
    deterministic action) bit for bit those of ``noise="isotropic"``."""
    env, iso_policy, iso_actor, data = _collected("isotropic")
    _, policy, actor, _ = _collected("metric")
    torch.testing.assert_close(policy.state_dict(), iso_policy.state_dict(), rtol=0, atol=0)  # same seeds, same net
    state = data.reshape(-1).exclude("loc", "scale", METRIC_KEY, "action", "action_log_prob")  # 6 stored states
    with torch.no_grad():
        iso_out, metric_out = iso_actor.module[0](state.clone()), actor.module[0](state.clone())
    assert torch.equal(metric_out["loc"], iso_out["loc"]) and torch.equal(metric_out["scale"], iso_out["scale"])
    # an anisotropic D and m0 != 1 on a copy (the cached policy serves the other tests)
    m0 = 0.7
    policy = copy.deepcopy(policy)
    policy.metric_scale = m0  # make_structured_actor passes it to the distribution
    with torch.no_grad():
        policy.std.state_independent_scale.copy_(torch.linspace(-1.0, 1.0, 7, dtype=DT))
    actor = make_structured_actor(policy, env.full_action_spec_unbatched)
    with torch.no_grad():
        dist = actor.get_dist(state.clone())
        mine = actor.module[0](state.clone())
    assert isinstance(dist, MetricShapedNormal)
    assert torch.equal(mine["loc"], iso_out["loc"]) and torch.equal(dist.deterministic_sample, iso_out["loc"])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        assert torch.equal(actor(state.clone())["action"], iso_out["loc"])
    # M is the tree's root metric at that state with the policy's own command
    vices, metric_action = policy.agent_command(state["observation"])
    robot = {k: state["robot", k] for k in ("q", "qd", "ee_position", "ee_rotation", "base_position", "base_rotation")}
    robot.update({k: state["obstacles", k] for k in state["obstacles"].keys()})
    with torch.no_grad():
        tree = policy.tree(robot["q"], robot["qd"], policy.tree_context(vices, metric_action, robot))
    assert torch.equal(mine[METRIC_KEY], tree.metric)
    # closed-form density at random actions near the mean
    x = mine["loc"] + torch.tensor(np.random.default_rng(4).normal(0.0, 2.0, (6, 7)))
    expect = [
        _numpy_log_density(x[i].numpy(), mine["loc"][i].numpy(), mine["scale"][i].numpy(), mine[METRIC_KEY][i].numpy(), m0)
        for i in range(6)
    ]
    np.testing.assert_allclose(dist.log_prob(x).numpy(), expect, rtol=1e-10, atol=1e-10)
    d = torch.diag_embed(mine["scale"])
    eye = torch.eye(7, dtype=DT)
    cov = d @ torch.linalg.inv(eye + 0.5 * (mine[METRIC_KEY] + mine[METRIC_KEY].mT) / m0) @ d
    torch.testing.assert_close(dist.covariance_matrix, cov, rtol=1e-10, atol=1e-12)
    assert float(mine[METRIC_KEY].abs().max()) > 1.0, "the states must have a root metric of order 1 or more"
    # zero metric: exactly the isotropic Normal's density
    flat = MetricShapedNormal(mine["loc"], mine["scale"], torch.zeros_like(mine[METRIC_KEY]), m0)
    iso = torch.distributions.Normal(mine["loc"], mine["scale"]).log_prob(x).sum(-1)
    torch.testing.assert_close(flat.log_prob(x), iso, rtol=1e-12, atol=1e-12)


def test_metric_noise_is_suppressed_along_heavily_weighted_directions() -> None:
    """Samples' variance along the root metric's top eigenvector is ``σ² / (1 + λ_max/m0)``, along its bottom one
    ``σ² / (1 + λ_min/m0)`` (isotropic σ), never above σ²; float32 with a metric of 1e6 still factorises."""
    gen = torch.Generator().manual_seed(0)
    basis, _ = torch.linalg.qr(torch.randn(7, 7, generator=gen, dtype=DT))
    eig = torch.tensor([1e-2, 0.1, 0.5, 1.0, 3.0, 30.0, 300.0], dtype=DT)
    metric = basis @ torch.diag(eig) @ basis.T
    sigma, m0 = 3.0, 1.0
    loc = torch.randn(7, generator=gen, dtype=DT)
    dist = MetricShapedNormal(loc, torch.full((7,), sigma, dtype=DT), metric, m0)
    torch.manual_seed(1)
    samples = dist.sample((40000,)) - loc
    var = (samples @ basis).square().mean(0)  # empirical variance along each eigenvector
    expect = sigma**2 / (1 + eig / m0)
    torch.testing.assert_close(var, expect, rtol=0.05, atol=0)
    assert float(var[-1]) < 0.01 * float(var[0])
    assert bool((torch.linalg.eigvalsh(dist.covariance_matrix) <= sigma**2 * (1 + 1e-12)).all())
    # differentiable in the mean, the std and the metric (the last is what carries the metric head's second path)
    x = (loc + 2.0 * torch.randn(3, 7, generator=gen, dtype=DT)).detach()
    args = (loc.clone().requires_grad_(), torch.full((7,), sigma, dtype=DT).requires_grad_(), metric.clone().requires_grad_())
    assert gradcheck(lambda mu, sd, m: MetricShapedNormal(mu, sd, m, 0.5).log_prob(x), args, eps=1e-6, atol=1e-6)
    big = metric_noise_scale_tril(torch.ones(7), (1e6 * basis @ torch.diag(eig / 300) @ basis.T).float())
    assert big.dtype == torch.float32 and bool(torch.isfinite(big).all())
    assert bool((torch.diagonal(big, dim1=-2, dim2=-1) > 0).all())
