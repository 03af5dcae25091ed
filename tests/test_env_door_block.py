"""The door and block TorchRL envs (envs/door_env.py, envs/block_env.py): TorchRL conformance, observations
against an independent MuJoCo state, rewards against hand calculations, the moving door plane, allowed and
forbidden contacts, evaluation obstacles and the RMP tree on the env's outputs."""

from __future__ import annotations

import math
import os

os.environ.setdefault("RL_WARNINGS", "0")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from single_data import block_state, door_observation_from_data  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs import SerialEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from envs import BlockEnv, DoorEnv  # noqa: E402
from envs import block as B  # noqa: E402
from envs import door as D  # noqa: E402
from envs import workcell as W  # noqa: E402
from envs.scene import PARKED_POSITION  # noqa: E402

DOF = 7
#: A posture (within the joint-limit margins) whose only robot contact is the forearm (link_4) on the table
#: (found by random search; the test asserts the contact list).
FOREARM_ON_TABLE_Q = (4.224, 5.158, 3.883, 4.013, 1.753, 3.738, 3.142)


def make_door_env() -> DoorEnv:
    """Module-level factory for SerialEnv."""
    return DoorEnv(2, seed=0)


def make_block_env() -> BlockEnv:
    return BlockEnv(2, seed=0, eval_obstacles=True)


def hold(td: TensorDict) -> TensorDict:
    """Gravity/Coriolis compensation (τ = bias)."""
    td["action"] = td["robot", "bias"].clone()
    return td


def random_steps(env, steps: int = 8, scale: float = 3.0, seed: int = 0) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    out = None
    for _ in range(steps):
        td["action"] = td["robot", "bias"] + scale * torch.randn(env.num_envs, DOF, generator=gen, dtype=td["robot", "bias"].dtype)
        out = env.step(td)
        td = out["next"]
    return out


def robot_contacts(env, i: int) -> set[frozenset[str]]:
    """Name pairs of the contacts of env ``i`` that involve a robot geom (current MjData contact list)."""
    d, m = env.datas[i], env.model
    out = set()
    for c in d.contact[: d.ncon]:
        if env._robot_geoms[c.geom1] or env._robot_geoms[c.geom2]:
            out.add(frozenset((m.geom(int(c.geom1)).name, m.geom(int(c.geom2)).name)))
    return out


# ---- TorchRL conformance ------------------------------------------------------------------------
@pytest.mark.parametrize("cls", [DoorEnv, BlockEnv])
@pytest.mark.parametrize("n", [1, 4])
def test_check_env_specs(cls, n: int) -> None:
    env = cls(n, seed=0, eval_obstacles=n > 1)
    check_env_specs(env)
    td = env.reset()
    p = 2 if cls is DoorEnv else 1
    assert td["observation"].shape == (n, D.DOOR_OBS_DIM if cls is DoorEnv else B.BLOCK_OBS_DIM)
    assert td["obstacles", "sphere_centers"].shape == (n, 2, 3)
    assert td["obstacles", "plane_points"].shape == (n, p, 3) and td["obstacles", "plane_mask"].tolist() == [[1.0] * p] * n
    # the hand may touch the door panel (row 1; its contacts are allowed pairs), never the table
    assert td["obstacles", "plane_hand_contact"].tolist() == [[0.0, 1.0] if cls is DoorEnv else [0.0]] * n
    torch.testing.assert_close(td["robot", "base_position"], torch.tensor(W.BASE_POS, dtype=torch.float32).expand(n, 3))


def test_serial_env_check_specs() -> None:
    for factory in (make_door_env, make_block_env):
        serial = SerialEnv(2, factory)
        try:
            check_env_specs(serial)
        finally:
            serial.close()


def test_block_env_mass_matrix_with_free_joint() -> None:
    """The block's free joint makes MuJoCo's sparse inertia longer than nM: the arm block must still be exact."""
    env = BlockEnv(2, seed=1, dtype=torch.float64)
    td = random_steps(env, 4)["next"]
    for i in range(2):
        full = np.zeros((env.model.nv, env.model.nv))
        mujoco.mj_fullM(env.model, env.datas[i], full)
        np.testing.assert_allclose(td["robot", "mass_matrix"][i].numpy(), full[:DOF, :DOF], atol=1e-12)
        np.testing.assert_allclose(td["robot", "bias"][i].numpy(), env.datas[i].qfrc_bias[:DOF], atol=1e-12)


# ---- observations against an independent MuJoCo state -----------------------------------------
def test_door_observation_matches_independent_state() -> None:
    env = DoorEnv(3, seed=2, dtype=torch.float64, substeps=1)
    td = random_steps(env, 10)["next"]
    env.datas[1].qpos[DOF] = 0.6  # a door that is open and moving
    env.datas[1].qvel[DOF] = -0.3
    env.datas[2].qpos[DOF - 1] += 3.6  # hand turned by ~π: MuJoCo's quaternion sensor gives w < 0 there
    env.refresh([1, 2])
    assert env.sensor("rmp_ee_quat")[2, 0] < 0
    td = env.current_state()
    model = D.build_door_spec(env.robot).compile()  # the stand-alone scene: same qpos/qvel layout
    for i in range(3):
        data = mujoco.MjData(model)
        data.qpos[:] = env.datas[i].qpos
        data.qvel[:] = env.datas[i].qvel
        mujoco.mj_forward(model, data)
        expected = door_observation_from_data(model, data)
        np.testing.assert_allclose(td["observation"][i].numpy(), expected, atol=1e-9)
    assert td["observation"][1, D.DOOR_OBS_LAYOUT["hinge_angle"]].item() == pytest.approx(0.6)
    assert td["observation"][1, D.DOOR_OBS_LAYOUT["hinge_velocity"]].item() == pytest.approx(-0.3)


def test_block_observation_matches_independent_state() -> None:
    env = BlockEnv(3, seed=3, dtype=torch.float64, substeps=1)
    random_steps(env, 10)
    env.datas[2].qpos[DOF - 1] += 3.6  # hand turned by ~π: MuJoCo's quaternion sensor gives w < 0 there
    env.refresh([2])
    assert env.sensor("rmp_ee_quat")[2, 0] < 0
    td = env.current_state()
    model = B.build_block_spec(env.robot).compile()
    for i in range(3):
        data = mujoco.MjData(model)
        data.qpos[:] = env.datas[i].qpos
        data.qvel[:] = env.datas[i].qvel
        goal = env.datas[i].mocap_pos[env.model.body_mocapid[env.model.body("goal").id]]
        data.mocap_pos[model.body_mocapid[model.body("goal").id]] = goal
        mujoco.mj_forward(model, data)
        s = block_state(model, data)
        expected = B.block_observation(s["ee_pos"][None], s["ee_quat"][None], s["block_pos"][None], s["goal_pos"][None])[0]
        np.testing.assert_allclose(td["observation"][i].numpy(), expected, atol=1e-9)
        np.testing.assert_allclose(goal, env.goal_position[i])


# ---- rewards: hand calculations -----------------------------------------------------------------
def test_door_reward_hand_calculation_and_success() -> None:
    env = DoorEnv(2, seed=4, dtype=torch.float64)
    env.reset()
    env.datas[0].qpos[DOF], env.datas[0].qvel[DOF] = 0.5, 0.2  # opening, moving
    env.datas[1].qpos[DOF], env.datas[1].qvel[DOF] = 1.1, 0.0  # open past 1.04 rad and still
    env.refresh()
    out = env.step(hold(env.current_state()))["next"]
    site_ee, site_handle = env.model.site("ee_site").id, env.model.site("handle_site").id
    for i in range(2):
        d = env.datas[i]
        theta, theta_dot = d.qpos[DOF], d.qvel[DOF]
        dist = np.linalg.norm(d.site_xpos[site_ee] - d.site_xpos[site_handle])
        success = theta >= 1.04 and abs(theta_dot) < 0.05
        dense = 0.5 * (1 - math.tanh(3 * dist)) + 30 * min(max(theta / 1.04, 0.0), 1.0) - 10 * abs(theta_dot)
        ticks = env.ticks_per_agent_step  # dense terms per tick = per agent step / T; the bonus once
        assert out["reward"][i, 0].item() == pytest.approx(dense / ticks + 500 * success, abs=1e-9)
        unscaled = float(D.door_reward(theta, theta_dot, dist))
        assert out["reward"][i, 0].item() == pytest.approx((unscaled - 500 * success) / ticks + 500 * success, abs=1e-9)
        assert out["terminated"][i, 0].item() == success
    assert not out["terminated"][0, 0] and out["terminated"][1, 0] and out["reward"][1, 0] > 500
    assert not out["safety", "collision"].any()


@pytest.mark.parametrize("angle", [0.0, 0.5])
def test_door_reach_depth_moves_the_target_behind_the_grip(angle: float) -> None:
    """``reach_depth``: the reach term measures the hand's distance to a point that far behind the grip's centre along
    the panel's normal (the oracle: the door body's own pose in MuJoCo, the point given in its frame); 0 is VICES's
    grip centre."""
    depth = 0.05
    env, deep = DoorEnv(1, seed=4, dtype=torch.float64), DoorEnv(1, seed=4, dtype=torch.float64, reach_depth=depth)
    for e in (env, deep):
        e.reset()
        e.datas[0].qpos[DOF] = angle
        e.refresh()
    body = deep.datas[0].body("door")
    behind = body.xpos + body.xmat.reshape(3, 3) @ np.array([-D.HANDLE_STEM_LENGTH + depth, D.HANDLE_OFFSET, D.HANDLE_Z])
    ee = deep.datas[0].site("ee_site").xpos
    assert deep.handle_distance()[0] == pytest.approx(np.linalg.norm(ee - behind), abs=1e-9)
    assert env.handle_distance()[0] == pytest.approx(np.linalg.norm(ee - deep.datas[0].site("handle_site").xpos), abs=1e-9)
    assert abs(deep.handle_distance()[0] - env.handle_distance()[0]) > 0.01  # the target moved
    out, out_deep = env.step(hold(env.current_state()))["next"], deep.step(hold(deep.current_state()))["next"]
    for e, o in ((env, out), (deep, out_deep)):
        d = e.datas[0]
        dense = D.door_reward(d.qpos[DOF], d.qvel[DOF], e.handle_distance(), e.reward_config)
        assert o["reward"][0, 0].item() == pytest.approx(float(dense[0]) / e.ticks_per_agent_step, abs=1e-9)
    assert deep.reward_config.reach_depth == depth and env.reward_config.reach_depth == 0.0


@pytest.mark.parametrize("depth", [-0.01, float("nan"), 0.2])
def test_door_reach_depth_out_of_range_is_an_error_naming_it(depth: float) -> None:
    with pytest.raises(ValueError, match="reach_depth"):
        DoorEnv(1, reach_depth=depth)


def test_block_reward_hand_calculation_and_success() -> None:
    env = BlockEnv(2, seed=5, dtype=torch.float64)
    out = random_steps(env, 5)["next"]
    for i in range(2):
        d = env.datas[i]
        block = d.body("block").xpos
        goal = d.mocap_pos[env.model.body_mocapid[env.model.body("goal").id]]
        h2c = np.linalg.norm(block - d.site("ee_site").xpos)
        c2g = np.linalg.norm(goal - block)
        expected = 1.0 * (1 - math.tanh(20 * h2c)) + 5.0 * (1 - math.tanh(20 * c2g))
        assert out["reward"][i, 0].item() == pytest.approx(expected / env.ticks_per_agent_step, abs=1e-9)
        assert not out["terminated"][i, 0]
    # the block on the goal: success terminates, the c2g term pays (almost) its maximum 5
    env.set_task([1], env.goal_position[1][None], env.goal_position[1][None])
    out = env.step(hold(env.current_state()))["next"]
    assert out["terminated"].tolist() == [[False], [True]] and out["reward"][1, 0] * env.ticks_per_agent_step > 4.9


def test_block_hand_term_scale_option_reaches_the_reset_distance() -> None:
    """``h2c_scale``: the hand → cube term by hand at the reset's distances; the default is the paper's 20 (≈ 0 there)."""
    env, shaped = BlockEnv(2, seed=5, dtype=torch.float64), BlockEnv(2, seed=5, dtype=torch.float64, h2c_scale=5.0)
    out, out_shaped = random_steps(env, 5)["next"], random_steps(shaped, 5)["next"]
    h2c, c2g = shaped.distances()
    assert np.allclose(h2c, env.distances()[0]) and (h2c > 0.1).all()  # the same states, the hand well off the block
    for i in range(2):
        paper = 1 - math.tanh(20 * h2c[i]) + 5 * (1 - math.tanh(20 * c2g[i]))
        wide = 1 - math.tanh(5 * h2c[i]) + 5 * (1 - math.tanh(20 * c2g[i]))
        assert out["reward"][i, 0].item() * env.ticks_per_agent_step == pytest.approx(paper, abs=1e-9)
        assert out_shaped["reward"][i, 0].item() * env.ticks_per_agent_step == pytest.approx(wide, abs=1e-9)
        assert wide - paper > 0.05  # the wide term pays where the paper's is ≈ 0
    assert env.reward_config.hand_scale == 20.0 and shaped.reward_config.hand_scale == 5.0
    with pytest.raises(ValueError, match="scale"):
        BlockEnv(1, h2c_scale=0.0)


def test_block_goal_term_scale_option_pays_along_the_push() -> None:
    """``c2g_scale``: the cube → goal term by hand at the reset's start-to-goal distance (10–20 cm), where the paper's
    scale of 20 leaves ≤ 0.18 of its 5; with both scale options at once each term takes its own."""
    env = BlockEnv(2, seed=5, dtype=torch.float64)
    shaped = BlockEnv(2, seed=5, dtype=torch.float64, h2c_scale=5.0, c2g_scale=5.0)
    out, out_shaped = random_steps(env, 5)["next"], random_steps(shaped, 5)["next"]
    h2c, c2g = shaped.distances()
    assert np.allclose(c2g, env.distances()[1]) and (c2g > 0.09).all()  # the same states, the block far from the goal
    for i in range(2):
        paper = 1 - math.tanh(20 * h2c[i]) + 5 * (1 - math.tanh(20 * c2g[i]))
        wide = 1 - math.tanh(5 * h2c[i]) + 5 * (1 - math.tanh(5 * c2g[i]))
        assert out["reward"][i, 0].item() * env.ticks_per_agent_step == pytest.approx(paper, abs=1e-9)
        assert out_shaped["reward"][i, 0].item() * env.ticks_per_agent_step == pytest.approx(wide, abs=1e-9)
    # the slope a push towards the goal earns at 14 cm (the median start), per m
    slope = lambda s, d: 5 * s / math.cosh(s * d) ** 2  # noqa: E731  (−d/dd of 5 (1 − tanh(s d)))
    assert slope(5, 0.14) > 8 * slope(20, 0.14)  # 15.9 against 1.5 per m
    assert env.reward_config.goal_scale == 20.0 and shaped.reward_config.goal_scale == 5.0
    assert shaped.reward_config.hand_scale == 5.0
    with pytest.raises(ValueError, match="c2g_scale"):
        BlockEnv(1, c2g_scale=float("nan"))


def test_block_progress_term_pays_the_distance_gained() -> None:
    """``c2g_progress``: the block dropped 5 cm above its goal (``set_task``) falls towards it; per tick the reward
    exceeds the plain env's by ``w`` times the distance gained since the last tick, and over the ticks the extra sums
    to ``w (0.05 − d_final)``.  An arm holding still off the block earns no extra."""
    w = 100.0
    plain = BlockEnv(1, seed=5, dtype=torch.float64, terminate_on_success=False)
    shaped = BlockEnv(1, seed=5, dtype=torch.float64, terminate_on_success=False, c2g_progress=w)
    extra, last = [], 0.05
    for env in (plain, shaped):
        env.reset()
        goal = env.goal_position[0].copy()
        env.set_task([0], (goal + [0.0, 0.0, 0.05])[None], goal[None])
    td_plain, td_shaped = plain.current_state(), shaped.current_state()
    for _ in range(6):
        r_plain = plain.step(hold(td_plain))["next"]["reward"][0, 0].item()
        out = shaped.step(hold(td_shaped))["next"]
        d = shaped.distances()[1][0]
        assert out["reward"][0, 0].item() - r_plain == pytest.approx(w * (last - d), abs=1e-9)
        extra.append(out["reward"][0, 0].item() - r_plain)
        last = d
        td_plain, td_shaped = plain.current_state(), shaped.current_state()
    assert sum(extra) == pytest.approx(w * (0.05 - last), abs=1e-9) and sum(extra) > 0.1 * w * 0.05  # it fell
    # the arm at rest away from the block: the block only settles on the table (< 1 µm), the term pays ≈ nothing
    env = BlockEnv(1, seed=6, dtype=torch.float64, c2g_progress=w)
    base = BlockEnv(1, seed=6, dtype=torch.float64)
    for e in (env, base):
        e.reset()
    assert env.step(hold(env.current_state()))["next"]["reward"][0, 0].item() == pytest.approx(
        base.step(hold(base.current_state()))["next"]["reward"][0, 0].item(), abs=w * 1e-6
    )
    with pytest.raises(ValueError, match="c2g_progress"):
        BlockEnv(1, c2g_progress=-1.0)


def test_block_success_need_not_end_the_episode() -> None:
    """``terminate_on_success=False``: the block on the goal keeps the episode running and paying ≈ 5 per agent step
    (the default ends it there, with nothing more to earn)."""
    env = BlockEnv(1, seed=5, dtype=torch.float64, terminate_on_success=False)
    env.reset()
    env.set_task([0], env.goal_position[0][None], env.goal_position[0][None])
    td = env.current_state()
    for _ in range(3):
        out = env.step(hold(td))["next"]
        assert not out["terminated"][0, 0] and not out["done"][0, 0]
        assert out["reward"][0, 0] * env.ticks_per_agent_step > 4.9
        td = out


def test_block_observes_joint_limits_from_mujoco_state() -> None:
    """``observe_joint_limits``: the 13 entries of the plain observation, then per limited joint (the model's
    ``jnt_limited``) its distance to the nearer end of MuJoCo's ``jnt_range``, after reset and after random torques;
    the specs say 16, and a non-bool is refused by name."""
    plain, seen = BlockEnv(3, seed=8, dtype=torch.float64), BlockEnv(3, seed=8, dtype=torch.float64, observe_joint_limits=True)
    assert seen.observation_spec["observation"].shape[-1] == B.BLOCK_OBS_DIM + 3
    check_env_specs(seen)
    check_env_specs(plain)  # the same draws on both
    model = seen.model
    limited = [j for j in range(seen.robot.dof) if model.jnt_limited[j]]  # the arm's joints come first
    assert len(limited) == 3

    def mujoco_distances() -> np.ndarray:
        q = np.stack([[d.qpos[model.jnt_qposadr[j]] for j in limited] for d in seen.datas])
        low, high = model.jnt_range[limited, 0], model.jnt_range[limited, 1]
        return np.minimum(q - low, high - q)

    for advance in (lambda env: env.reset(), lambda env: random_steps(env, seed=2)["next"]):
        td_plain, td_seen = advance(plain), advance(seen)
        obs = td_seen["observation"].numpy()
        np.testing.assert_array_equal(obs[:, : B.BLOCK_OBS_DIM], td_plain["observation"].numpy())
        np.testing.assert_allclose(obs[:, B.BLOCK_OBS_DIM :], mujoco_distances(), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="observe_joint_limits"):
        BlockEnv(1, observe_joint_limits="yes")


def test_joint_band_charge_closed_form() -> None:
    """``joint_band_charge``: 0 outside the band, linear inside it, 1 per joint at its limit and more past it."""
    band = 0.3
    d = np.array([[1.0, 0.3, 0.15], [0.0, -0.03, 2.0]])
    np.testing.assert_allclose(B.joint_band_charge(d, band), [0.5, 1.0 + 1.1], rtol=0, atol=1e-15)


def test_block_joint_band_charges_from_mujoco_state() -> None:
    """``joint_band_penalty``: under the same random torques the charged env's reward per tick is the plain env's less
    ``w Σ_j max(0, 1 − d_j / band) / T``, with ``d_j`` each limited joint's distance to the nearer end of MuJoCo's
    ``jnt_range`` (a band of 1.5 rad reaches the start posture's wrist and elbow); bad values are refused by name."""
    w, band = 4.0, 1.5
    plain = BlockEnv(3, seed=8, dtype=torch.float64, terminate_on_success=False)
    charged = BlockEnv(3, seed=8, dtype=torch.float64, terminate_on_success=False, joint_band_penalty=w, joint_band=band)
    model = charged.model
    limited = [j for j in range(charged.robot.dof) if model.jnt_limited[j]]
    gen_plain, gen_charged = (torch.Generator().manual_seed(3) for _ in range(2))
    td_plain, td_charged = plain.reset(), charged.reset()
    charges = []
    for _ in range(5):
        for td, gen in ((td_plain, gen_plain), (td_charged, gen_charged)):
            td["action"] = td["robot", "bias"] + 3.0 * torch.randn(3, DOF, generator=gen, dtype=torch.float64)
        out_plain, out_charged = plain.step(td_plain)["next"], charged.step(td_charged)["next"]
        q = np.stack([[data.qpos[model.jnt_qposadr[j]] for j in limited] for data in charged.datas])
        d = np.minimum(q - model.jnt_range[limited, 0], model.jnt_range[limited, 1] - q)
        expected = -w * np.clip(1.0 - d / band, 0.0, None).sum(-1) / charged.ticks_per_agent_step
        got = (out_charged["reward"] - out_plain["reward"])[:, 0].numpy()
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
        charges.append(got)
        td_plain, td_charged = out_plain, out_charged
    assert (np.array(charges) < -0.05).all()  # the band reaches the start posture: a charge that can fail
    # the default band (0.3 rad) does not reach the start posture: no charge at reset
    far = BlockEnv(2, seed=8, dtype=torch.float64, joint_band_penalty=w)
    base = BlockEnv(2, seed=8, dtype=torch.float64)
    for e in (far, base):
        e.reset()
    np.testing.assert_allclose(
        far.step(hold(far.current_state()))["next"]["reward"].numpy(), base.step(hold(base.current_state()))["next"]["reward"].numpy()
    )
    refused = {"joint_band_penalty": -1.0, "joint_band": 0.0}
    for name, value in (*refused.items(), ("joint_band", True), ("joint_band_penalty", "4")):
        with pytest.raises(ValueError, match=name):
            BlockEnv(1, **{name: value})


# ---- the door plane follows the hinge -------------------------------------------------------------
def _panel_front_point(env: DoorEnv, i: int) -> np.ndarray:
    """Centre of the door panel's front (robot-side) face, from MuJoCo's geom frame."""
    d, g = env.datas[i], env.model.geom("door_panel").id
    return d.geom_xpos[g] - d.geom_xmat[g].reshape(3, 3)[:, 0] * env.model.geom_size[g, 0]


def test_door_plane_follows_hinge_angle() -> None:
    env = DoorEnv(3, seed=6, dtype=torch.float64)
    td = env.reset()
    closed_points, closed_normals = D.door_planes_from_angle(np.zeros(3))
    np.testing.assert_allclose(td["obstacles", "plane_normals"].numpy(), closed_normals, atol=1e-12)
    env.datas[1].qpos[DOF] = 0.7
    env.refresh([1])
    td = env.current_state()
    points, normals = D.door_planes_from_angle(np.array([0.0, 0.7, 0.0]))
    np.testing.assert_allclose(td["obstacles", "plane_points"].numpy(), points, atol=1e-12)
    np.testing.assert_allclose(td["obstacles", "plane_normals"].numpy(), normals, atol=1e-12)
    # stepping: the door swings on (it had no velocity, env 1 gets one), the plane follows every tick
    env.datas[1].qvel[DOF] = 1.0
    env.refresh([1])
    td = env.current_state()
    for _ in range(5):
        td = env.step(hold(td))["next"]
        angles = np.array([d.qpos[DOF] for d in env.datas])
        points, normals = D.door_planes_from_angle(angles)
        np.testing.assert_allclose(td["obstacles", "plane_normals"].numpy(), normals, atol=1e-12)
        np.testing.assert_allclose(td["obstacles", "plane_points"].numpy(), points, atol=1e-12)
        # the panel's front face lies in the plane (independent of door_planes_from_angle)
        for i in range(3):
            n, p = td["obstacles", "plane_normals"][i, 1].numpy(), td["obstacles", "plane_points"][i, 1].numpy()
            assert abs(np.dot(_panel_front_point(env, i) - p, n)) < 1e-9
    assert angles[1] > 0.7 + 1e-3 and abs(angles[0]) < 1e-6


# ---- allowed and forbidden contacts ---------------------------------------------------------------
def test_hand_on_handle_is_not_a_collision() -> None:
    env = DoorEnv(1, seed=0, reward_config=D.DoorReward(open_angle=1.57))  # no success termination at these angles
    env.reset()
    # swing the door until the grip bar just meets the hand (at home the hand hangs where the grip passes)
    for angle in np.arange(1.0, 1.5, 0.002):
        env.datas[0].qpos[DOF] = angle
        env.refresh()
        if robot_contacts(env, 0):
            break
    assert robot_contacts(env, 0) == {frozenset(("hand_geom", "door_handle_grip"))}
    out = env.step(hold(env.current_state()))["next"]
    assert any(
        {env.model.geom(int(c.geom1)).name, env.model.geom(int(c.geom2)).name} == {"hand_geom", "door_handle_grip"}
        for c in env.datas[0].contact
    )
    assert not out["safety", "collision"].any() and out["safety", "collision_count"].item() == 0 and not out["done"].any()


def test_hand_on_block_is_not_a_collision_but_on_an_obstacle_is() -> None:
    env = BlockEnv(1, seed=0)
    env.reset()
    d, g = env.datas[0], env.model.geom("hand_geom").id
    side = d.geom_xmat[g].reshape(3, 3)[:, 0]  # perpendicular to the hand capsule's axis
    centre = d.geom_xpos[g] + side * (env.model.geom_size[g, 0] + B.BLOCK_HALF - 0.003)
    env.set_task([0], centre[None], env.goal_position[:1])
    assert robot_contacts(env, 0) == {frozenset(("hand_geom", "block_geom"))}
    out = env.step(hold(env.current_state()))["next"]
    assert not out["safety", "collision"].any() and not out["done"].any()
    # the same hand on an obstacle sphere is a collision
    env.reset()
    centers = np.tile(np.asarray(PARKED_POSITION), (1, 2, 1))
    centers[0, 0] = env.arm.ee_position[0]
    env.set_spheres([0], centers, np.array([[1.0, 0.0]]))
    out = env.step(hold(env.current_state()))["next"]
    assert out["safety", "collision"].all() and out["terminated"].all()


@pytest.mark.parametrize("cls", [DoorEnv, BlockEnv])
def test_forearm_on_table_is_a_collision(cls) -> None:
    env = cls(1, seed=0, dtype=torch.float64)
    env.reset()
    env.datas[0].qpos[:DOF] = FOREARM_ON_TABLE_Q
    env.refresh()
    assert robot_contacts(env, 0) == {frozenset(("link_4_geom", "table"))}
    reference = cls(1, seed=0, dtype=torch.float64, collision_penalty=0.0)
    reference.reset()
    reference.datas[0].qpos[:DOF] = FOREARM_ON_TABLE_Q
    reference.refresh()
    out = env.step(hold(env.current_state()))["next"]
    ref = reference.step(hold(reference.current_state()))["next"]
    assert out["safety", "collision"].all() and out["terminated"].all() and out["safety", "collision_count"].item() == 1
    assert not out["safety", "joint_limit"].any()
    assert out["safety", "collision_force"].item() > 0
    assert out["reward"].item() == pytest.approx(ref["reward"].item() - 50.0, abs=1e-9)


# ---- evaluation obstacles -------------------------------------------------------------------------
def test_door_eval_spheres_respect_the_sampler_and_seed() -> None:
    env = DoorEnv(4, seed=11, eval_obstacles=True, dtype=torch.float64)
    td = env.reset()
    centres = td["obstacles", "sphere_centers"].numpy()
    lo, hi = D.DOOR_OBSTACLE_VOLUME
    assert td["obstacles", "sphere_mask"].tolist() == [[1.0, 1.0]] * 4
    np.testing.assert_allclose(td["obstacles", "sphere_radii"].numpy(), 0.05)
    assert np.all(centres >= lo) and np.all(centres <= hi)
    assert D.door_obstacle_ok(centres.reshape(-1, 3)).all()
    assert np.all(np.linalg.norm(centres[:, 0] - centres[:, 1], axis=-1) >= 2 * W.OBSTACLE_RADIUS + W.OBSTACLE_CLEARANCE)
    # the MuJoCo spheres are where the outputs say
    for i, d in enumerate(env.datas):
        for k in range(2):
            np.testing.assert_allclose(d.geom(f"obstacle_{k}_geom").xpos, centres[i, k])
    assert not env.step(hold(td))["next", "safety", "collision"].any()
    # same seed ⇒ same scenes; another seed ⇒ other scenes; a new episode ⇒ a new scene
    np.testing.assert_array_equal(
        DoorEnv(4, seed=11, eval_obstacles=True, dtype=torch.float64).reset()["obstacles", "sphere_centers"].numpy(), centres
    )
    assert not np.allclose(
        DoorEnv(4, seed=12, eval_obstacles=True, dtype=torch.float64).reset()["obstacles", "sphere_centers"].numpy(), centres
    )
    assert not np.allclose(env.reset()["obstacles", "sphere_centers"].numpy(), centres)
    # training variant: parked, masked out
    train = DoorEnv(2, seed=11).reset()
    assert train["obstacles", "sphere_mask"].tolist() == [[0.0, 0.0]] * 2
    np.testing.assert_allclose(train["obstacles", "sphere_centers"].numpy(), np.tile(PARKED_POSITION, (2, 2, 1)))


def test_block_eval_spheres_and_task_respect_the_samplers_and_seed() -> None:
    env = BlockEnv(4, seed=21, eval_obstacles=True, dtype=torch.float64)
    td = env.reset()
    centres = td["obstacles", "sphere_centers"].numpy()
    lo, hi = B.BLOCK_OBSTACLE_VOLUME
    assert td["obstacles", "sphere_mask"].tolist() == [[1.0, 1.0]] * 4
    assert np.all(centres >= lo) and np.all(centres <= hi)
    x0, x1, y0, y1 = B.BLOCK_START_REGION
    for i in range(4):
        start, goal = env.block_start[i], env.goal_position[i]
        assert B.block_obstacle_ok(centres[i], start, goal).all()
        assert np.linalg.norm(centres[i, 0] - centres[i, 1]) >= 2 * W.OBSTACLE_RADIUS + W.OBSTACLE_CLEARANCE
        assert x0 <= start[0] <= x1 and y0 <= start[1] <= y1 and start[2] == pytest.approx(B.BLOCK_Z)
        assert B.GOAL_DISTANCE[0] <= np.linalg.norm(goal - start) <= B.GOAL_DISTANCE[1]
        np.testing.assert_allclose(env.datas[i].body("block").xpos, start, atol=1e-12)
    assert not env.step(hold(td))["next", "safety", "collision"].any()
    twin = BlockEnv(4, seed=21, eval_obstacles=True, dtype=torch.float64)
    np.testing.assert_array_equal(twin.reset()["obstacles", "sphere_centers"].numpy(), centres)
    np.testing.assert_array_equal(twin.goal_position, env.goal_position)
    other = BlockEnv(4, seed=22, eval_obstacles=True, dtype=torch.float64)
    assert not np.allclose(other.goal_position, env.goal_position)
    train = BlockEnv(2, seed=21).reset()
    assert train["obstacles", "sphere_mask"].tolist() == [[0.0, 0.0]] * 2
    np.testing.assert_allclose(train["obstacles", "sphere_centers"].numpy(), np.tile(PARKED_POSITION, (2, 2, 1)))


# ---- the RMP tree on the door env's outputs -------------------------------------------------------
def test_rmp_tree_runs_on_door_env_outputs() -> None:
    from rmp_torch import build_rmp_vices_tree

    env = DoorEnv(2, seed=0, eval_obstacles=True)
    tree = build_rmp_vices_tree(env.robot)
    env.reset()
    env.datas[1].qpos[DOF] = 0.5  # an open door: a tilted panel plane
    env.refresh([1])
    td = env.current_state()
    robot = td["robot"]
    context = {**td["obstacles"].to_dict(), "base_position": robot["base_position"], "base_rotation": robot["base_rotation"]}
    context.update(
        goal_position=td["observation"][:, 13:16],  # the handle
        goal_rotation=robot["ee_rotation"],
        stiffness_position=torch.full((2, 3), 150.0),
        stiffness_rotation=torch.full((2, 3), 150.0),
    )
    spec, optional = tree.context_spec()
    assert set(spec) - optional <= set(context)
    assert context["plane_points"].shape == (2, 2, 3)
    qdd = tree(robot["q"], robot["qd"], context).qdd
    assert qdd.shape == (2, DOF) and torch.isfinite(qdd).all()
    td["action"] = (robot["mass_matrix"] @ qdd[..., None])[..., 0] + robot["bias"]
    nxt = env.step(td)["next"]
    assert torch.isfinite(nxt["observation"]).all() and not nxt["done"].any()


def test_door_env_publishes_the_panel_rate() -> None:
    """The panel turns at the hinge velocity about ``+z`` (row 1; the table, row 0, and the plane points are still),
    and ``θ̇ (ẑ × n)·(p − c)`` predicts the change of a fixed point's distance to the panel over a MuJoCo step."""
    env = DoorEnv(2, seed=4, dtype=torch.float64, substeps=1)
    td = env.reset()
    np.testing.assert_allclose(td["obstacles", "plane_angular_velocities"].numpy(), 0.0)
    env.datas[0].qpos[DOF], env.datas[0].qvel[DOF] = 0.3, 0.8  # opening
    env.datas[1].qpos[DOF], env.datas[1].qvel[DOF] = 0.6, -0.3  # closing
    env.refresh([0, 1])
    td = env.current_state()
    omega = td["obstacles", "plane_angular_velocities"].numpy()
    np.testing.assert_allclose(omega[:, 1], [[0.0, 0.0, 0.8], [0.0, 0.0, -0.3]], atol=1e-12)
    np.testing.assert_allclose(omega[:, 0], 0.0)
    np.testing.assert_allclose(td["obstacles", "plane_velocities"].numpy(), 0.0)
    point = np.array([0.45, 0.35, D.HANDLE_Z])  # in front of the panel, near the handle

    def panel_distance(state: TensorDict) -> np.ndarray:
        n, c = state["obstacles", "plane_normals"][:, 1].numpy(), state["obstacles", "plane_points"][:, 1].numpy()
        return np.einsum("ni,ni->n", n, point - c)

    before = panel_distance(td)
    after = env.step(hold(td))["next"]
    # the hinge damping slows the door within the tick, and MuJoCo's Euler step moves the angle at the new
    # velocity, so the rate published after the step is the one the tick's angle change was made at
    omega = after["obstacles", "plane_angular_velocities"].numpy()
    np.testing.assert_allclose(omega[:, 1, 2], [d.qvel[DOF] for d in env.datas], atol=1e-12)
    n, c = td["obstacles", "plane_normals"][:, 1].numpy(), td["obstacles", "plane_points"][:, 1].numpy()
    predicted = np.einsum("ni,ni->n", np.cross(omega[:, 1], n), point - c)
    measured = (panel_distance(after) - before) / env.model.opt.timestep
    np.testing.assert_allclose(measured, predicted, rtol=0.01)
    assert predicted[0] < -0.05 < 0.0 < predicted[1]  # the opening panel closes in on the point
