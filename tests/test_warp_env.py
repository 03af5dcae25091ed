"""The trajectory task on MuJoCo Warp (:class:`envs.warp_traj.WarpTrajFollowEnv`) against the MuJoCo C env
(:class:`envs.traj_env.TrajFollowEnv`), on warp's CPU device.

Skipped without ``mujoco_warp`` (the ``warp`` extra).  Kernels compile at -O0 as in ``tests/test_warp_sim.py`` (same
scene: the two files share warp's kernel cache).

The oracle is the C env run from the same scene and arm state with the same controller (VICES through
:func:`rmp_torch.transforms.controlled_env`, a scripted action towards the current via point).  Tolerances: MuJoCo
Warp is float32, so the states drift apart by float32 rounding amplified by the closed loop; over 60 agent steps
(300 ticks) that was measured at 7e-6 rad in ``q``, 2e-6 m in the end effector, 4e-5 N·m in the bias and 1e-6
relative in the episode's reward.  The tests allow 10x those (1e-4 rad, 2e-5 m, 1e-3 N·m relative to the bias'
largest entry, 1e-5 relative), and ask for the same ticks of every discrete event (reaches, collisions, joint-limit
events, terminations): none of them fell within float32 noise of its threshold in these scenes.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco_warp")
wp = pytest.importorskip("warp")
wp.config.optimization_level = 0
wp.config.enable_backward = False

from conftest import train_killed_after  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from envs import block as block_task  # noqa: E402
from envs.block_env import BlockEnv  # noqa: E402
from envs.door_env import DoorEnv  # noqa: E402
from envs.safety import joint_limit_distances  # noqa: E402
from envs.traj import N_VIA  # noqa: E402
from envs.traj_env import TrajFollowEnv  # noqa: E402
from envs.warp_block import WarpBlockEnv  # noqa: E402
from envs.warp_door import WarpDoorEnv  # noqa: E402
from envs.warp_traj import WarpTrajFollowEnv  # noqa: E402
from rmp_torch.controllers import POSITION_SCALE  # noqa: E402
from rmp_torch.schema import COLLISION_KINDS  # noqa: E402
from rmp_torch.transforms import controlled_env  # noqa: E402

N = 4
#: warp's CPU device here; a CUDA device where there is one (or the device named by RMP_TEST_WARP_DEVICE)
DEVICE = os.environ.get("RMP_TEST_WARP_DEVICE") or ("cuda:0" if torch.cuda.is_available() else "cpu")


@pytest.fixture(scope="module")
def warp_env() -> WarpTrajFollowEnv:
    """One env of 4 worlds with evaluation spheres for the whole module (its kernels compile once)."""
    return WarpTrajFollowEnv(N, device=DEVICE, seed=3, eval_obstacles=True)


def vices_toward(td, offset: torch.Tensor):
    """``td`` with a scripted VICES action: the goal one position-scale step along ``offset [N, 3]`` (m, from the end
    effector to the target), top stiffness."""
    action = torch.zeros(offset.shape[0], 12, dtype=td["observation"].dtype, device=offset.device)
    action[:, :3] = (offset / POSITION_SCALE).clamp(-1, 1)
    action[:, 6:] = 1.0
    td["action"] = action
    return td


def toward_current_via_point(td):
    """The scripted VICES action towards the current via point."""
    obs = td["observation"].double()
    via = obs[:, 13 : 13 + 3 * N_VIA].reshape(-1, N_VIA, 3)
    current = obs[:, 13 + 3 * N_VIA : 13 + 4 * N_VIA].sum(1).long().clamp(max=N_VIA - 1)
    target = via[torch.arange(len(obs), device=obs.device), current]
    return vices_toward(td, target - td["robot", "ee_position"].double())


def synced_pair(warp_env: WarpTrajFollowEnv, seed: int, edit=None, controller: str = "vices"):
    """A C env of the same task reset with ``seed``, ``edit(c_env)`` applied to it (a hand-made scene), and the warp env
    put in the same scene and arm state; both wrapped in ``controller`` at the agent rate, with their first tensordicts."""
    c_env = TrajFollowEnv(N, seed=seed, eval_obstacles=True, dtype=torch.float64)
    c_agent, w_agent = controlled_env(c_env, controller, ticks=5), controlled_env(warp_env, controller, ticks=5)
    td_c = c_agent.reset()
    if edit is not None:
        edit(c_env)
        td_c = c_env.current_state().update({("controller", "clipped_fraction"): td_c["controller", "clipped_fraction"]})
    td_w = w_agent.reset()
    ids = torch.arange(N)
    warp_env.set_via_points(ids, torch.as_tensor(c_env.via_points), current=0)
    warp_env.visited[:] = torch.as_tensor(c_env.visited)
    warp_env.current[:] = torch.as_tensor(c_env.current)
    warp_env.set_spheres(ids, torch.as_tensor(c_env.sphere_centers), torch.as_tensor(c_env.sphere_mask))
    warp_env.set_arm_state(ids, torch.as_tensor(c_env.arm.q), torch.as_tensor(c_env.arm.qd))
    td_w = warp_env.current_state().update({("controller", "clipped_fraction"): td_w["controller", "clipped_fraction"]})
    return c_env, c_agent, td_c, w_agent, td_w


def until_first_done(rollout) -> torch.Tensor:
    """``[N, T]`` bool: the agent steps up to and including each env's first end of episode."""
    done = rollout["next", "done"].squeeze(-1)
    first = torch.where(done.any(1), done.float().argmax(1), done.shape[1] - 1)
    return torch.arange(done.shape[1])[None] <= first[:, None]


def assert_specs_match(warp_env, c_env) -> None:
    """The warp env's four specs are the C env's (on the warp env's device), and TorchRL's spec check passes."""
    for name in ("observation_spec", "action_spec", "reward_spec", "done_spec"):
        assert getattr(warp_env, name) == getattr(c_env, name).to(warp_env.device), name
    check_env_specs(warp_env, seed=0)


def test_specs_are_the_c_envs(warp_env: WarpTrajFollowEnv) -> None:
    assert_specs_match(warp_env, TrajFollowEnv(N, seed=0, eval_obstacles=True))


def test_trajectories_rewards_and_reaches_match_mujoco_c(warp_env: WarpTrajFollowEnv) -> None:
    _, c_agent, td_c, w_agent, td_w = synced_pair(warp_env, seed=3)
    rc = c_agent.rollout(60, toward_current_via_point, break_when_any_done=False, auto_reset=False, tensordict=td_c)
    rw = w_agent.rollout(60, toward_current_via_point, break_when_any_done=False, auto_reset=False, tensordict=td_w).cpu()
    valid = until_first_done(rc)  # after an end the two envs draw different scenes

    def diff(key) -> float:
        return (rc["next", key].double()[valid] - rw["next", key].double()[valid]).abs().max().item()

    assert diff(("robot", "q")) < 1e-4
    assert diff(("robot", "ee_position")) < 2e-5
    assert diff(("robot", "bias")) < 1e-3 * rc["next", "robot", "bias"].abs().max().item()
    assert diff(("robot", "mass_matrix")) < 1e-4
    assert diff("observation") < 1e-3
    reward_c = (rc["next", "reward"].squeeze(-1) * valid).sum(1)
    reward_w = (rw["next", "reward"].squeeze(-1).double() * valid).sum(1)
    torch.testing.assert_close(reward_w, reward_c, rtol=1e-5, atol=1e-3)
    reaches_c = (rc["next", "reward"].squeeze(-1) >= 50.0) & valid  # a reach pays 100 in a tick, the dense term < 30
    reaches_w = (rw["next", "reward"].squeeze(-1) >= 50.0) & valid
    assert reaches_c.sum() >= 8 and torch.equal(reaches_c, reaches_w)
    assert torch.equal(rc["next", "terminated"].squeeze(-1) & valid, rw["next", "terminated"].squeeze(-1) & valid)
    assert (rc["next", "terminated"].squeeze(-1) & valid).any()  # a completed episode is among them


def _sphere_in_the_way(c_env: TrajFollowEnv) -> None:
    """Sphere 0 of every env halfway between the end effector and the first via point (spheres 1 parked)."""
    centers = c_env.sphere_centers.copy()
    centers[:, 0] = (c_env.arm.ee_position + c_env.via_points[:, 0]) / 2
    mask = np.zeros_like(c_env.sphere_mask)
    mask[:, 0] = 1.0
    c_env.set_spheres(np.arange(N), centers, mask)


def _via_point_under_the_floor(c_env: TrajFollowEnv) -> None:
    """The first via point 10 cm under the floor below the end effector: the hand is driven into the floor."""
    via = c_env.via_points.copy()
    via[:, 0] = c_env.arm.ee_position * [1.0, 1.0, 0.0] - [0.0, 0.0, 0.1]
    c_env.set_via_points(np.arange(N), via)
    c_env.set_spheres(np.arange(N), c_env.sphere_centers, np.zeros_like(c_env.sphere_mask))


@pytest.mark.parametrize(("edit", "kind"), [(_sphere_in_the_way, "obstacle"), (_via_point_under_the_floor, "environment")])
def test_collisions_match_mujoco_c(warp_env: WarpTrajFollowEnv, edit, kind: str) -> None:
    """The same collision tick, geom pair, kind, count, penalty and termination; forces within 5 % (the onset's
    penetration is a few float32 roundings deep, its force follows the penetration)."""
    _, c_agent, td_c, w_agent, td_w = synced_pair(warp_env, seed=5, edit=edit)
    # 10 agent steps: every world of the C run collides by its 7th (sphere: steps 1, 0, 0, 2; floor: 5, 6, 6, 6), and
    # the steps after a world's first end are not compared
    rc = c_agent.rollout(10, toward_current_via_point, break_when_any_done=False, auto_reset=False, tensordict=td_c)
    rw = w_agent.rollout(10, toward_current_via_point, break_when_any_done=False, auto_reset=False, tensordict=td_w).cpu()
    valid = until_first_done(rc)
    hit = rc["next", "safety", "collision"].squeeze(-1) & valid
    assert hit.any(1).all(), "every env of the C run must collide"
    assert torch.equal(hit, rw["next", "safety", "collision"].squeeze(-1) & valid)
    for key in ("collision_geoms", "collision_kind", "collision_count", "first_collision_geoms", "collision_kind_counts"):
        assert torch.equal(rc["next", "safety", key][valid], rw["next", "safety", key][valid]), key
    kinds = rc["next", "safety", "collision_kind"].squeeze(-1)[hit]
    assert (kinds == COLLISION_KINDS.index(kind)).all()
    assert torch.equal(rc["next", "terminated"][valid], rw["next", "terminated"][valid])
    torch.testing.assert_close(rw["next", "reward"].double()[valid], rc["next", "reward"][valid], rtol=1e-4, atol=1e-2)
    force_c, force_w = rc["next", "safety", "max_collision_force"][valid], rw["next", "safety", "max_collision_force"].double()[valid]
    torch.testing.assert_close(force_w, force_c, rtol=0.05, atol=0.5)


def test_joint_limit_events_match_mujoco_c(warp_env: WarpTrajFollowEnv) -> None:
    """A limited joint set 5 cm inside its margin: an event at the first tick in both, with its penalty."""
    c_env = TrajFollowEnv(N, seed=1, dtype=torch.float64)
    c_env.reset()
    joint = int(np.flatnonzero(c_env.robot.limited)[0])
    q = c_env.arm.q.copy()
    q[:, joint] = c_env.robot.joint_upper[joint] - 0.05
    for i, d in enumerate(c_env.datas):
        d.qpos[c_env._q0 : c_env._q0 + c_env.robot.dof] = q[i]
    c_env.refresh()
    warp_env.reset()
    warp_env.set_via_points(torch.arange(N), torch.as_tensor(c_env.via_points))
    warp_env.set_arm_state(torch.arange(N), torch.as_tensor(q), torch.zeros(N, c_env.robot.dof))
    bias_c = c_env.current_state()["robot", "bias"]
    out_c = c_env.step(c_env.current_state().set("action", bias_c))["next"]
    out_w = warp_env.step(warp_env.current_state().set("action", bias_c.float().to(DEVICE)))["next"].cpu()
    for td in (out_c, out_w):
        assert td["safety", "joint_limit"].all() and (td["safety", "joint_limit_count"] == 1).all() and td["terminated"].all()
    torch.testing.assert_close(out_w["reward"].double(), out_c["reward"], rtol=1e-5, atol=1e-3)
    assert (out_c["reward"] < -49.0).all()


def test_partial_reset_leaves_the_other_worlds_alone(warp_env: WarpTrajFollowEnv) -> None:
    env = warp_env
    env.set_seed(11)
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set("action", td["robot", "bias"].clone()))["next"]
    before = env.current_state()
    via_before = env.via_points.clone()
    reset = torch.tensor([True, False, True, False], device=env.device)[:, None]
    after = env.reset(before.clone().set("_reset", reset))
    keep, fresh = ~reset[:, 0], reset[:, 0]
    assert torch.equal(after["robot", "q"][keep], before["robot", "q"][keep])
    assert torch.equal(env.via_points[keep], via_before[keep])
    home = torch.as_tensor(env.robot.home, dtype=torch.float32, device=env.device)
    assert ((after["robot", "q"][fresh] - home).abs() <= env.reset_noise + 1e-6).all()
    assert (after["robot", "qd"][fresh] == 0).all() and (env.ticks[fresh] == 0).all() and (env.ticks[keep] == 3).all()
    assert not torch.equal(env.via_points[fresh], via_before[fresh])
    assert (after["observation"][fresh, 25:29] == 0).all()


def test_scenes_meet_the_sampling_constraints_and_follow_the_seed(warp_env: WarpTrajFollowEnv) -> None:
    env, host = warp_env, warp_env.host
    scenes = []
    for seed in (7, 7, 8):
        env.set_seed(seed)
        env.reset()
        scenes.append((env.via_points.clone(), env.sphere_centers.clone()))
    assert torch.equal(scenes[0][0], scenes[1][0]) and torch.equal(scenes[0][1], scenes[1][1])
    assert not torch.equal(scenes[0][0], scenes[2][0])
    via, spheres = scenes[0]
    local = (via - env.base_position) @ env.base_rotation
    assert (local >= torch.as_tensor(host.via_low, dtype=torch.float32, device=env.device) - 1e-6).all()
    assert (local <= torch.as_tensor(host.via_high, dtype=torch.float32, device=env.device) + 1e-6).all()
    previous = torch.cat([env._home_ee.expand(N, 1, 3), via[:, :-1]], dim=1)
    assert ((via - previous).norm(dim=-1) >= host.min_via_separation - 1e-6).all()
    radius = float(host._sphere_radius[0])
    gaps = (spheres[:, :, None] - via[:, None]).norm(dim=-1)
    assert (gaps >= radius + host.reach_threshold + host.obstacle_margin - 1e-6).all()
    assert ((spheres[:, 0] - spheres[:, 1]).norm(dim=-1) >= 2 * radius - 1e-6).all()


def test_a_diverged_world_is_flagged_reset_and_finite(warp_env: WarpTrajFollowEnv) -> None:
    env = warp_env
    td = env.reset()
    qd = td["robot", "qd"].clone()
    qd[0, 1] = 5e3  # faster than max_joint_speed: treated as diverged
    env.set_arm_state(torch.arange(N), td["robot", "q"], qd)
    out = env.step(env.current_state().set("action", td["robot", "bias"].clone()))["next"]
    assert out["safety", "diverged"][:, 0].tolist() == [True, False, False, False]
    assert out["terminated"][0] and out["reward"][0, 0] == 0.0 and not out["terminated"][1:].any()
    assert all(torch.isfinite(v).all() for v in out.values(True, True) if v.is_floating_point())
    assert (out["robot", "qd"][0] == 0).all()  # the fresh state's


def test_the_rmp_vices_transform_runs_over_it_and_agrees_with_c(warp_env: WarpTrajFollowEnv) -> None:
    """RMP-VICES, unchanged, over both envs from the same scene and state (its spheres live): the same arm motion."""
    _, c_agent, td_c, w_agent, td_w = synced_pair(warp_env, seed=2, controller="rmp_vices")
    rc = c_agent.rollout(8, toward_current_via_point, break_when_any_done=False, auto_reset=False, tensordict=td_c)
    rw = w_agent.rollout(8, toward_current_via_point, break_when_any_done=False, auto_reset=False, tensordict=td_w).cpu()
    valid = until_first_done(rc)
    assert (rc["next", "robot", "q"][:, -1] - rc["robot", "q"][:, 0]).abs().max() > 0.05  # the arm moved
    torch.testing.assert_close(rw["next", "robot", "q"].double()[valid], rc["next", "robot", "q"][valid], rtol=0, atol=1e-4)
    assert all(torch.isfinite(v).all() for v in rw.values(True, True) if v.is_floating_point())


def test_bad_input_is_an_error_naming_it(warp_env: WarpTrajFollowEnv) -> None:
    td = warp_env.reset()
    with pytest.raises(ValueError, match="'action'.*NaN"):
        warp_env.step(td.clone().set("action", torch.full((N, 7), float("nan"))))
    with pytest.raises(ValueError, match="'action'.*shape"):
        warp_env.step(td.clone().set("action", torch.zeros(N, 6)))
    with pytest.raises(TypeError, match="'action'"):
        warp_env.step(td.clone().set("action", torch.zeros(N, 7, dtype=torch.int64)))
    with pytest.raises(ValueError, match="'scene'.*moving"):
        WarpTrajFollowEnv(1, device=DEVICE, scene={"spheres": 1, "motion": "constant", "speed": 0.1})


def test_the_trainer_trains_on_it_and_resumes_exactly(tmp_path) -> None:
    """``env.backend=warp``: a tiny PPO run on the warp env, and the same run killed after batch 3 and resumed, log the
    same seed-determined scalars (the env is rebuilt from the segment's seed at every checkpoint segment)."""
    from test_trainer import TINY

    from trainers.config import compose_config
    from trainers.environment import make_env
    from trainers.logs import read_scalar
    from trainers.ppo import PPOTrainer

    tiny = [*TINY, "env.backend=warp", "env.sim_device=cpu", "logger.progress=false"]
    straight = PPOTrainer(compose_config("train", [*tiny, f"run_dir={tmp_path / 'a'}"]))
    from envs.warp_traj import WarpTrajFollowEnv

    state = straight.train()
    assert (state.batch, state.frames) == (4, 32)

    train_killed_after(PPOTrainer(compose_config("train", [*tiny, f"run_dir={tmp_path / 'b'}"])), 3)
    PPOTrainer(compose_config("train", [*tiny, f"run_dir={tmp_path / 'b'}"])).train()
    for name in ("step_reward", "episodes", "loss_objective", "loss_critic"):
        (steps_a, values_a), (steps_b, values_b) = (read_scalar(tmp_path / run, f"train/{name}") for run in ("a", "b"))
        np.testing.assert_array_equal(steps_a, [8, 16, 24, 32])
        np.testing.assert_array_equal(steps_b, steps_a)
        np.testing.assert_array_equal(values_b, values_a, err_msg=name)
    assert isinstance(make_env(straight.cfg, num_envs=1, seed=0, episode_steps=1).base_env, WarpTrajFollowEnv)


# ---- block pushing ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def warp_block() -> WarpBlockEnv:
    return WarpBlockEnv(N, device=DEVICE, seed=4)


def toward_the_block(td):
    """The scripted VICES action towards the block centre (the hand lands on the block and pushes it)."""
    return vices_toward(td, td["observation"][:, 7:10].double())


def test_block_specs_and_scenes(warp_block: WarpBlockEnv) -> None:
    assert_specs_match(warp_block, BlockEnv(N, seed=0))
    warp_block.set_seed(9)
    warp_block.reset()
    start, goal = warp_block.block_start, warp_block.goal_position
    x0, x1, y0, y1 = block_task.BLOCK_START_REGION
    gx0, gx1, gy0, gy1 = block_task.GOAL_REGION
    assert ((start[:, 0] >= x0) & (start[:, 0] <= x1) & (start[:, 1] >= y0) & (start[:, 1] <= y1)).all()
    assert ((goal[:, 0] >= gx0) & (goal[:, 0] <= gx1) & (goal[:, 1] >= gy0) & (goal[:, 1] <= gy1)).all()
    gap = (goal - start).norm(dim=-1)
    assert ((gap >= block_task.GOAL_DISTANCE[0] - 1e-6) & (gap <= block_task.GOAL_DISTANCE[1] + 1e-6)).all()
    torch.testing.assert_close(warp_block.block_position, start, rtol=0, atol=1e-5)  # the block rests where it was put
    with pytest.raises(ValueError, match="'eval_obstacles'"):
        WarpBlockEnv(1, device=DEVICE, eval_obstacles=True)


def test_block_pushing_matches_mujoco_c(warp_block: WarpBlockEnv) -> None:
    """Until the hand touches the block, the arm moves as in the C env (float32 noise); while it pushes, the block's
    path, the reward and the (absent) collisions agree within what the contact sets allow.

    MuJoCo Warp's box collision gives the cube on the table other contact points than MuJoCo C's (measured in this
    scene: C 2–4 table contacts per world, MuJoCo Warp 0–4), and a pushed cube's motion is sensitive to them (C
    against itself with ``q`` moved by 1e-6 rad already differs by 1e-2 rad after 30 agent steps of pushing).
    Measured here: the block's displacement within 6 mm of 26–30 cm, the episode rewards within 2 %."""
    c_env = BlockEnv(N, seed=6, dtype=torch.float64)
    c_agent, w_agent = controlled_env(c_env, "vices", ticks=5), controlled_env(warp_block, "vices", ticks=5)
    td_c, td_w = c_agent.reset(), w_agent.reset()
    ids = torch.arange(N)
    warp_block.set_task(ids, torch.as_tensor(c_env.block_start), torch.as_tensor(c_env.goal_position))
    warp_block.set_arm_state(ids, torch.as_tensor(c_env.arm.q), torch.as_tensor(c_env.arm.qd))
    td_w = warp_block.current_state().update({("controller", "clipped_fraction"): td_w["controller", "clipped_fraction"]})
    rc = c_agent.rollout(30, toward_the_block, break_when_any_done=False, auto_reset=False, tensordict=td_c)
    rw = w_agent.rollout(30, toward_the_block, break_when_any_done=False, auto_reset=False, tensordict=td_w).cpu()
    assert not rc["next", "done"].any() and not rw["next", "done"].any()
    block_c = rc["next", "observation"][..., 10:13] - rc["observation"][:, :1, 10:13]  # goal − block moves with the block
    block_w = rw["next", "observation"][..., 10:13].double() - rw["observation"][:, :1, 10:13].double()
    untouched = (block_c.norm(dim=-1) < 1e-4).cumprod(dim=1).bool()  # the agent steps before the block first moves
    assert untouched[:, 0].all() and not untouched[:, -1].all(), "the hand must push a block"
    q_c, q_w = rc["next", "robot", "q"], rw["next", "robot", "q"].double()
    assert (q_c - q_w).abs()[untouched].max() < 1e-4
    torch.testing.assert_close(block_w[:, -1].norm(dim=-1), block_c[:, -1].norm(dim=-1), rtol=0, atol=0.015)
    torch.testing.assert_close(rw["next", "reward"].double().sum((1, 2)), rc["next", "reward"].sum((1, 2)), rtol=0.05, atol=1e-3)
    for key in ("collision", "collision_count"):  # the hand on the block is an allowed contact on both
        assert not rc["next", "safety", key].any() and not rw["next", "safety", key].any(), key


def test_block_observes_joint_limits_as_the_c_env() -> None:
    """``observe_joint_limits`` on MuJoCo Warp: 16 entries, the last 3 the limited joints' distances to their limits
    from the world's own ``q`` (the C env's :func:`envs.safety.joint_limit_distances`, float32)."""
    env = WarpBlockEnv(2, device=DEVICE, seed=5, observe_joint_limits=True)
    assert env.observation_spec["observation"].shape[-1] == block_task.BLOCK_OBS_DIM + 3
    td = env.reset()
    td["action"] = td["robot", "bias"].clone()
    td = env.step(td)["next"]
    q = td["robot", "q"].double().cpu().numpy()
    expected = joint_limit_distances(q, env.robot)
    np.testing.assert_allclose(td["observation"][:, block_task.BLOCK_OBS_DIM :].double().cpu().numpy(), expected, rtol=0, atol=1e-5)


def test_block_progress_term_as_the_c_env(warp_block: WarpBlockEnv) -> None:
    """``c2g_progress``: the block dropped 5 cm above its goal falls towards it; per tick the reward exceeds eq. 7's by
    ``w`` times the distance gained (MuJoCo Warp's own distances, float32), as in the C env."""
    w, plain = 100.0, warp_block.reward_config
    warp_block.reset()
    ids = torch.arange(N)
    goal = warp_block.goal_position.clone()
    warp_block.set_task(ids, goal + torch.tensor([0.0, 0.0, 0.05], device=goal.device), goal)
    try:
        warp_block.reward_config = dataclasses.replace(plain, c2g_progress=w)
        last, gained = torch.full((N,), 0.05, dtype=torch.float64), torch.zeros(N, dtype=torch.float64)
        for _ in range(6):
            td = warp_block.current_state()
            td["action"] = td["robot", "bias"].clone()
            reward = warp_block.step(td)["next", "reward"][:, 0].double().cpu()
            d_h2c, d_c2g = (d.double().cpu() for d in warp_block.distances())
            eq7 = torch.as_tensor(block_task.block_reward(d_h2c.numpy(), d_c2g.numpy())) / warp_block.ticks_per_agent_step
            torch.testing.assert_close(reward - eq7, w * (last - d_c2g), rtol=0, atol=2e-4)
            gained += last - d_c2g
            last = d_c2g
        assert (gained > 0.005).all()  # the blocks fell
    finally:
        warp_block.reward_config = plain


def test_block_joint_band_charge_as_the_c_env(warp_block: WarpBlockEnv) -> None:
    """``joint_band_penalty``: per tick the reward is eq. 7's less ``w Σ_j max(0, 1 − d_j / band) / T`` from the world's
    own ``q`` (the C env's :func:`envs.block.joint_band_charge` over :func:`envs.safety.joint_limit_distances`)."""
    w, band, plain = 4.0, 1.5, warp_block.reward_config
    warp_block.reset()
    try:
        warp_block.reward_config = dataclasses.replace(plain, joint_band_penalty=w, joint_band=band)
        for _ in range(3):
            td = warp_block.current_state()
            td["action"] = td["robot", "bias"].clone()
            out = warp_block.step(td)["next"]
            reward = out["reward"][:, 0].double().cpu()
            d_h2c, d_c2g = (d.double().cpu() for d in warp_block.distances())
            eq7 = torch.as_tensor(block_task.block_reward(d_h2c.numpy(), d_c2g.numpy())) / warp_block.ticks_per_agent_step
            depth = block_task.joint_band_charge(joint_limit_distances(out["robot", "q"].double().cpu().numpy(), warp_block.robot), band)
            charge = torch.as_tensor(-w * depth / warp_block.ticks_per_agent_step)
            assert (charge < -0.05).all()
            torch.testing.assert_close(reward - eq7, charge, rtol=0, atol=2e-4)
    finally:
        warp_block.reward_config = plain


# ---- door opening ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def warp_door() -> WarpDoorEnv:
    return WarpDoorEnv(N, device=DEVICE, seed=4)


def toward_the_handle(td):
    """The scripted VICES action towards the handle (observation 13–16)."""
    obs = td["observation"].double()
    return vices_toward(td, obs[:, 13:16] - obs[:, 0:3])


def test_door_specs(warp_door: WarpDoorEnv) -> None:
    assert_specs_match(warp_door, DoorEnv(N, seed=0))
    with pytest.raises(ValueError, match="'eval_obstacles'"):
        WarpDoorEnv(1, device=DEVICE, eval_obstacles=True)


def test_door_reaching_matches_mujoco_c(warp_door: WarpDoorEnv) -> None:
    """The hand driven at the handle: the same arm motion, rewards, planes and events as the C env until the door moves."""
    c_env = DoorEnv(N, seed=6, dtype=torch.float64)
    c_agent, w_agent = controlled_env(c_env, "vices", ticks=5), controlled_env(warp_door, "vices", ticks=5)
    td_c, td_w = c_agent.reset(), w_agent.reset()
    warp_door.set_arm_state(torch.arange(N), torch.as_tensor(c_env.arm.q), torch.as_tensor(c_env.arm.qd))
    td_w = warp_door.current_state().update({("controller", "clipped_fraction"): td_w["controller", "clipped_fraction"]})
    rc = c_agent.rollout(20, toward_the_handle, break_when_any_done=False, auto_reset=False, tensordict=td_c)
    rw = w_agent.rollout(20, toward_the_handle, break_when_any_done=False, auto_reset=False, tensordict=td_w).cpu()
    closed = (rc["next", "observation"][..., 16].abs() < 1e-5).cumprod(dim=1).bool() & until_first_done(rc)
    assert closed[:, :10].all()
    assert ((rc["next", "observation"][:, 9, 0:3] - rc["observation"][:, 0, 0:3]).norm(dim=-1) > 0.05).all()  # the hand moved
    for key, tolerance in ((("robot", "q"), 1e-4), ("observation", 1e-3), ("obstacles", 1e-4)):
        for leaf in [key] if key != "obstacles" else [("obstacles", k) for k in ("plane_points", "plane_normals", "plane_hand_contact")]:
            assert (rc["next", leaf].double()[closed] - rw["next", leaf].double()[closed]).abs().max() < tolerance, leaf
    torch.testing.assert_close(rw["next", "reward"].double()[closed], rc["next", "reward"][closed], rtol=1e-4, atol=1e-4)
    for key in ("collision", "collision_count", "collision_geoms", "joint_limit"):
        assert torch.equal(rc["next", "safety", key][closed], rw["next", "safety", key][closed]), key


@pytest.mark.parametrize("angle, velocity, depth", [(0.6, 0.4, 0.0), (1.2, 0.0, 0.0), (0.6, 0.4, 0.05)])
def test_an_opened_door_turns_the_plane_and_pays_as_on_c(warp_door: WarpDoorEnv, angle: float, velocity: float, depth: float) -> None:
    """The hinge put at ``angle`` / ``velocity`` by hand in both envs: the panel plane's normal and angular velocity,
    the reach (with its target ``depth`` behind the grip), progress and speed terms and (open and still) the success
    bonus and termination after one tick agree."""
    c_env = DoorEnv(N, seed=2, dtype=torch.float64, reach_depth=depth)
    c_env.reset()
    default_config = warp_door.reward_config
    warp_door.reward_config = c_env.reward_config
    for d in c_env.datas:
        d.qpos[c_env._hinge_qpos], d.qvel[c_env._hinge_dof] = angle, velocity
    c_env.refresh()
    warp_door.reset()
    ids = torch.arange(N)
    warp_door.set_arm_state(ids, torch.as_tensor(c_env.arm.q), torch.as_tensor(c_env.arm.qd))
    warp_door.set_hinge(ids, torch.full((N,), angle), torch.full((N,), velocity))
    out_c = c_env.step(c_env.current_state().set("action", c_env.current_state()["robot", "bias"]))["next"]
    state_w = warp_door.current_state()
    try:
        out_w = warp_door.step(state_w.set("action", state_w["robot", "bias"]))["next"].cpu()
    finally:
        warp_door.reward_config = default_config
    if depth:  # the reach term differs from the grip-centred one by more than the reward's tolerance below
        config = c_env.reward_config
        centred = np.linalg.norm(c_env.arm.ee_position - c_env.handle_position, axis=1)
        gain = config.reach * (np.tanh(config.reach_scale * centred) - np.tanh(config.reach_scale * c_env.handle_distance()))
        assert (np.abs(gain) / c_env.ticks_per_agent_step > 2e-3).all(), gain
    for leaf in ("plane_normals", "plane_angular_velocities", "plane_hand_contact"):
        torch.testing.assert_close(out_w["obstacles", leaf].double(), out_c["obstacles", leaf], rtol=0, atol=1e-4)
    assert (out_c["obstacles", "plane_normals"][:, 1, 0] - (-math.cos(angle))).abs().max() < 0.02  # it turned
    torch.testing.assert_close(out_w["reward"].double(), out_c["reward"], rtol=1e-4, atol=1e-3)
    assert torch.equal(out_w["terminated"], out_c["terminated"])
    bonus = out_c["reward"][:, 0] > c_env.reward_config.success / 2  # the success bonus was paid
    assert bonus.any() == (velocity == 0.0) and torch.equal(bonus, out_c["terminated"][:, 0] & ~out_c["safety", "collision"][:, 0])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")
def test_cuda_graph_ticks_equal_eager_ticks() -> None:
    """``cuda_graph=True`` replays the tick's captured kernels: the same states, events and rewards as eager ticks."""
    envs = [WarpTrajFollowEnv(64, device="cuda:0", seed=1, eval_obstacles=True, cuda_graph=graph) for graph in (False, True)]
    outs = []
    for env in envs:
        td = env.reset()
        for _ in range(12):  # the second tick is captured, the rest replayed
            td = env.step(td.set("action", td["robot", "bias"] * 1.1))["next"]
        outs.append(td)
    assert envs[1]._tick_graph is not None
    for key in (("robot", "q"), ("robot", "qd"), "reward", ("safety", "collision_count")):
        torch.testing.assert_close(outs[1][key], outs[0][key], rtol=1e-5, atol=1e-5)
