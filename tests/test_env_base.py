"""The batched MuJoCo base env (envs/base.py), exercised through the trajectory task: TorchRL conformance,
controller state against MuJoCo, torque clipping, seeding, partial resets, safety events, divergence."""

from __future__ import annotations

import os
from functools import partial

os.environ.setdefault("RL_WARNINGS", "0")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs import ParallelEnv, SerialEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from envs import TrajFollowEnv  # noqa: E402
from envs.scene import PARKED_POSITION  # noqa: E402


def hold(td: TensorDict) -> TensorDict:
    """Gravity/Coriolis compensation (τ = bias): the arm stays where it is."""
    td["action"] = td["robot", "bias"].clone()
    return td


def float_leaves(td: TensorDict) -> list[torch.Tensor]:
    return [v for v in td.values(True, True) if v.is_floating_point()]


# ---- TorchRL conformance ------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 8])
def test_check_env_specs(n: int) -> None:
    env = TrajFollowEnv(n, seed=0)
    check_env_specs(env)
    td = env.reset()
    assert td["robot", "mass_matrix"].shape == (n, 7, 7) and td["robot", "mass_matrix"].dtype == torch.float32
    assert td["obstacles", "sphere_centers"].shape == (n, 2, 3)
    assert td["obstacles", "plane_normals"].shape == (n, 1, 3)
    assert td["safety", "collision"].dtype == torch.bool and td["safety", "collision_count"].dtype == torch.int64
    limits = torch.as_tensor(env.robot.torque_limits, dtype=torch.float32)
    assert torch.equal(env.action_spec.space.high[0], limits) and torch.equal(env.action_spec.space.low[0], -limits)


def test_check_env_specs_serial_and_parallel() -> None:
    # partial of a class is a module-level callable: picklable for ParallelEnv's spawned workers
    factory = partial(TrajFollowEnv, 2, seed=0)
    serial = SerialEnv(2, factory)
    try:
        check_env_specs(serial)
    finally:
        serial.close()
    parallel = ParallelEnv(2, factory, mp_start_method="spawn")
    try:
        check_env_specs(parallel)
        rollout = parallel.rollout(3)
        assert rollout["next", "robot", "mass_matrix"].shape == (2, 2, 3, 7, 7)
    finally:
        parallel.close()


def test_float64_outputs() -> None:
    env = TrajFollowEnv(2, seed=0, dtype=torch.float64)
    check_env_specs(env)
    assert all(v.dtype == torch.float64 for v in float_leaves(env.reset()))


# ---- controller state against MuJoCo -------------------------------------------------------------
def test_state_matches_mujoco() -> None:
    env = TrajFollowEnv(3, seed=1, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    td = env.reset()
    for _ in range(10):
        td["action"] = 5.0 * torch.randn(3, 7, generator=gen, dtype=torch.float64)
        td = env.step(td)["next"]
    model = env.model
    site = model.site(env.robot.ee_site).id
    for i in range(3):
        # an independent MjData with the same state, computed from scratch
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state = np.zeros(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, env.datas[i], state, spec)
        d = mujoco.MjData(model)
        mujoco.mj_setState(model, d, state, spec)
        mujoco.mj_forward(model, d)
        mass = np.zeros((7, 7))
        mujoco.mj_fullM(model, d, mass)
        np.testing.assert_allclose(td["robot", "mass_matrix"][i].numpy(), mass, rtol=0, atol=1e-12)
        np.testing.assert_allclose(td["robot", "bias"][i].numpy(), d.qfrc_bias, rtol=0, atol=1e-12)
        np.testing.assert_allclose(td["robot", "q"][i].numpy(), d.qpos, rtol=0, atol=0)
        np.testing.assert_allclose(td["robot", "qd"][i].numpy(), d.qvel, rtol=0, atol=0)
        np.testing.assert_allclose(td["robot", "ee_position"][i].numpy(), d.site_xpos[site], atol=1e-12)
        np.testing.assert_allclose(td["robot", "ee_rotation"][i].numpy(), d.site_xmat[site].reshape(3, 3), atol=1e-12)
    np.testing.assert_allclose(td["robot", "base_position"].numpy(), 0.0)
    np.testing.assert_allclose(td["robot", "base_rotation"].numpy(), np.broadcast_to(np.eye(3), (3, 3, 3)))


def test_base_pose_is_honoured() -> None:
    env = TrajFollowEnv(1, seed=0, base_pos=(0.1, -0.2, 0.3), base_quat=(0.0, 0.0, 0.0, 1.0))
    td = env.reset()
    np.testing.assert_allclose(td["robot", "base_position"][0].numpy(), [0.1, -0.2, 0.3], atol=1e-6)
    np.testing.assert_allclose(td["robot", "base_rotation"][0].numpy(), np.diag([-1.0, -1.0, 1.0]), atol=1e-6)
    # via points are drawn in the base frame: rotated by 180° about z, x < base x
    assert (td["observation"][0, 13:25].view(4, 3)[:, 0] < 0.1).all()


def test_torques_are_clipped_and_substeps() -> None:
    env = TrajFollowEnv(2, seed=0, substeps=3)
    td = env.reset()
    signs = torch.tensor([[1.0, -1, 1, -1, 1, -1, 1], [-1.0, 1, -1, 1, -1, 1, -1]])
    td["action"] = 1e6 * signs
    env.step(td)
    for i in range(2):
        expected = signs[i].numpy() * env.robot.torque_limits
        np.testing.assert_array_equal(env.datas[i].ctrl, expected)
        np.testing.assert_allclose(env.datas[i].qfrc_actuator, expected)
        assert env.datas[i].time == pytest.approx(3 * 0.002)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_action_raises(bad: float) -> None:
    env = TrajFollowEnv(2, seed=0)
    td = env.reset()
    td["action"] = torch.zeros(2, 7)
    td["action"][1, 3] = bad
    with pytest.raises(ValueError, match="'action'"):
        env.step(td)


# ---- seeding and resets ---------------------------------------------------------------------------
def _rollout(seed: int, ticks: int = 30) -> TensorDict:
    env = TrajFollowEnv(3, seed=seed, max_ticks=20, substeps=1)
    gen = torch.Generator().manual_seed(123)
    actions = 3.0 * torch.randn(ticks, 3, 7, generator=gen)
    step = iter(actions)

    def policy(td: TensorDict) -> TensorDict:
        td["action"] = next(step)
        return td

    # max_ticks=20 < ticks: the rollout crosses an auto-reset, which re-draws via points from the seeded streams
    return env.rollout(ticks, policy, break_when_any_done=False)


def test_same_seed_same_rollout_different_seed_different_scene() -> None:
    a, b, c = _rollout(7), _rollout(7), _rollout(8)
    assert (a == b).all()
    assert a["next", "truncated"][:, 19].all() and not torch.equal(a["observation"][:, 0, 13:25], a["observation"][:, 20, 13:25])
    assert not torch.equal(a["observation"][:, 0, 13:25], c["observation"][:, 0, 13:25])
    env = TrajFollowEnv(2, seed=0)
    assert env.set_seed(7) != 7  # torchrl convention: returns the next seed
    first = env.reset()["observation"][:, 13:25].clone()
    env.set_seed(7)
    assert torch.equal(env.reset()["observation"][:, 13:25], first)


def test_partial_reset_only_touches_flagged_envs() -> None:
    env = TrajFollowEnv(4, seed=3)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        td["action"] = 5.0 * torch.randn(4, 7, generator=gen)
        td = env.step(td)["next"]
    before = td.clone()
    qpos = [d.qpos.copy() for d in env.datas]
    flags = torch.tensor([[True], [False], [True], [False]])
    td["_reset"] = flags
    out = env.reset(td)
    home = np.asarray(env.robot.home)
    for i in range(4):
        if flags[i]:
            assert np.abs(out["robot", "q"][i].numpy() - home).max() <= env.reset_noise + 1e-6
            assert (out["robot", "qd"][i] == 0).all() and env.ticks[i] == 0
            assert not torch.equal(out["observation"][i, 13:25], before["observation"][i, 13:25])
        else:
            np.testing.assert_array_equal(env.datas[i].qpos, qpos[i])
            assert torch.equal(out["robot", "q"][i], before["robot", "q"][i]) and env.ticks[i] == 5
            assert torch.equal(out["observation"][i], before["observation"][i])
    assert not out["done"].any()


def test_partial_step_only_advances_flagged_envs() -> None:
    env = TrajFollowEnv(2, seed=0)
    td = hold(env.reset())
    td["_step"] = torch.tensor([[True], [False]])
    out = env.step(td)["next"]
    assert [d.time for d in env.datas] == [pytest.approx(0.002 * env.substeps), 0.0] and env.ticks.tolist() == [1, 0]
    assert out["reward"][1, 0] == 0 and not out["done"].any()


# ---- safety events ---------------------------------------------------------------------------------
def _sphere_on_hand(env: TrajFollowEnv, i: int, slot: int = 0) -> None:
    """A sphere centred on the end-effector site: it overlaps the hand capsule only."""
    centers = np.tile(np.asarray(PARKED_POSITION), (1, env.n_spheres, 1))
    mask = np.zeros((1, env.n_spheres))
    centers[0, slot] = env.arm.ee_position[i]
    mask[0, slot] = 1.0
    env.set_spheres([i], centers, mask)


def test_collision_flagged_penalised_terminates_and_survives_reset() -> None:
    env = TrajFollowEnv(2, seed=0, substeps=1)  # one 2 ms tick: the scene without the sphere barely moves
    td = env.reset()
    _sphere_on_hand(env, 0)
    td = env.current_state()
    assert td["obstacles", "sphere_mask"][0].tolist() == [1.0, 0.0]
    reference = TrajFollowEnv(2, seed=0, substeps=1)  # same scene without the sphere: reward without the penalty
    ref = reference.step(hold(reference.reset()))
    step, reset = env.step_and_maybe_reset(hold(td))
    nxt = step["next"]
    assert nxt["safety", "collision"][:, 0].tolist() == [True, False]
    assert nxt["safety", "collision_force"][0, 0] > 0 and nxt["safety", "collision_force"][1, 0] == 0
    assert nxt["safety", "max_collision_force"][0, 0] == nxt["safety", "collision_force"][0, 0]
    assert nxt["safety", "collision_count"][:, 0].tolist() == [1, 0]
    assert nxt["terminated"][:, 0].tolist() == [True, False] and nxt["done"][0, 0]
    # the penalty, up to the contact's own effect on the tick's tracking reward (~2e-3 for this scene)
    assert nxt["reward"][0, 0] == pytest.approx(ref["next", "reward"][0, 0].item() - 50.0, abs=1e-2)
    # the auto-reset cleared env 0's episode counters, env 1 continues
    assert reset["safety", "collision_count"][:, 0].tolist() == [0, 0] and not reset["done"].any()
    assert reset["obstacles", "sphere_mask"][0].tolist() == [0.0, 0.0]


def test_collision_counts_in_rollout_without_termination() -> None:
    env = TrajFollowEnv(1, seed=0, terminate_on_collision=False)
    env.reset()
    _sphere_on_hand(env, 0)
    rollout = env.rollout(4, hold, auto_reset=False, tensordict=env.current_state())[0]  # [T] of env 0
    safety = rollout["next", "safety"]
    assert safety["collision"].all() and not rollout["next", "terminated"].any()
    assert safety["collision_count"][:, 0].tolist() == [1, 1, 1, 1]  # one event: counted and penalised at its onset
    rewards = rollout["next", "reward"][:, 0]
    assert rewards[0] < -45 and (rewards[1:] > -1).all()
    assert (safety["max_collision_force"][1:, 0] >= safety["collision_force"][1:, 0]).all()


def test_allowed_contact_pairs_are_not_collisions() -> None:
    class HandMayTouchSphere0(TrajFollowEnv):
        def _allowed_contact_pairs(self) -> list[tuple[str, str]]:
            return [("hand_geom", "obstacle_0_geom")]

    env = HandMayTouchSphere0(1, seed=0)
    env.reset()
    _sphere_on_hand(env, 0, slot=0)
    assert not env.step(hold(env.current_state()))["next", "safety", "collision"].any()
    env.reset()
    _sphere_on_hand(env, 0, slot=1)
    assert env.step(hold(env.current_state()))["next", "safety", "collision"].all()


def test_unpowered_arm_hits_the_floor() -> None:
    env = TrajFollowEnv(1, seed=0)
    rollout = env.rollout(300, lambda td: td.set("action", torch.zeros(1, 7)))
    last = rollout[0, -1]["next"]
    assert last["safety", "collision"].all() and last["terminated"].all() and last["safety", "collision_force"][0] > 0
    d = env.datas[0]
    names = {env.model.geom(int(g)).name for g in np.r_[d.contact.geom1, d.contact.geom2]}
    assert "floor" in names
    assert rollout.shape[-1] < 300


@pytest.mark.parametrize(("margin", "offset", "expected"), [(0.1, 0.05, True), (0.1, 0.15, False), (0.02, 0.05, False)])
def test_joint_limit_event(margin: float, offset: float, expected: bool) -> None:
    env = TrajFollowEnv(2, seed=0, joint_limit_margin=margin)
    env.reset()
    # joints 6 and 4 (limited; joint 2 cannot reach its limits without putting the arm in the floor)
    env.datas[0].qpos[5] = env.robot.joint_lower[5] + offset
    env.datas[1].qpos[3] = env.robot.joint_upper[3] - offset
    env.refresh()
    td = env.step(hold(env.current_state()))["next"]
    assert td["safety", "joint_limit"][:, 0].tolist() == [expected, expected]
    assert td["terminated"][:, 0].tolist() == [expected, expected]
    assert td["safety", "joint_limit_count"][:, 0].tolist() == [int(expected)] * 2
    if expected:
        assert (td["reward"][:, 0] < -50 + 30.0 / env.ticks_per_agent_step).all()  # penalty + at most the dense term


@pytest.mark.parametrize("corrupt", ["qvel", "qpos"])
def test_divergence_resets_and_flags(corrupt: str) -> None:
    env = TrajFollowEnv(2, seed=0)
    td = env.reset()
    if corrupt == "qvel":
        env.datas[1].qvel[:] = 1e10
    else:
        env.datas[1].qpos[2] = np.nan
    td = env.step(hold(td))["next"]
    assert td["safety", "diverged"][:, 0].tolist() == [False, True]
    assert td["terminated"][:, 0].tolist() == [False, True] and td["reward"][1, 0] == 0
    assert all(torch.isfinite(v).all() for v in float_leaves(td))
    assert (td["robot", "qd"][1] == 0).all() and env.ticks[1] == 0  # env 1 is a fresh episode
    assert np.isfinite(env.datas[1].qpos).all() and env.datas[1].warning.number.sum() == 0
    td = env.step(hold(td))["next"]
    assert not td["safety", "diverged"].any() and not td["done"].any()


def test_outputs_feed_the_rmp_vices_tree() -> None:
    """The obstacle and base leaves are the tree's context keys: one closed-loop tick τ = M q̈ + bias."""
    from rmp_torch import build_rmp_vices_tree

    env = TrajFollowEnv(2, seed=0, eval_obstacles=True)
    tree = build_rmp_vices_tree(env.robot)
    td = env.reset()
    robot = td["robot"]
    context = {**td["obstacles"].to_dict(), "base_position": robot["base_position"], "base_rotation": robot["base_rotation"]}
    context.update(
        goal_position=robot["ee_position"] + torch.tensor([0.0, 0.0, 0.05]),
        goal_rotation=robot["ee_rotation"],
        stiffness_position=torch.full((2, 3), 150.0),
        stiffness_rotation=torch.full((2, 3), 150.0),
    )
    spec, optional = tree.context_spec()
    assert set(spec) - optional <= set(context)
    qdd = tree(robot["q"], robot["qd"], context).qdd
    td["action"] = (robot["mass_matrix"] @ qdd[..., None])[..., 0] + robot["bias"]
    nxt = env.step(td)["next"]
    assert torch.isfinite(qdd).all() and not nxt["done"].any()
