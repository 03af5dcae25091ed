"""Door-opening and block-pushing tasks (envs/door.py, envs/block.py): scenes, RMP planes, rewards,
observations, evaluation-obstacle samplers and scripted solvability, checked against hand
calculations and MuJoCo itself (geom distances, contacts, frames)."""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
import pytest
from scripted_plans import block_push_line, hook_on_arc, smooth_step_targets
from single_data import allowed_contact_pairs, block_state, door_hinge_state, door_observation_from_data, door_planes, set_obstacles

from envs import block as B
from envs import door as D
from envs import workcell as W
from rmp_torch.robots import jaco2

ROBOT = jaco2()
N_SEEDS = 500
DOF = ROBOT.dof


@pytest.fixture(scope="module")
def door_model() -> mujoco.MjModel:
    return D.build_door_spec(ROBOT).compile()


@pytest.fixture(scope="module")
def block_model() -> mujoco.MjModel:
    return B.build_block_spec(ROBOT).compile()


def robot_geoms(model: mujoco.MjModel) -> set[int]:
    """Geom ids on the robot's bodies (base and links)."""
    bodies = {model.body(name).id for name in (ROBOT.base_body, *ROBOT.link_names)}
    return {g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies}


def home_data(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:DOF] = ROBOT.home
    mujoco.mj_forward(model, data)
    return data


def forbidden_contacts(model: mujoco.MjModel, data: mujoco.MjData, task_geoms: frozenset[str]) -> list[tuple[str, str]]:
    """Contacts of a robot geom with anything, except the hand touching a task geom."""
    robot = robot_geoms(model)
    allowed = {frozenset(p) for p in allowed_contact_pairs(model, task_geoms)}
    out = []
    for c in data.contact[: data.ncon]:
        pair = (int(c.geom1), int(c.geom2))
        if (pair[0] in robot or pair[1] in robot) and frozenset(pair) not in allowed:
            out.append((model.geom(pair[0]).name, model.geom(pair[1]).name))
    return out


def geom_distance(model: mujoco.MjModel, data: mujoco.MjData, g1: int, g2: int) -> float:
    """MuJoCo's signed distance between two geoms (works for static pairs that collision detection skips)."""
    return float(mujoco.mj_geomDistance(model, data, g1, g2, 10.0, None))


# ---- scenes ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("task", ["door", "block"])
def test_scene_compiles_home_is_collision_free(task: str, door_model: mujoco.MjModel, block_model: mujoco.MjModel) -> None:
    model = door_model if task == "door" else block_model
    task_geoms = D.DOOR_TASK_GEOMS if task == "door" else B.BLOCK_TASK_GEOMS
    assert model.opt.timestep == pytest.approx(0.002)
    assert model.nu == DOF and model.njnt >= DOF + 1
    for name in ("table", "floor", "pedestal", *W.OBSTACLE_GEOMS, *task_geoms):
        model.geom(name)  # KeyError if missing
    data = home_data(model)
    assert forbidden_contacts(model, data, frozenset()) == []  # not even the hand touches anything
    # after a second of gravity-compensated holding (block settling on the table) still nothing
    for _ in range(500):
        data.ctrl[:DOF] = data.qfrc_bias[:DOF]
        mujoco.mj_step(model, data)
    assert forbidden_contacts(model, data, frozenset()) == []
    np.testing.assert_allclose(data.qpos[:DOF], ROBOT.home, atol=2e-3)
    # the arm keeps clear of every scene geom by > 3 cm at home, and the base sits just above its
    # pedestal (static geoms included: MuJoCo skips static-static pairs in collision detection, so
    # measure distances)
    data = home_data(model)
    pedestal = model.geom("pedestal").id
    scene = set(range(model.ngeom)) - robot_geoms(model) - {pedestal}
    assert min(geom_distance(model, data, r, s) for r in robot_geoms(model) for s in scene) > 0.03
    assert 0.0 < geom_distance(model, data, model.geom("base_geom").id, pedestal) < 0.01


@pytest.mark.parametrize("task", ["door", "block"])
def test_obstacle_slots_are_parked_mocap_and_collide_with_the_arm(
    task: str, door_model: mujoco.MjModel, block_model: mujoco.MjModel
) -> None:
    model = door_model if task == "door" else block_model
    for body, geom in zip(W.OBSTACLE_BODIES, W.OBSTACLE_GEOMS):
        assert model.body_mocapid[model.body(body).id] >= 0
        assert model.geom(geom).size[0] == pytest.approx(0.05)
    a, b = mujoco.MjData(model), mujoco.MjData(model)
    for data in (a, b):
        data.qpos[:DOF] = ROBOT.home
    mujoco.mj_forward(model, a)
    hand_pos = a.geom("hand_geom").xpos.copy()
    np.testing.assert_allclose(a.geom(W.OBSTACLE_GEOMS[0]).xpos, W.OBSTACLE_PARK)
    # one MjData gets a sphere on the hand, the other keeps its slots parked
    set_obstacles(model, a, hand_pos[None])
    mujoco.mj_forward(model, a)
    mujoco.mj_forward(model, b)
    hits = forbidden_contacts(model, a, frozenset())
    assert ("hand_geom", W.OBSTACLE_GEOMS[0]) in hits or (W.OBSTACLE_GEOMS[0], "hand_geom") in hits
    assert forbidden_contacts(model, b, frozenset()) == []
    np.testing.assert_allclose(b.geom(W.OBSTACLE_GEOMS[0]).xpos, W.OBSTACLE_PARK)
    with pytest.raises(ValueError, match="centres"):
        set_obstacles(model, a, np.zeros((3, 3)))


# ---- rewards --------------------------------------------------------------------------------------


def test_door_reward_matches_hand_calculation() -> None:
    angle = np.array([0.0, 0.52, 1.10, 1.10, 1.04, -0.01])
    speed = np.array([0.0, -0.1, 0.01, 0.2, 0.0, 0.0])
    dist = np.array([0.0, 0.1, 0.2, 0.2, 1.0, 0.0])
    expected = np.array(
        [
            0.5,  # 0.5 (1 − tanh 0), closed and still
            14.354343693774204,  # 0.5 (1 − tanh 0.3) + 30 · 0.52/1.04 − 10 · 0.1 = 0.3543437 + 15 − 1
            530.131475216501,  # 0.5 (1 − tanh 0.6) + 30 − 0.1 + 500 (open, |θ̇| < 0.05)
            28.231475216500982,  # same angle, but moving at 0.2 rad/s: no bonus, −2
            530.0024726231567,  # exactly at 1.04 rad: 0.5 (1 − tanh 3) + 30 + 500
            0.5,  # a slightly negative angle gives no negative progress
        ]
    )
    np.testing.assert_allclose(D.door_reward(angle, speed, dist), expected, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(D.door_success(angle, speed), [False, False, True, False, True, False])
    with pytest.raises(ValueError, match="speed"):
        D.DoorReward(speed=-1.0)
    with pytest.raises(ValueError, match="open_angle"):
        D.DoorReward(open_angle=2.0)


def test_block_reward_matches_eq7_and_validates_ordering() -> None:
    d_h2c = np.array([0.0, 0.05, 0.0])
    d_c2g = np.array([0.0, 0.10, 1.0])
    # r_h2c (1 − tanh 20 d_h2c) + r_c2g (1 − tanh 20 d_c2g), r_h2c = 1, r_c2g = 5
    expected = np.array([6.0, (1 - 0.7615941559557649) + 5 * (1 - 0.9640275800758169), 1.0])
    np.testing.assert_allclose(B.block_reward(d_h2c, d_c2g), expected, atol=1e-12)
    assert B.block_reward(0.02, 0.0, r_h2c=0.5, r_c2g=2.0) == pytest.approx(0.5 * (1 - 0.3799489622552249) + 2.0, abs=1e-12)
    cfg = B.BlockReward()
    assert cfg.r_c2g > cfg.r_h2c
    with pytest.raises(ValueError, match="r_c2g"):
        B.block_reward(d_h2c, d_c2g, r_h2c=5.0, r_c2g=1.0)
    with pytest.raises(ValueError, match="r_c2g"):
        B.BlockReward(r_h2c=2.0, r_c2g=2.0)
    with pytest.raises(ValueError, match="r_h2c"):
        B.BlockReward(r_h2c=-1.0)


# ---- observations ---------------------------------------------------------------------------------


def test_door_observation_layout_against_mujoco(door_model: mujoco.MjModel) -> None:
    model = door_model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    data.qpos[:DOF] = np.asarray(ROBOT.home) + rng.uniform(-0.2, 0.2, DOF)
    data.qpos[DOF] = 0.4
    data.qvel[: DOF + 1] = rng.normal(0, 0.5, DOF + 1)
    mujoco.mj_forward(model, data)
    obs = door_observation_from_data(model, data)
    assert obs.shape == (D.DOOR_OBS_DIM,)
    lay = D.DOOR_OBS_LAYOUT
    site = model.site("ee_site").id
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, site)
    np.testing.assert_allclose(obs[lay["ee_pos"]], data.site_xpos[site])
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, obs[lay["ee_quat"]])
    np.testing.assert_allclose(rot, data.site_xmat[site], atol=1e-12)
    np.testing.assert_allclose(obs[lay["ee_linvel"]], jacp @ data.qvel, atol=1e-12)
    np.testing.assert_allclose(obs[lay["ee_angvel"]], jacr @ data.qvel, atol=1e-12)
    np.testing.assert_allclose(obs[lay["handle_pos"]], data.site("handle_site").xpos)
    assert obs[lay["hinge_angle"]][0] == 0.4 and obs[lay["hinge_velocity"]][0] == data.qvel[DOF]
    # batched form: rows are independent
    batch = D.door_observation(
        *(np.stack([obs[lay[k]], obs[lay[k]] + 1]) for k in ("ee_pos", "ee_quat", "ee_linvel", "ee_angvel", "handle_pos")),
        [0.4, 1.4],
        [data.qvel[DOF], 1.0],
    )
    np.testing.assert_allclose(batch[0], obs)
    assert batch.shape == (2, D.DOOR_OBS_DIM) and batch[1, 16] == 1.4


def test_block_observation_layout_against_mujoco(block_model: mujoco.MjModel) -> None:
    model = block_model
    data = home_data(model)
    B.set_block_task(model, data, np.array([0.5, 0.1, B.BLOCK_Z]), np.array([0.4, -0.05, B.BLOCK_Z]))
    mujoco.mj_forward(model, data)
    state = block_state(model, data)
    obs = B.block_observation(*(state[k][None] for k in ("ee_pos", "ee_quat", "block_pos", "goal_pos")))[0]
    lay = B.BLOCK_OBS_LAYOUT
    assert obs.shape == (B.BLOCK_OBS_DIM,)
    ee = data.site("ee_site").xpos
    np.testing.assert_allclose(obs[lay["hand_to_block"]], np.array([0.5, 0.1, B.BLOCK_Z]) - ee)
    np.testing.assert_allclose(obs[lay["block_to_goal"]], [-0.1, -0.15, 0.0], atol=1e-12)
    np.testing.assert_allclose(data.site("goal_site").xpos, [0.4, -0.05, B.BLOCK_Z])
    assert state["d_c2g"] == pytest.approx(np.hypot(0.1, 0.15))


# ---- planes ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("angle", [0.0, 0.3, 0.8, 1.3, np.pi / 2])
def test_door_planes_follow_the_panel(angle: float, door_model: mujoco.MjModel) -> None:
    model = door_model
    data = home_data(model)
    data.qpos[DOF] = angle
    points, normals = door_planes(model, data)  # before mj_forward: reads qpos only
    mujoco.mj_forward(model, data)
    assert points.shape == normals.shape == (2, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    # table: the top face of the table geom, normal up
    table = data.geom("table")
    assert points[0, 2] == pytest.approx(table.xpos[2] + model.geom("table").size[2])
    np.testing.assert_allclose(normals[0], [0, 0, 1])
    # panel: the normal is minus the panel geom's x axis (which points through the panel, away from the robot)
    panel = data.geom("door_panel")
    axes = panel.xmat.reshape(3, 3)
    np.testing.assert_allclose(normals[1], -axes[:, 0], atol=1e-12)
    half = model.geom("door_panel").size
    front = panel.xpos - half[0] * axes[:, 0]
    for corner in (front + half[1] * axes[:, 1] + half[2] * axes[:, 2], front - half[1] * axes[:, 1] - half[2] * axes[:, 2]):
        assert normals[1] @ (corner - points[1]) == pytest.approx(0.0, abs=1e-12)  # the front face lies in the plane
    assert normals[1] @ (panel.xpos - points[1]) == pytest.approx(-half[0])  # the panel is behind it
    # the robot (its base, and the EE at home) is on the free side of both planes
    for p in (data.body("base").xpos + [0, 0, 0.1], data.site("ee_site").xpos, data.site("handle_site").xpos):
        assert np.all(np.einsum("ij,ij->i", normals, p - points) > 0)
    # batched form agrees
    bp, bn = D.door_planes_from_angle(np.array([angle, 0.0]))
    np.testing.assert_allclose(bp[0], points)
    np.testing.assert_allclose(bn[0], normals)
    np.testing.assert_allclose(bn[1, 1], [-1, 0, 0], atol=1e-15)


def test_block_plane_is_the_table_top(block_model: mujoco.MjModel) -> None:
    points, normals = B.block_planes()
    data = home_data(block_model)
    assert points[0, 2] == pytest.approx(data.geom("table").xpos[2] + block_model.geom("table").size[2])
    np.testing.assert_allclose(normals, [[0, 0, 1]])


# ---- samplers -------------------------------------------------------------------------------------


def test_door_obstacles_respect_constraints(door_model: mujoco.MjModel) -> None:
    model = door_model
    data = home_data(model)
    r = W.OBSTACLE_RADIUS
    obstacles = [model.geom(g).id for g in W.OBSTACLE_GEOMS]
    door_geoms = [model.geom(g).id for g in ("door_panel", "door_handle", "door_handle_grip")]
    static = [model.geom(g).id for g in ("table", "door_frame", "pedestal", "floor")]
    arm = sorted(robot_geoms(model))
    angles = np.arange(0.0, np.pi / 2 + 1e-9, 0.02)
    # handle positions over the swing, from MuJoCo
    handle_path = []
    for a in angles:
        data.qpos[DOF] = a
        mujoco.mj_kinematics(model, data)
        handle_path.append(data.site("handle_site").xpos.copy())
    handle_path = np.array(handle_path)
    lo, hi = D.DOOR_OBSTACLE_VOLUME
    samples = np.array([D.sample_door_obstacles(np.random.default_rng(seed)) for seed in range(N_SEEDS)])
    assert samples.shape == (N_SEEDS, 2, 3)
    assert np.all(samples >= lo) and np.all(samples <= hi)
    assert np.all(np.linalg.norm(samples[:, 0] - samples[:, 1], axis=-1) >= 2 * r)
    # clear of the handle's path by more than the hand's radius (4.5 cm)
    d_path = np.linalg.norm(samples[:, :, None] - handle_path[None, None], axis=-1).min(-1)
    assert d_path.min() > r + 0.045
    # clear of the swinging door (MuJoCo's geom distances at 0.02 rad steps; a door point moves
    # at most 0.47 m · 0.01 rad ≈ 5 mm between steps), of the table, post and pedestal, and of the arm at home
    min_door = np.inf
    for a in angles:
        data.qpos[DOF] = a
        data.qpos[:DOF] = ROBOT.home
        for centres in samples:
            set_obstacles(model, data, centres)
            mujoco.mj_kinematics(model, data)
            for o in obstacles:
                min_door = min(min_door, *(geom_distance(model, data, o, g) for g in door_geoms))
                if a == 0.0:
                    assert min(geom_distance(model, data, o, g) for g in static) > 0.02
                    assert min(geom_distance(model, data, o, g) for g in arm) > 0.02
    assert min_door > 0.02
    # determinism: the same seed gives the same scene, another seed another
    np.testing.assert_array_equal(D.sample_door_obstacles(np.random.default_rng(7)), samples[7])
    assert not np.allclose(samples[7], samples[8])


def test_block_task_and_obstacles_respect_constraints(block_model: mujoco.MjModel) -> None:
    model = block_model
    data = home_data(model)
    r = W.OBSTACLE_RADIUS
    obstacles = [model.geom(g).id for g in W.OBSTACLE_GEOMS]
    block_geom, table = model.geom("block_geom").id, model.geom("table").id
    arm = sorted(robot_geoms(model))
    x0, x1, y0, y1 = W.TABLE_EXTENT
    lo, hi = B.BLOCK_OBSTACLE_VOLUME
    for seed in range(N_SEEDS):
        rng = np.random.default_rng(seed)
        start, goal = B.sample_block_task(rng)
        centres = B.sample_block_obstacles(rng, start, goal)
        # block and goal rest on the table top, inside the table, 10–20 cm apart
        for p in (start, goal):
            assert p[2] == pytest.approx(W.TABLE_TOP_Z + 0.025)
            assert x0 + 0.1 < p[0] < x1 - 0.1 and y0 + 0.1 < p[1] < y1 - 0.1
            assert np.hypot(*p[:2]) < 0.75  # within the arm's reach of the base axis
        assert 0.10 <= np.linalg.norm(goal - start) <= 0.20
        assert centres.shape == (2, 3) and np.all(centres >= lo) and np.all(centres <= hi)
        assert np.linalg.norm(centres[0] - centres[1]) >= 2 * r
        # clear of the straight path block → goal: a capsule of the block's circumradius + the sphere's
        ab = goal - start
        t = np.clip((centres - start) @ ab / (ab @ ab), 0, 1)
        d_seg = np.linalg.norm(centres - (start + t[:, None] * ab), axis=-1)
        assert d_seg.min() > r + np.sqrt(3) * 0.025 + 0.02
        # MuJoCo: spheres above the table, clear of the arm at home and of the block at start and goal
        set_obstacles(model, data, centres)
        for p in (start, goal):
            B.set_block_task(model, data, p, goal)
            mujoco.mj_kinematics(model, data)
            for o in obstacles:
                assert geom_distance(model, data, o, block_geom) > 0.02
        for o in obstacles:
            assert geom_distance(model, data, o, table) > 0.02
            if seed % 10 == 0:  # the arm check is the slow one; every 10th seed
                assert min(geom_distance(model, data, o, g) for g in arm) > 0.02
    a = np.random.default_rng(3)
    b = np.random.default_rng(3)
    task_a, task_b = B.sample_block_task(a), B.sample_block_task(b)
    np.testing.assert_array_equal(task_a, task_b)
    np.testing.assert_array_equal(B.sample_block_obstacles(a, *task_a), B.sample_block_obstacles(b, *task_b))


# ---- solvability: a scripted Jacobian-transpose controller ------------------------------------------

KP, KR, M_EFF, ROT_INERTIA, JOINT_DAMPING = 1000.0, 50.0, 2.0, 0.05, 0.5


def scripted_torque(model: mujoco.MjModel, data: mujoco.MjData, target: np.ndarray, target_rot: np.ndarray) -> np.ndarray:
    """``τ = Jᵀ (K (x* − x) − D ẋ) + qfrc_bias − c q̇`` on the EE pose, clipped to the torque limits.

    ``x* − x`` is the position error and the VICES orientation error ``½ Σ r_i × r*_i``; ``D`` damps
    critically for ~2 kg (position) and ~0.05 kg·m² (rotation) of apparent inertia.
    """
    site = model.site(ROBOT.ee_site).id
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, site)
    jac = np.vstack([jacp, jacr])[:, :DOF]
    rot = data.site_xmat[site].reshape(3, 3)
    e_rot = 0.5 * np.cross(rot.T, target_rot.T).sum(axis=0)
    vel = jac @ data.qvel[:DOF]
    wrench = np.concatenate(
        [KP * (target - data.site_xpos[site]) - 2 * np.sqrt(KP * M_EFF) * vel[:3], KR * e_rot - 2 * np.sqrt(KR * ROT_INERTIA) * vel[3:]]
    )
    tau = jac.T @ wrench + data.qfrc_bias[:DOF] - JOINT_DAMPING * data.qvel[:DOF]
    return np.clip(tau, -ROBOT.torque_limits, ROBOT.torque_limits)


class Monitor:
    """Collects forbidden robot contacts and the smallest margin of a limited joint to its limit (rad)."""

    def __init__(self, model: mujoco.MjModel, task_geoms: frozenset[str]) -> None:
        self.model, self.task_geoms = model, task_geoms
        self.bad: set[tuple[str, str]] = set()
        self.margin = np.inf

    def __call__(self, data: mujoco.MjData) -> None:
        if data.ncon:
            self.bad.update(forbidden_contacts(self.model, data, self.task_geoms))
        q = data.qpos[:DOF][ROBOT.limited]
        self.margin = min(
            self.margin, float(np.min(np.minimum(q - ROBOT.joint_lower[ROBOT.limited], ROBOT.joint_upper[ROBOT.limited] - q)))
        )


def follow(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    waypoints: list[np.ndarray],
    durations: list[float],
    monitor: Callable[[mujoco.MjData], None],
    hold: float = 0.0,
) -> None:
    """Track straight (smooth-step timed) segments from the current EE position through ``waypoints``, keeping
    the current EE orientation; then hold the last one for ``hold`` s."""
    site = model.site(ROBOT.ee_site).id
    mujoco.mj_forward(model, data)
    rot = data.site_xmat[site].reshape(3, 3).copy()
    start = data.site_xpos[site].copy()
    for target in smooth_step_targets(start, waypoints, durations, model.opt.timestep):
        data.ctrl[:DOF] = scripted_torque(model, data, target, rot)
        mujoco.mj_step(model, data)
        monitor(data)
    for _ in range(int(round(hold / model.opt.timestep))):
        data.ctrl[:DOF] = scripted_torque(model, data, waypoints[-1], rot)
        mujoco.mj_step(model, data)
        monitor(data)


def test_scripted_controller_opens_the_door(door_model: mujoco.MjModel) -> None:
    model = door_model
    data = home_data(model)
    monitor = Monitor(model, D.DOOR_TASK_GEOMS)
    on_arc = hook_on_arc  # the hook (tests/scripted_plans.py), swung with the door
    above = on_arc(0.0, 0.0) + [0, 0, 0.22]
    reach = [W.BASE_POS + [0.40, -0.02, 0.30], above, on_arc(0.0, 0.0)]
    follow(model, data, reach, [0.8, 0.8, 0.8], monitor)
    assert data.qpos[DOF] == pytest.approx(0.0, abs=1e-3)  # reaching did not move the door
    t0 = data.time
    follow(model, data, [on_arc(a) for a in (0.15, 0.25, 0.35, 0.45)], [0.5] * 4, monitor)
    # (a) the door moved measurably within 2 s of pulling
    assert data.qpos[DOF] > 0.2, data.qpos[DOF]
    assert data.time - t0 == pytest.approx(2.0)
    # keep pulling to past the success angle, then let go of the motion and hold
    follow(model, data, [on_arc(a) for a in np.linspace(0.55, 1.3, 8)], [0.5] * 8, monitor, hold=1.0)
    angle, speed = door_hinge_state(model, data)
    assert angle > 1.04 and abs(speed) < 0.05
    d = np.linalg.norm(data.site("ee_site").xpos - data.site("handle_site").xpos)
    assert D.door_success(angle, speed) and D.door_reward(angle, speed, d) > 530.0
    # only the hand touched the handle; no joint came within the VICES 0.1 rad of a limit
    assert monitor.bad == set()
    assert monitor.margin > 0.1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scripted_controller_pushes_the_block(seed: int, block_model: mujoco.MjModel) -> None:
    model = block_model
    data = home_data(model)
    start, goal = B.sample_block_task(np.random.default_rng(seed))
    B.set_block_task(model, data, start, goal)
    mujoco.mj_forward(model, data)
    monitor = Monitor(model, B.BLOCK_TASK_GEOMS)
    stance, end = block_push_line(start, goal)
    d0 = np.linalg.norm(goal - start)
    r0 = B.block_reward(np.linalg.norm(start - data.site("ee_site").xpos), d0)
    follow(model, data, [W.BASE_POS + [0.40, -0.02, 0.15], stance + [0, 0, 0.12], stance, end], [0.8, 1.0, 1.0, 3.0], monitor, hold=0.5)
    state = block_state(model, data)
    assert d0 - state["d_c2g"] > 0.03, (d0, state["d_c2g"])
    assert B.block_reward(state["d_h2c"], state["d_c2g"]) > r0
    assert abs(state["block_pos"][2] - B.BLOCK_Z) < 0.005  # pushed along the table, not tipped or lifted
    assert monitor.bad == set()
    assert monitor.margin > 0.1
