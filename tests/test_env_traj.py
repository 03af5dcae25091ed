"""The trajectory-following task (envs/traj_follow.py): observation layout, reward against hand
calculations, scene randomisation constraints, reachability and solvability by a scripted controller."""

from __future__ import annotations

import math
import os

os.environ.setdefault("RL_WARNINGS", "0")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from envs import TrajFollowEnv  # noqa: E402
from envs.traj_follow import VIA_HIGH, VIA_LOW  # noqa: E402


def hold(td: TensorDict) -> TensorDict:
    """Gravity/Coriolis compensation (τ = bias): the arm stays (almost exactly) where it is."""
    td["action"] = td["robot", "bias"].clone()
    return td


def dense(d: float, ticks_per_agent_step: int = 25) -> float:
    """VICES's per-agent-step dense term 30 (1 − tanh 5d), spread over the agent step's ticks."""
    return 30.0 * (1.0 - math.tanh(5.0 * d)) / ticks_per_agent_step


def test_observation_layout() -> None:
    env = TrajFollowEnv(2, seed=0, dtype=torch.float64)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        td["action"] = td["robot", "bias"] + 3.0 * torch.randn(2, 7, generator=gen, dtype=torch.float64)
        td = env.step(td)["next"]
    obs = td["observation"]
    assert obs.shape == (2, 29)
    site = env.model.site(env.robot.ee_site).id
    for i in range(2):
        d = env.datas[i]
        np.testing.assert_allclose(obs[i, 0:3].numpy(), d.site_xpos[site], atol=1e-12)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[site])
        assert abs(abs(np.dot(quat, obs[i, 3:7].numpy())) - 1.0) < 1e-9  # same rotation (q and −q)
        velocity = np.zeros(6)  # [angular, linear], world frame
        mujoco.mj_objectVelocity(env.model, d, mujoco.mjtObj.mjOBJ_SITE, site, velocity, 0)
        np.testing.assert_allclose(obs[i, 7:10].numpy(), velocity[3:], atol=1e-9)
        np.testing.assert_allclose(obs[i, 10:13].numpy(), velocity[:3], atol=1e-9)
    np.testing.assert_allclose(obs[:, 13:25].numpy(), env.via_points.reshape(2, 12))
    np.testing.assert_array_equal(obs[:, 25:29].numpy(), 0.0)
    np.testing.assert_allclose(td["obstacles", "plane_normals"].numpy(), [[[0.0, 0.0, 1.0]]] * 2)
    assert td["obstacles", "plane_mask"].tolist() == [[1.0], [1.0]]


def _scene(env: TrajFollowEnv, first_offset: np.ndarray, current: int = 0) -> np.ndarray:
    """Via points around the current EE position; the current one at ``EE + first_offset``."""
    ee = env.arm.ee_position.copy()
    points = ee[:, None, :] + np.array([[0.0, 0.3, 0.0], [0.0, -0.3, 0.0], [0.0, 0.3, 0.2], [0.0, -0.3, 0.2]])[None]
    points[:, current] = ee + first_offset
    env.set_via_points(np.arange(env.num_envs), points, current=current)
    return points


@pytest.mark.parametrize("ticks_per_agent_step", [25, 1])
def test_dense_reward_per_tick(ticks_per_agent_step: int) -> None:
    env = TrajFollowEnv(2, seed=0, dtype=torch.float64, ticks_per_agent_step=ticks_per_agent_step)
    env.reset()
    points = _scene(env, np.array([0.2, 0.0, 0.0]))
    td = env.step(hold(env.current_state()))["next"]
    for i in range(2):
        d = np.linalg.norm(td["robot", "ee_position"][i].numpy() - points[i, 0])
        assert td["reward"][i, 0].item() == pytest.approx(dense(d, ticks_per_agent_step), rel=1e-12)
    assert not td["done"].any()


def test_reaching_a_via_point_pays_100_and_advances() -> None:
    env = TrajFollowEnv(1, seed=0, dtype=torch.float64)
    env.reset()
    points = _scene(env, np.array([0.0, 0.0, 0.01]))
    td = env.step(hold(env.current_state()))["next"]
    assert td["reward"][0, 0].item() == 100.0
    assert td["observation"][0, 25:29].tolist() == [1.0, 0.0, 0.0, 0.0] and env.current[0] == 1
    td = env.step(hold(td))["next"]  # next tick: dense term towards via point 1
    d = np.linalg.norm(td["robot", "ee_position"][0].numpy() - points[0, 1])
    assert td["reward"][0, 0].item() == pytest.approx(dense(d, env.ticks_per_agent_step), rel=1e-12)


def test_completion_bonus_and_termination() -> None:
    env = TrajFollowEnv(1, seed=0, max_ticks=1000, dtype=torch.float64)
    env.reset()
    _scene(env, np.array([0.0, 0.01, 0.0]), current=3)
    td = env.step(hold(env.current_state()))["next"]
    # 25 per agent step left after this tick: floor((1000 − 1) / T)
    assert td["reward"][0, 0].item() == 100.0 + 25.0 * ((1000 - 1) // env.ticks_per_agent_step)
    assert td["terminated"].all() and td["done"].all() and not td["truncated"].any()
    assert td["observation"][0, 25:29].tolist() == [1.0] * 4


@pytest.mark.parametrize("current", [0, 2])
def test_progress_reward_counts_the_visited_via_points(current: int) -> None:
    """With the task option, the dense term is (v + 1 − tanh 5d)/4 of VICES's scale, v visited: computed by hand."""
    env = TrajFollowEnv(1, seed=0, dtype=torch.float64, progress_reward=True)
    env.reset()
    points = _scene(env, np.array([0.2, 0.0, 0.0]), current=current)
    td = env.step(hold(env.current_state()))["next"]
    d = np.linalg.norm(td["robot", "ee_position"][0].numpy() - points[0, current])
    by_hand = 30.0 * (current + 1.0 - math.tanh(5.0 * d)) / (4 * env.ticks_per_agent_step)
    assert td["reward"][0, 0].item() == pytest.approx(by_hand, rel=1e-12)


def test_progress_reward_makes_reaching_and_finishing_pay() -> None:
    """Reaching a via point never lowers the dense term, and the completion bonus per agent step left (30) is at
    least the dense term's largest value, so finishing beats hovering anywhere."""
    env = TrajFollowEnv(1, seed=0, dtype=torch.float64, progress_reward=True, max_ticks=1000)
    assert env.completion_bonus == 30.0
    env.reset()
    _scene(env, np.array([0.0, 0.0, 0.049]))  # just inside the reach radius of via point 0
    before = 30.0 * (1.0 - math.tanh(5.0 * 0.0501)) / (4 * env.ticks_per_agent_step)  # just outside it
    assert env.step(hold(env.current_state()))["next", "reward"][0, 0].item() == 100.0
    after = env.step(hold(env.current_state()))["next", "reward"][0, 0].item()  # towards via point 1, 0.3 m away
    assert after > before
    assert 30.0 * (3 + 1 - 0.0) / 4 <= env.completion_bonus
    with pytest.raises(ValueError, match="'progress_reward'"):
        TrajFollowEnv(1, progress_reward="yes")


@pytest.mark.parametrize("current", [0, 2])
def test_target_offset_is_the_current_via_point_minus_the_end_effector(current: int) -> None:
    """The option's 3 extra entries follow the current via point, through a reach, and leave the paper's 29 alone."""
    env = TrajFollowEnv(1, seed=0, dtype=torch.float64, target_offset=True)
    plain = TrajFollowEnv(1, seed=0, dtype=torch.float64)
    assert env.observation_spec["observation"].shape == (1, 32)
    td, td_plain = env.reset(), plain.reset()
    assert torch.equal(td["observation"][:, :29], td_plain["observation"])
    points = _scene(env, np.array([0.0, 0.0, 0.049]), current=current)  # inside the reach radius: reached next tick
    td = env.step(hold(env.current_state()))["next"]
    ee = td["robot", "ee_position"][0].numpy()
    assert td["observation"][0, 25 + current].item() == 1.0  # reached, so the next via point is current
    np.testing.assert_allclose(td["observation"][0, 29:].numpy(), points[0, current + 1] - ee, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="'target_offset'"):
        TrajFollowEnv(1, target_offset=1)


def test_truncation_after_max_ticks() -> None:
    env = TrajFollowEnv(2, seed=0, max_ticks=5)
    rollout = env.rollout(5, hold)
    assert rollout["next", "truncated"][:, -1].all() and not rollout["next", "truncated"][:, :-1].any()
    assert not rollout["next", "terminated"].any()


def _to_base(env: TrajFollowEnv, points: np.ndarray) -> np.ndarray:
    return (points - env.base_position) @ env.base_rotation


@pytest.mark.parametrize("eval_obstacles", [True, False])
def test_scene_randomisation_constraints(eval_obstacles: bool) -> None:
    scenes = []
    for seed in range(3):
        env = TrajFollowEnv(64, seed=seed, eval_obstacles=eval_obstacles, base_pos=(0.1, 0.0, 0.0))
        for _ in range(2):
            td = env.reset()
            after = env.step(hold(td))["next"]
            assert not after["safety", "collision"].any()  # no scene starts in collision
            scenes.append((env.via_points.copy(), td["obstacles"].to_dict(), env))
    home_ee = scenes[0][2]._home_ee
    for via, obstacles, env in scenes:
        local = _to_base(env, via)
        assert (local >= np.asarray(VIA_LOW) - 1e-9).all() and (local <= np.asarray(VIA_HIGH) + 1e-9).all()
        gaps = np.linalg.norm(np.diff(np.concatenate([np.broadcast_to(home_ee, (len(via), 1, 3)), via], axis=1), axis=1), axis=-1)
        assert (gaps >= 0.1 - 1e-9).all()
        centers = obstacles["sphere_centers"].double().numpy()
        mask = obstacles["sphere_mask"].numpy()
        if eval_obstacles:
            assert (mask == 1).all() and np.allclose(obstacles["sphere_radii"].numpy(), 0.05)
            # never within sphere radius + reach radius + margin of a via point
            dist = np.linalg.norm(centers[:, :, None] - via[:, None], axis=-1)
            assert dist.min() >= 0.05 + 0.05 + 0.05 - 1e-6
            assert (np.linalg.norm(centers[:, 0] - centers[:, 1], axis=-1) >= 0.1 - 1e-6).all()
            local = _to_base(env, centers)
            assert (local >= np.asarray(VIA_LOW) - 1e-6).all() and (local <= np.asarray(VIA_HIGH) + 1e-6).all()
        else:
            assert (mask == 0).all() and np.allclose(centers[..., 2], -10.0)
    all_via = np.concatenate([v for v, _, _ in scenes])
    assert len(np.unique(all_via.round(6), axis=0)) == len(all_via)  # every scene differs


def test_via_box_is_reachable() -> None:
    """Damped-least-squares IK (MuJoCo Jacobians) reaches the box's corners and centre within 5 mm,
    with every limited joint clear of the joint-limit margin."""
    env = TrajFollowEnv(1, seed=0)
    model, robot = env.model, env.robot
    site = model.site(robot.ee_site).id
    low, high = np.asarray(VIA_LOW), np.asarray(VIA_HIGH)
    corners = np.array([[x, y, z] for x in (low[0], high[0]) for y in (low[1], high[1]) for z in (low[2], high[2])])
    jac = np.zeros((3, model.nv))
    for target in np.vstack([corners, (low + high) / 2]):
        d = mujoco.MjData(model)
        d.qpos[:] = robot.home
        for _ in range(300):
            mujoco.mj_kinematics(model, d)
            mujoco.mj_comPos(model, d)
            err = target - d.site_xpos[site]
            if np.linalg.norm(err) < 1e-3:
                break
            mujoco.mj_jacSite(model, d, jac, None, site)
            d.qpos[:] += jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(3), np.clip(err, -0.05, 0.05))
            limited = robot.limited
            d.qpos[limited] = np.clip(d.qpos[limited], robot.joint_lower[limited] + 0.11, robot.joint_upper[limited] - 0.11)
        assert np.linalg.norm(target - d.site_xpos[site]) < 5e-3, target


def test_scripted_controller_visits_all_via_points() -> None:
    """Task-space PD with gravity compensation, τ = Jᵀ(K e − D ẋ) + bias − c q̇ (clipped), solves seeded scenes."""
    n = 4
    env = TrajFollowEnv(n, seed=0, dtype=torch.float64)
    model = env.model
    site = model.site(env.robot.ee_site).id
    jac = np.zeros((3, model.nv))
    td = env.reset()
    first_reached_at, finished_at = {}, {}
    for tick in range(1250):  # 2.5 s of simulated time
        obs = td["observation"].numpy()
        current = np.minimum(obs[:, 25:29].sum(axis=1).astype(int), 3)
        target = obs[:, 13:25].reshape(n, 4, 3)[np.arange(n), current]
        qd, bias = td["robot", "qd"].numpy(), td["robot", "bias"].numpy()
        torque = np.zeros((n, 7))
        for i in range(n):
            mujoco.mj_jacSite(model, env.datas[i], jac, None, site)
            err = target[i] - obs[i, 0:3]
            err *= min(1.0, 0.15 / max(np.linalg.norm(err), 1e-9))  # saturate the pull at 15 cm
            torque[i] = jac.T @ (300.0 * err - 40.0 * (jac @ qd[i])) + bias[i] - qd[i]
        td["action"] = torch.as_tensor(np.clip(torque, -env.torque_limits, env.torque_limits))
        nxt = env.step(td)["next"]
        assert not nxt["safety", "collision"].any() and not nxt["safety", "joint_limit"].any()
        for i in np.flatnonzero(nxt["observation"][:, 25].numpy() == 1.0):
            first_reached_at.setdefault(int(i), tick)
        for i in np.flatnonzero(nxt["terminated"][:, 0].numpy()):
            finished_at.setdefault(int(i), tick)
        if len(finished_at) == n:
            break
        td = nxt
    assert sorted(finished_at) == list(range(n)), f"finished: {finished_at}"
    assert all(finished_at[i] > first_reached_at[i] for i in range(n))
    # the first via point in particular is reached within a second of simulated time
    assert max(first_reached_at.values()) < 500
