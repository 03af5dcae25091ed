"""The controller transforms and the agent-rate hold loop (rmp_torch.transforms), after torchrl's
transform test template: single / serial / parallel envs, the inverse with no env, inside
``Compose``, ``check_env_specs`` on the composed env, and a replay buffer that must keep actions.

Oracles: a numpy VICES written here from MuJoCo's own Jacobians and dynamics, a hand-written
per-tick loop over the base env, the tree called directly, and MuJoCo's forward kinematics.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs
from tree_torques import tree_torques

from envs.door_env import DoorEnv
from envs.traj_follow import TrajFollowEnv
from rmp_torch.controllers import NULL_STIFFNESS
from rmp_torch.leaves import orientation_error
from rmp_torch.transforms import (
    CLIPPED_KEY,
    GOAL_KEYS,
    AgentRateTransform,
    RMPVICESTransform,
    VICESTransform,
    controlled_env,
)

KINDS = {"vices": VICESTransform, "rmp_vices": RMPVICESTransform}


def make_base(num_envs: int = 2, seed: int = 0, **kwargs) -> TrajFollowEnv:
    return TrajFollowEnv(num_envs=num_envs, seed=seed, dtype=torch.float64, **kwargs)


def make_controlled(kind: str, num_envs: int = 2, ticks: int = 5, seed: int = 0) -> TransformedEnv:
    """Module level so ParallelEnv workers can build it (spawn)."""
    return controlled_env(make_base(num_envs, seed), kind, ticks=ticks)


# ---------------------------------------------------------------------------------------------
# an independent VICES in numpy (MuJoCo Jacobians), for the inverse on a hand-built tensordict
# ---------------------------------------------------------------------------------------------
def numpy_vices(model: mujoco.MjModel, q: np.ndarray, qd: np.ndarray, goal_pos, goal_rot, kp, kr, posture, site: str) -> np.ndarray:
    """robosuite-style VICES with numpy pinv (absolute cut-off 2.5e-4) and MuJoCo's jacSite / fullM."""
    n = len(q)
    data = mujoco.MjData(model)
    data.qpos[:n], data.qvel[:n] = q, qd
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    mass = mass[:n, :n]
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    sid = model.site(site).id
    mujoco.mj_jacSite(model, data, jp, jr, sid)
    jp, jr = jp[:, :n], jr[:, :n]
    pos, rot = data.site_xpos[sid], data.site_xmat[sid].reshape(3, 3)
    v, w = jp @ qd, jr @ qd
    # orientation error: 0.5 Σ r_i × r_g,i (robosuite's orientation_error)
    err = 0.5 * sum(np.cross(rot[:, i], goal_rot[:, i]) for i in range(3))
    force = kp * (goal_pos - pos) - 2 * np.sqrt(kp) * v
    moment = kr * err - 2 * np.sqrt(kr) * w
    jac = np.vstack([jp, jr])
    minv = np.linalg.inv(mass)
    a = jac @ minv @ jac.T

    def pinv(m):
        return np.linalg.pinv(m, rcond=0.0) if np.linalg.eigvalsh(m).min() > 2.5e-4 else np.linalg.pinv(m, hermitian=True)

    lam, lam_p, lam_r = pinv(a), pinv(a[:3, :3]), pinv(a[3:, 3:])
    task = jp.T @ lam_p @ force + jr.T @ lam_r @ moment
    nullspace = np.eye(n) - minv @ jac.T @ lam @ jac
    k = NULL_STIFFNESS
    null = nullspace.T @ mass @ (k * (posture - q) - 2 * np.sqrt(k) * qd)
    return task + null + data.qfrc_bias[:n]


def test_vices_inverse_on_hand_built_tensordict_matches_numpy_vices() -> None:
    env = make_base(3, seed=4, reset_noise=0.3)
    for d in env.datas:
        d.qvel[:7] = np.random.default_rng(1).normal(0, 0.3, 7)
    env.refresh()
    state = env.current_state()
    action = torch.tensor(np.random.default_rng(2).uniform(-1, 1, (3, 12)))
    td = state.clone().set("action", action)
    t = VICESTransform(env.robot)  # no env, no container
    out = t.inv(td)
    assert out.get("action").shape == (3, 7)
    assert torch.equal(td.get("action"), action), "the inverse must not write into its input"
    lo, hi = 10.0, 300.0
    for i in range(3):
        q, qd = state["robot", "q"][i].numpy(), state["robot", "qd"][i].numpy()
        a = action[i].numpy()
        kp, kr = lo + (a[6:9] + 1) / 2 * (hi - lo), lo + (a[9:12] + 1) / 2 * (hi - lo)
        rot = state["robot", "ee_rotation"][i].numpy()
        goal_pos = state["robot", "ee_position"][i].numpy() + 0.05 * a[:3]
        aa = 0.2 * a[3:6]
        angle = np.linalg.norm(aa)
        k = np.array([[0, -aa[2], aa[1]], [aa[2], 0, -aa[0]], [-aa[1], aa[0], 0]]) / angle
        goal_rot = (np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k) @ rot
        expected = numpy_vices(env.robot.model, q, qd, goal_pos, goal_rot, kp, kr, np.asarray(env.robot.home), env.robot.ee_site)
        expected = np.clip(expected, -env.robot.torque_limits, env.robot.torque_limits)
        np.testing.assert_allclose(out.get("action")[i].numpy(), expected, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(out.get(GOAL_KEYS[0])[i].numpy(), goal_pos, atol=1e-12)
        np.testing.assert_allclose(out.get(GOAL_KEYS[1])[i].numpy(), goal_rot, atol=1e-12)


def test_rmp_inverse_matches_the_tree_called_directly() -> None:
    env = make_base(3, seed=5, reset_noise=0.2)
    state = env.current_state()
    action = torch.tensor(np.random.default_rng(3).uniform(-0.5, 0.5, (3, 12)))
    t = RMPVICESTransform(env.robot)
    out = t.inv(state.clone().set("action", action))
    torque = tree_torques(t, out, state)
    limits = torch.as_tensor(env.robot.torque_limits)
    torch.testing.assert_close(out.get("action"), torque.clamp(-limits, limits))
    fraction = (torque.abs() > limits).double().mean(-1, keepdim=True)
    torch.testing.assert_close(out.get(CLIPPED_KEY), fraction)


def test_rmp_inverse_reads_the_hand_contact_planes_when_the_env_has_them() -> None:
    """``hand_geoms``: the transform passes ``("obstacles", "plane_hand_contact")`` to the tree; without it, the paper's tree."""
    env = DoorEnv(2, seed=5, dtype=torch.float64)
    state = env.current_state()
    # moving: the plane dampers (paper eq. 6) act only on a velocity towards the plane
    state["robot", "qd"] = torch.tensor(np.random.default_rng(5).normal(0.0, 0.5, (2, 7)))
    action = torch.tensor(np.random.default_rng(4).uniform(-0.5, 0.5, (2, 12)))
    hand = RMPVICESTransform(env.robot, tree_options={"hand_geoms": ["hand_geom"]})
    paper = RMPVICESTransform(env.robot)
    inverted = hand.inv(state.clone().set("action", action))
    out = inverted.get("action")
    assert state["obstacles", "plane_hand_contact"].tolist() == [[0.0, 1.0]] * 2
    limits = torch.as_tensor(env.robot.torque_limits)
    torch.testing.assert_close(out, tree_torques(hand, inverted, state).clamp(-limits, limits))
    paper_out = paper.inv(state.clone().set("action", action)).get("action")
    assert (out - paper_out).abs().max() > 1e-6  # the flag acts
    # a user env without the key: the hand is guarded like the arm (the tree's optional context)
    bare = state.clone()
    del bare["obstacles", "plane_hand_contact"]
    torch.testing.assert_close(hand.inv(bare.set("action", action)).get("action"), paper_out)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_inverse_gradcheck_float64(kind: str) -> None:
    env = make_base(2, seed=6, reset_noise=0.2)
    state = env.current_state()
    t = KINDS[kind](env.robot)

    def torques(action: torch.Tensor) -> torch.Tensor:
        return t.inv(state.clone().set("action", action)).get("action")

    action = torch.tensor(np.random.default_rng(4).uniform(-0.6, 0.6, (2, 12)), requires_grad=True)
    limits = torch.as_tensor(env.robot.torque_limits)
    assert bool((torques(action).abs() < limits).all()), "pick a state where no torque is clipped"
    assert torch.autograd.gradcheck(torques, (action,), eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_bad_actions(kind: str) -> None:
    env = make_base(2)
    state = env.current_state()
    t = KINDS[kind](env.robot)
    bad = torch.zeros(2, 12, dtype=torch.float64)
    bad[0, 3] = float("nan")
    with pytest.raises(ValueError, match="action"):
        t.inv(state.clone().set("action", bad))
    with pytest.raises(ValueError, match="action"):
        t.inv(state.clone().set("action", torch.zeros(2, 7, dtype=torch.float64)))
    with pytest.raises(KeyError, match="mass_matrix"):
        t.inv(state.clone().set("action", torch.zeros(2, 12, dtype=torch.float64)).exclude(("robot", "mass_matrix")))
    # out-of-range actions saturate: 5 acts as 1
    big = torch.full((2, 12), 5.0, dtype=torch.float64)
    one = torch.ones(2, 12, dtype=torch.float64)
    torch.testing.assert_close(t.inv(state.clone().set("action", big)).get("action"), t.inv(state.clone().set("action", one)).get("action"))


# ---------------------------------------------------------------------------------------------
# specs: single, serial, parallel
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("num_envs", [1, 8])
def test_check_env_specs_single(kind: str, num_envs: int) -> None:
    env = make_controlled(kind, num_envs, ticks=3)
    check_env_specs(env)
    spec = env.action_spec
    assert spec.shape == (num_envs, 12)
    assert torch.equal(spec.space.low, -torch.ones(num_envs, 12, dtype=spec.dtype))
    assert torch.equal(spec.space.high, torch.ones(num_envs, 12, dtype=spec.dtype))


def test_check_env_specs_serial_and_inside_compose() -> None:
    serial = TransformedEnv(SerialEnv(2, functools.partial(make_base, 2)), Compose(RMPVICESTransform(), AgentRateTransform(3)))
    check_env_specs(serial)
    assert serial.action_spec.shape == (2, 2, 12)
    rollout = serial.rollout(4)
    assert rollout["next", "reward"].shape == (2, 2, 4, 1)


def test_parallel_env_in_workers_and_around() -> None:
    inside = ParallelEnv(2, functools.partial(make_controlled, "rmp_vices", 2, 3))
    around = TransformedEnv(ParallelEnv(2, functools.partial(make_base, 2)), Compose(VICESTransform(), AgentRateTransform(3)))
    try:
        for env in (inside, around):
            check_env_specs(env)
            env.set_seed(0)
            rollout = env.rollout(3)
            assert rollout["next", "robot", "q"].shape == (2, 2, 3, 7)  # [workers, envs, time, 7]
            assert torch.isfinite(rollout["next", "reward"]).all()
            # the agent's action is stored, not the torque
            assert rollout["action"].shape == (2, 2, 3, 12)
    finally:
        inside.close(raise_if_closed=False)
        around.close(raise_if_closed=False)


def test_replay_buffer_keeps_agent_actions() -> None:
    env = make_controlled("rmp_vices", 2, ticks=2)
    data = env.rollout(3)
    stored = data.get("action").clone()
    rb = ReplayBuffer(storage=LazyTensorStorage(16))
    rb.append_transform(RMPVICESTransform(env.base_env.robot))
    with pytest.warns(UserWarning, match="replay buffer"):
        rb.extend(data.reshape(-1))
    sample = rb[:]
    assert sample.get("action").shape[-1] == 12
    torch.testing.assert_close(sample.get("action"), stored.reshape(-1, 12))


# ---------------------------------------------------------------------------------------------
# the agent-rate loop
# ---------------------------------------------------------------------------------------------
class RecordingTraj(TrajFollowEnv):
    """Records, at every tick, the input tensordict the env received and its state before the tick."""

    def _step(self, tensordict):
        self.record.append((tensordict.clone(), self.arm.q.copy(), self.arm.qd.copy()))
        return super()._step(tensordict)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_each_tick_uses_the_state_after_the_previous_tick_and_the_held_goal(kind: str) -> None:
    ticks = 4
    base = RecordingTraj(num_envs=2, seed=3, dtype=torch.float64)
    base.record = []
    env = TransformedEnv(base, Compose(KINDS[kind](base.robot), AgentRateTransform(ticks)))
    td = env.reset()
    action = torch.tensor(np.random.default_rng(0).uniform(-1, 1, (2, 12)))
    td.set("action", action)
    env.step(td)
    assert len(base.record) == ticks
    controller = KINDS[kind](base.robot)
    first_goal = base.record[0][0].get(GOAL_KEYS[0])
    torch.testing.assert_close(first_goal, td["robot", "ee_position"] + 0.05 * action[:, :3])
    for tick_in, q_before, qd_before in base.record:
        np.testing.assert_array_equal(tick_in["robot", "q"].numpy(), q_before)
        np.testing.assert_array_equal(tick_in["robot", "qd"].numpy(), qd_before)
        for key in GOAL_KEYS:
            torch.testing.assert_close(tick_in.get(key), base.record[0][0].get(key))
        recomputed = controller.inv(tick_in.exclude("action"))
        torch.testing.assert_close(tick_in.get("action"), recomputed.get("action"))
    # the states differ from tick to tick, so the torques did too
    assert not torch.allclose(base.record[0][0].get("action"), base.record[-1][0].get("action"))


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_agent_step_equals_a_hand_written_tick_loop(kind: str) -> None:
    ticks, steps = 5, 3
    env = controlled_env(make_base(2, seed=8), kind, ticks=ticks)
    manual_env = make_base(2, seed=8)
    controller = KINDS[kind](manual_env.robot)
    rng = np.random.default_rng(5)
    actions = [torch.tensor(rng.uniform(-1, 1, (2, 12))) for _ in range(steps)]
    rollout_td = env.reset()
    manual_td = manual_env.reset()
    for action in actions:
        rollout_td = env.step(rollout_td.set("action", action))
        reward = torch.zeros(2, 1, dtype=torch.float64)
        held = controller.inv(manual_td.clone().set("action", action))
        goal = held.select(*GOAL_KEYS)
        for tick in range(ticks):
            cmd = held if tick == 0 else controller.inv(manual_td.clone().update(goal))
            out = manual_env.step(manual_td.clone().set("action", cmd.get("action")))
            reward += out["next", "reward"]
            manual_td = out["next"]
        torch.testing.assert_close(rollout_td["next", "reward"], reward)
        torch.testing.assert_close(rollout_td["next", "robot", "q"], manual_td["robot", "q"])
        rollout_td = rollout_td["next"]


def test_agent_step_stops_at_done() -> None:
    env = controlled_env(make_base(2, seed=1, max_ticks=7), "vices", ticks=5)
    td = env.reset()
    td = env.step(td.set("action", torch.zeros(2, 12, dtype=torch.float64)))
    assert not td["next", "done"].any()
    td = env.step(td["next"].set("action", torch.zeros(2, 12, dtype=torch.float64)))
    assert td["next", "truncated"].all() and td["next", "done"].all()
    assert list(env.base_env.ticks) == [7, 7], "the env must stop at the tick that ended the episode"


def test_caller_partial_step_is_respected_on_every_tick() -> None:
    env = controlled_env(make_base(3, seed=2), "rmp_vices", ticks=4)
    td = env.reset()
    q0 = td["robot", "q"].clone()
    td.set("action", torch.zeros(3, 12, dtype=torch.float64)).set("_step", torch.tensor([True, False, True]))
    out = env.step(td)
    assert list(env.base_env.ticks) == [4, 0, 4]
    torch.testing.assert_close(out["next", "robot", "q"][1], q0[1])
    assert out["next", "reward"][1].item() == 0.0


def test_collision_during_an_agent_step_is_an_event_of_that_step() -> None:
    """A sphere just ahead of the hand: the commanded move hits it mid-step; the step reports the
    collision, terminates, and the env stopped at the colliding tick."""
    base = make_base(1, seed=0, base_pos=(0.0, 0.0, 0.4))  # raised: the hand's path stays clear of the floor
    ee = base.arm.ee_position[0].copy()
    base.set_spheres([0], np.array([[ee + np.array([0.09, 0.0, 0.0]), [5.0, 5.0, -5.0]]]), np.array([[1.0, 0.0]]))
    assert base.current_state()["safety", "collision_count"].item() == 0
    env = TransformedEnv(base, Compose(VICESTransform(base.robot), AgentRateTransform(25)))
    td = base.current_state()
    action = torch.zeros(1, 12, dtype=torch.float64)
    action[0, 0] = 1.0  # 5 cm along +x, into the sphere
    action[0, 6:9] = 1.0
    out = env.step(td.set("action", action))
    assert out["next", "safety", "collision"].item()
    assert out["next", "safety", "collision_count"].item() == 1
    assert out["next", "terminated"].item()
    assert 1 < base.ticks[0] < 25, f"stopped at tick {base.ticks[0]}"
    assert out["next", "reward"].item() < -40


# ---------------------------------------------------------------------------------------------
# convergence to a static goal pose
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_converges_to_a_static_goal_pose(kind: str) -> None:
    """From random starts (±0.3 rad around home, 4 envs), a reachable goal pose (MuJoCo FK of another
    random posture) is reached within 3 s at stiffness 150: position error < 1 cm, orientation < 0.05 rad.

    The base is raised 0.4 m: at the home posture the hand is 11 cm above the floor, and RMP-VICES's
    floor damper (by design) slows every approach to it, so goals next to the floor converge slower
    than 3 s; this test is about free-space convergence (the safety benchmark covers obstacles)."""
    n = 4
    env = make_base(n, seed=11, reset_noise=0.3, terminate_on_collision=False, terminate_on_joint_limit=False, base_pos=(0.0, 0.0, 0.4))
    robot = env.robot
    rng = np.random.default_rng(12)
    data = mujoco.MjData(env.model)  # the env's scene: the goals include the raised base
    site = env.model.site(robot.ee_site).id
    goals_p, goals_r = [], []
    for _ in range(n):
        data.qpos[:7] = np.asarray(robot.home) + rng.uniform(-0.3, 0.3, 7)
        mujoco.mj_kinematics(env.model, data)
        goals_p.append(data.site_xpos[site].copy())
        goals_r.append(data.site_xmat[site].reshape(3, 3).copy())
    goal = TensorDict(
        {
            GOAL_KEYS[0]: torch.tensor(np.array(goals_p)),
            GOAL_KEYS[1]: torch.tensor(np.array(goals_r)),
            GOAL_KEYS[2]: torch.full((n, 3), 150.0, dtype=torch.float64),
            GOAL_KEYS[3]: torch.full((n, 3), 150.0, dtype=torch.float64),
        },
        [n],
    )
    controller = KINDS[kind](robot)
    td = env.current_state()
    for _ in range(1500):  # 3 s at 2 ms
        cmd = controller.inv(td.clone().update(goal))
        td = env.step(td.set("action", cmd.get("action")))["next"]
    pos_err = (td["robot", "ee_position"] - goal.get(GOAL_KEYS[0])).norm(dim=-1)
    ori_err = orientation_error(td["robot", "ee_rotation"], goal.get(GOAL_KEYS[1])).norm(dim=-1)
    assert float(pos_err.max()) < 0.01, pos_err
    assert float(ori_err.max()) < 0.05, ori_err
    assert td["safety", "collision_count"].sum() == 0


class ScriptedContacts(TrajFollowEnv):
    """Each tick's output carries a scripted contact force and geom pair (the physics is the real env's; only these
    safety entries are overwritten, to give the agent-rate loop a known sequence)."""

    forces = (3.0, 9.0, 5.0, 0.0)

    def _step(self, tensordict):
        out = super()._step(tensordict)
        tick = self.tick_count
        self.tick_count += 1
        out.set(("safety", "collision_force"), torch.full_like(out["safety", "collision_force"], self.forces[tick]))
        out.set(("safety", "collision_geoms"), torch.full_like(out["safety", "collision_geoms"], 10 + tick))
        out.set(("safety", "collision_kind"), torch.full_like(out["safety", "collision_kind"], tick % 4))
        return out


def test_an_agent_step_reports_the_pair_of_its_hardest_contact() -> None:
    """Over an agent step the force is max-ed and the pair and kind come from the tick where it peaked (tick 1 of
    3, 9, 5, 0 N), not from the last tick."""
    base = ScriptedContacts(num_envs=2, seed=0)
    base.tick_count = 0
    env = TransformedEnv(base, Compose(VICESTransform(base.robot), AgentRateTransform(4)))
    td = env.reset()
    out = env.step(td.set("action", torch.zeros(2, 12)))["next"]
    assert base.tick_count == 4
    torch.testing.assert_close(out["safety", "collision_force"], torch.full((2, 1), 9.0))
    assert out["safety", "collision_geoms"].tolist() == [[11, 11], [11, 11]]
    assert out["safety", "collision_kind"].tolist() == [[1], [1]]


# ---------------------------------------------------------------------------------------------
# the held orientation goal (hold_rotation_goal)
# ---------------------------------------------------------------------------------------------
def _rotation_angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``[*B]`` the angle (rad) of the rotation between rotation matrices ``a`` and ``b`` ``[*B, 3, 3]``."""
    trace = (a.transpose(-1, -2) @ b).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.arccos(((trace - 1.0) / 2.0).clamp(-1.0, 1.0))


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_held_rotation_goal_composes_the_actions_from_the_reset_orientation(kind: str) -> None:
    """``hold_rotation_goal``: at reset the held goal is the hand's orientation; each agent step's goal is
    ``Exp(Δr) · held`` (the product of the rotation actions from the reset orientation, where the hand keeps within
    ``max_rotation_lag``); the specs hold the entry."""
    from rmp_torch.controllers import ROTATION_SCALE
    from rmp_torch.transforms import HELD_ROTATION_KEY
    from rmp_torch.vec import axis_angle_to_matrix

    env = controlled_env(make_base(2), kind, ticks=3, hold_rotation_goal=True)
    check_env_specs(env)
    td = env.reset()
    torch.testing.assert_close(td[HELD_ROTATION_KEY], td["robot", "ee_rotation"], rtol=0, atol=0)
    expected = td["robot", "ee_rotation"].clone()
    gen = torch.Generator().manual_seed(4)
    for _ in range(4):
        action = torch.zeros(2, 12, dtype=torch.float64)
        action[:, 3:6] = 0.3 * torch.rand(2, 3, generator=gen, dtype=torch.float64) - 0.15
        td["action"] = action
        td = env.step(td)["next"]
        expected = axis_angle_to_matrix(ROTATION_SCALE * action[:, 3:6]) @ expected
        assert (_rotation_angle(expected, td["robot", "ee_rotation"]) < 0.5).all()  # within the lag: composed exactly
        torch.testing.assert_close(td[HELD_ROTATION_KEY], expected, rtol=0, atol=1e-12)
    # the VICES default re-anchors: the goal is Exp(Δr) · the reached orientation, and no entry is carried
    plain = controlled_env(make_base(2), kind, ticks=3)
    assert HELD_ROTATION_KEY not in plain.reset().keys(True, True)


def test_held_rotation_goal_is_brought_within_the_lag() -> None:
    """A held goal 1.2 rad from the hand is brought to ``max_rotation_lag`` (0.5 rad) of it before the action applies:
    with no rotation action the next goal lies 0.5 rad from the hand's orientation at the step's start, on the way to the
    old goal (the angles add up)."""
    from rmp_torch.transforms import HELD_ROTATION_KEY
    from rmp_torch.vec import axis_angle_to_matrix

    env = controlled_env(make_base(1), "rmp_vices", ticks=1, hold_rotation_goal=True)
    td = env.reset()
    reached = td["robot", "ee_rotation"].clone()
    far = axis_angle_to_matrix(torch.tensor([[0.0, 1.2, 0.0]], dtype=torch.float64)) @ reached
    td[HELD_ROTATION_KEY] = far
    td["action"] = torch.zeros(1, 12, dtype=torch.float64)
    goal = env.step(td)["next"][HELD_ROTATION_KEY]
    torch.testing.assert_close(_rotation_angle(goal, reached), torch.tensor([0.5], dtype=torch.float64), rtol=0, atol=1e-9)
    torch.testing.assert_close(_rotation_angle(goal, far), torch.tensor([0.7], dtype=torch.float64), rtol=0, atol=1e-9)
    for bad in ({"hold_rotation_goal": "yes"}, {"max_rotation_lag": 0.0}, {"max_rotation_lag": 4.0}, {"uncouple_pos_ori": "yes"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            RMPVICESTransform(**bad)


def test_held_rotation_goal_of_envs_not_reset_is_kept() -> None:
    """A partial reset (``"_reset"`` mask) sets the reset env's held goal to its hand's orientation and keeps the other's."""
    from rmp_torch.transforms import HELD_ROTATION_KEY

    env = controlled_env(make_base(2), "vices", ticks=2, hold_rotation_goal=True)
    td = env.reset()
    td["action"] = torch.zeros(2, 12, dtype=torch.float64)
    td["action"][:, 3] = 0.8  # a rotation about x: both goals leave the reset orientation
    td = env.step(td)["next"]
    before = td[HELD_ROTATION_KEY].clone()
    td["_reset"] = torch.tensor([[True], [False]])
    after = env.reset(td)
    torch.testing.assert_close(after[HELD_ROTATION_KEY][1], before[1], rtol=0, atol=0)
    torch.testing.assert_close(after[HELD_ROTATION_KEY][0], after["robot", "ee_rotation"][0], rtol=0, atol=0)
    assert _rotation_angle(before[0], after[HELD_ROTATION_KEY][0]) > 0.1
