"""Obstacle scenes (envs/scene_spec.py): one spec gives the model's geoms, the samplers' keep-out and the outputs.

Oracles: MuJoCo's compiled model (geom sizes, slot count) and data (the sphere geoms' world positions, contacts), the
tasks' keep-out functions evaluated by hand, closed forms of the motion laws and finite differences of the
published centres.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from envs import BlockEnv, DoorEnv, TrajFollowEnv, scene
from envs import block as B
from envs import door as D
from envs import workcell as W
from envs.scene_spec import PAPER_SCENE, SceneSpec, SceneSpecError

F64 = torch.float64


def _sphere_geoms(model: mujoco.MjModel) -> list[int]:
    """Ids of the obstacle geoms, found by name in the compiled model."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(model.ngeom)]
    return [g for g, name in enumerate(names) if name.startswith("obstacle_") and name.endswith("_geom")]


def _hold(env, td):
    """Gravity-compensating torques (the published bias), so the arm stays put while the spheres move."""
    return td.set("action", td.get(("robot", "bias")).clone())


# ---- validation -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"spheres": -1}, "spheres"),
        ({"spheres": 2.5}, "spheres"),
        ({"radius": 0.0}, "radius"),
        ({"radius": float("nan")}, "radius"),
        ({"radius": (0.06, 0.04)}, "radius"),
        ({"radius": (0.01, 0.02, 0.03)}, "radius"),
        ({"radius_seed": -3}, "radius_seed"),
        ({"volume": ((0, 0, 0), (1, -1, 1))}, "volume"),
        ({"volume": ((0, 0), (1, 1))}, "volume"),
        ({"clearance": -0.01}, "clearance"),
        ({"motion": "wobble"}, "motion"),
        ({"motion": "constant", "speed": 0.0}, "speed"),
        ({"motion": "constant", "speed": 2.0}, "speed"),  # above max_speed
        ({"motion": "sinusoidal", "amplitude": 0.2, "frequency": 1.0}, "amplitude"),  # 2π·1·0.2 = 1.26 m/s > 0.5
        ({"frequency": -1.0}, "frequency"),
        ({"direction": (0, 0, 0)}, "direction"),
        ({"max_speed": 0.0}, "max_speed"),
    ],
)
def test_bad_specs_name_the_field(kwargs, field):
    with pytest.raises(SceneSpecError, match=rf"SceneSpec\.{field} ") as info:
        SceneSpec(**kwargs)
    assert info.value.field == field


def test_unknown_field_and_peak_speed():
    with pytest.raises(SceneSpecError, match="radious"):
        SceneSpec.from_dict({"radious": 0.05})
    spec = SceneSpec(motion="sinusoidal", amplitude=0.04, frequency=1.5)
    assert math.isclose(spec.peak_speed, 2 * math.pi * 1.5 * 0.04)
    assert SceneSpec(motion="constant", speed=0.2).peak_speed == 0.2
    assert PAPER_SCENE == SceneSpec() and PAPER_SCENE.spheres == 2 and PAPER_SCENE.radius == 0.05 and not PAPER_SCENE.moving
    # the cache key ignores what does not change the scene, and tells scenes apart
    assert SceneSpec(speed=0.3).key() == PAPER_SCENE.key()
    assert SceneSpec(spheres=3).key() != PAPER_SCENE.key()
    assert SceneSpec(motion="sinusoidal").key() != SceneSpec(motion="sinusoidal", frequency=0.25).key()
    # radii of a range: drawn uniformly with the seed (a closed form), inside the range
    spec = SceneSpec(spheres=5, radius=(0.02, 0.08), radius_seed=4)
    np.testing.assert_array_equal(spec.radii(), np.random.default_rng(4).uniform(0.02, 0.08, 5))
    assert np.all((spec.radii() >= 0.02) & (spec.radii() <= 0.08))


def test_add_obstacle_slots_rejects_bad_radii():
    spec = mujoco.MjSpec()
    with pytest.raises(ValueError, match="radius"):
        scene.add_obstacle_slots(spec, 2, [0.05, -0.01])


# ---- the default is the paper's scene, bit for bit ----------------------------------------------------
def _model_bytes(model: mujoco.MjModel) -> bytes:
    buffer = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return buffer.tobytes()


#: First-reset sphere centres (m) of envs 0 and 1, seed 7, eval_obstacles=True, recorded before scenes were
#: configurable (the 2-slot, 5 cm scene that was then built in).
PINNED_CENTRES = {
    TrajFollowEnv: [
        [[0.322479, 0.204306, 0.494699], [0.303899, -0.187222, 0.426979]],
        [[0.514131, 0.168174, 0.191298], [0.443075, 0.146724, 0.3223]],
    ],
    DoorEnv: [
        [[0.478962, -0.439279, 1.006305], [0.556563, 0.079499, 1.179598]],
        [[0.54219, -0.117422, 0.888044], [0.186002, -0.208345, 1.253729]],
    ],
    BlockEnv: [
        [[0.669182, -0.02921, 1.161389], [0.518724, 0.101996, 1.070881]],
        [[0.360411, 0.219046, 1.059511], [0.449599, -0.233424, 1.119375]],
    ],
}


@pytest.mark.parametrize("cls", [TrajFollowEnv, DoorEnv, BlockEnv])
def test_default_scene_is_the_paper_scene(cls):
    """``scene=None``, ``PAPER_SCENE`` and its field mapping build the same model bytes and the same seeded rollout;
    the model holds 2 sphere geoms of radius 5 cm and the pinned first scenes are reproduced."""
    outs, models = [], []
    for spec in (None, PAPER_SCENE, PAPER_SCENE.to_dict()):
        env = cls(2, eval_obstacles=True, seed=7, scene=spec)
        models.append(_model_bytes(env.model))
        td = env.reset()
        rows = [td.get(("obstacles", "sphere_centers")).numpy().copy()]
        for _ in range(3):
            td = env.step(_hold(env, td))["next"]
            rows.append(np.concatenate([td.get("observation").numpy().ravel(), td.get("reward").numpy().ravel()]))
        outs.append(rows)
        geoms = _sphere_geoms(env.model)
        assert len(geoms) == 2 and np.all(env.model.geom_size[geoms, 0] == 0.05)
        assert env.n_spheres == 2
        assert np.all(td.get(("obstacles", "sphere_velocities")).numpy() == 0.0)
    assert models[0] == models[1] == models[2]
    for other in outs[1:]:
        for a, b in zip(outs[0], other):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(outs[0][0], PINNED_CENTRES[cls], atol=1e-6)  # float32 outputs, 6 decimals


# ---- random specs: geoms, keep-out and outputs agree ---------------------------------------------------
def _random_specs(seed: int, n: int) -> list[SceneSpec]:
    rng = np.random.default_rng(seed)
    specs = []
    for _ in range(n):
        spheres = int(rng.integers(1, 4))
        if rng.random() < 0.5:
            radius = float(rng.uniform(0.02, 0.06))
        else:
            low = float(rng.uniform(0.02, 0.04))
            radius = (low, low + float(rng.uniform(0.005, 0.03)))
        clearance = None if rng.random() < 0.5 else float(rng.uniform(0.0, 0.04))
        specs.append(SceneSpec(spheres=spheres, radius=radius, radius_seed=int(rng.integers(100)), clearance=clearance))
    return specs


def _check_outputs_match_physics(env, td, spec: SceneSpec) -> np.ndarray:
    """The compiled model's sphere geoms have the spec's count and radii, and the published radii / centres are
    MuJoCo's geom sizes / world positions (every env); returns the geoms' radii."""
    geoms = _sphere_geoms(env.model)
    assert len(geoms) == spec.spheres
    radii = env.model.geom_size[geoms, 0]
    np.testing.assert_allclose(radii, spec.radii(), rtol=0, atol=1e-15)
    obstacles = td.get("obstacles")
    np.testing.assert_allclose(obstacles.get("sphere_radii").numpy(), np.tile(radii, (env.num_envs, 1)), atol=1e-15)
    for i, data in enumerate(env.datas):
        np.testing.assert_allclose(obstacles.get("sphere_centers")[i].numpy(), data.geom_xpos[geoms], atol=1e-12)
    return radii


def _pairs_apart(centres: np.ndarray, radii: np.ndarray, gap: float) -> bool:
    return all(
        np.linalg.norm(centres[j] - centres[k]) >= radii[j] + radii[k] + gap - 1e-12
        for j in range(len(centres))
        for k in range(j + 1, len(centres))
    )


def _no_robot_sphere_contact(env) -> bool:
    geoms = set(_sphere_geoms(env.model))
    for data in env.datas:
        for c in data.contact[: data.ncon]:
            if (c.geom1 in geoms) or (c.geom2 in geoms):
                return False
    return True


@pytest.mark.parametrize("spec", _random_specs(0, 3), ids=lambda s: f"S{s.spheres}-r{s.radius}")
def test_door_scene_geoms_keep_out_and_outputs_agree(spec):
    env = DoorEnv(3, eval_obstacles=True, seed=11, scene=spec, dtype=F64)
    td = env.reset()
    radii = _check_outputs_match_physics(env, td, spec)
    clearance = spec.clearance_or(W.OBSTACLE_CLEARANCE)
    lo, hi = D.DOOR_OBSTACLE_VOLUME
    for c in td.get(("obstacles", "sphere_centers")).numpy():
        assert np.all((c >= lo) & (c <= hi))
        for k in range(spec.spheres):  # each sphere by its own radius
            assert D.door_obstacle_ok(c[k : k + 1], radii[k], clearance).all()
        assert _pairs_apart(c, radii, clearance)
    assert _no_robot_sphere_contact(env)


@pytest.mark.parametrize("spec", _random_specs(1, 3), ids=lambda s: f"S{s.spheres}-r{s.radius}")
def test_block_scene_geoms_keep_out_and_outputs_agree(spec):
    env = BlockEnv(3, eval_obstacles=True, seed=5, scene=spec, dtype=F64)
    td = env.reset()
    radii = _check_outputs_match_physics(env, td, spec)
    clearance = spec.clearance_or(W.OBSTACLE_CLEARANCE)
    centres = td.get(("obstacles", "sphere_centers")).numpy()
    for i, c in enumerate(centres):
        for k in range(spec.spheres):
            assert B.block_obstacle_ok(c[k : k + 1], env.block_start[i], env.goal_position[i], radii[k], clearance).all()
            # the table rule by hand: the sphere's bottom is `clearance` above the table top
            assert c[k, 2] - radii[k] >= W.TABLE_TOP_Z + clearance - 1e-12
        assert _pairs_apart(c, radii, clearance)
    assert _no_robot_sphere_contact(env)


@pytest.mark.parametrize("spec", _random_specs(2, 3), ids=lambda s: f"S{s.spheres}-r{s.radius}")
def test_traj_scene_geoms_keep_out_and_outputs_agree(spec):
    env = TrajFollowEnv(3, eval_obstacles=True, seed=3, scene=spec, dtype=F64)
    td = env.reset()
    radii = _check_outputs_match_physics(env, td, spec)
    centres = td.get(("obstacles", "sphere_centers")).numpy()
    for i, c in enumerate(centres):
        via = env.via_points[i]
        for k in range(spec.spheres):
            keep_out = radii[k] + env.reach_threshold + env.obstacle_margin
            assert np.all(np.linalg.norm(via - c[k], axis=-1) >= keep_out - 1e-12)
        assert _pairs_apart(c, radii, spec.clearance_or(0.0))
    assert _no_robot_sphere_contact(env)


def test_scene_volume_is_where_the_centres_are():
    volume = ((0.25, -0.30, 0.95), (0.45, 0.30, 1.20))
    env = DoorEnv(4, eval_obstacles=True, seed=2, scene=SceneSpec(spheres=2, radius=0.03, volume=volume))
    centres = env.reset().get(("obstacles", "sphere_centers")).numpy().reshape(-1, 3)
    assert np.all((centres >= np.array(volume[0])) & (centres <= np.array(volume[1])))
    # the block task's default volume starts one (smallest) radius above the table, not 5 cm
    assert B.block_obstacle_volume(0.02)[0, 2] == W.TABLE_TOP_Z + 0.02
    np.testing.assert_array_equal(B.block_obstacle_volume(), B.BLOCK_OBSTACLE_VOLUME)


def test_rejection_sample_keeps_each_slot_by_its_radius():
    radii = np.array([0.02, 0.09, 0.05])
    seen: list[float] = []

    def keep(c, r):
        seen.append(r)
        return c[:, 2] - r >= 0.5  # a floor at 0.5 m that each sphere must clear by its own radius

    centres = W.rejection_sample(np.random.default_rng(0), np.array([[0, 0, 0.4], [1, 1, 0.7]]), 3, keep, radii=radii, clearance=0.01)
    assert set(seen) <= set(radii.tolist()) and 0.09 in seen
    assert np.all(centres[:, 2] - radii >= 0.5)
    assert _pairs_apart(centres, radii, 0.01)
    with pytest.raises(RuntimeError, match="radii"):
        W.rejection_sample(np.random.default_rng(0), np.array([[0, 0, 0], [0.1, 0.1, 0.1]]), 3, lambda c, r: c[:, 0] > 2, radii=radii)


def test_infeasible_traj_scene_is_an_error_not_a_hang():
    TrajFollowEnv.MAX_SCENE_DRAWS, saved = 5, TrajFollowEnv.MAX_SCENE_DRAWS
    try:
        with pytest.raises(RuntimeError, match="scene.radius"):
            TrajFollowEnv(1, eval_obstacles=True, seed=0, scene=SceneSpec(spheres=6, radius=0.2))
    finally:
        TrajFollowEnv.MAX_SCENE_DRAWS = saved


def test_no_spheres():
    env = BlockEnv(2, eval_obstacles=True, seed=0, scene=SceneSpec(spheres=0))
    td = env.reset()
    assert _sphere_geoms(env.model) == [] and td.get(("obstacles", "sphere_centers")).shape == (2, 0, 3)


# ---- moving spheres ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "cls, spec",
    [
        (DoorEnv, SceneSpec(spheres=2, motion="sinusoidal", amplitude=0.06, frequency=1.0)),
        (BlockEnv, SceneSpec(spheres=3, radius=(0.03, 0.05), motion="constant", speed=0.2)),
        (TrajFollowEnv, SceneSpec(spheres=2, motion="sinusoidal", amplitude=0.03, frequency=2.0, direction=(1, 1, 0))),
    ],
    ids=["door-sin", "block-const", "traj-sin-dir"],
)
def test_moving_spheres_follow_their_law_and_publish_its_derivative(cls, spec):
    env = cls(2, eval_obstacles=True, seed=4, scene=spec, dtype=F64)
    td = env.reset()
    geoms = _sphere_geoms(env.model)
    h = env.substeps * env.model.opt.timestep  # one control tick, s
    centres, velocities = [td.get(("obstacles", "sphere_centers")).numpy()], [td.get(("obstacles", "sphere_velocities")).numpy()]
    ticks = 40
    for _ in range(ticks):
        td = env.step(_hold(env, td))["next"]
        centres.append(td.get(("obstacles", "sphere_centers")).numpy())
        velocities.append(td.get(("obstacles", "sphere_velocities")).numpy())
        for i, data in enumerate(env.datas):  # the physics has the spheres where they are published
            np.testing.assert_allclose(data.geom_xpos[geoms], centres[-1][i], atol=1e-12)
    c, v = np.array(centres), np.array(velocities)  # [T+1, N, S, 3]
    assert np.abs(v).max() > 0.01  # they do move
    # published velocities = central finite differences of the published centres (O(h²) for the sine)
    fd = (c[2:] - c[:-2]) / (2 * h)
    omega = 2 * math.pi * spec.frequency
    tol = 1e-9 if spec.motion == "constant" else spec.amplitude * omega**3 * h**2 / 6 * 1.01 + 1e-9
    np.testing.assert_allclose(v[1:-1], fd, rtol=0, atol=tol)
    # the closed form: displacement along one unit direction, speed within the bound
    t = np.arange(ticks + 1) * h
    disp = c - c[0]
    speed = np.linalg.norm(v, axis=-1)
    assert speed.max() <= spec.max_speed + 1e-12
    if spec.motion == "constant":
        np.testing.assert_allclose(speed, spec.speed, atol=1e-12)
        np.testing.assert_allclose(
            np.linalg.norm(disp, axis=-1), np.broadcast_to(spec.speed * t[:, None, None], disp.shape[:-1]), atol=1e-12
        )
    else:
        expected = spec.amplitude * np.abs(np.sin(omega * t))[:, None, None]
        np.testing.assert_allclose(np.linalg.norm(disp, axis=-1), np.broadcast_to(expected, disp.shape[:-1]), atol=1e-12)
    if spec.direction is not None:
        unit = np.asarray(spec.direction) / np.linalg.norm(spec.direction)
        np.testing.assert_allclose(np.cross(disp, unit), 0.0, atol=1e-12)
    # a reset starts the motion again, at t = 0, from fresh centres: full speed (cos 0 = 1 for the sine)
    td = env.reset()
    np.testing.assert_allclose(np.linalg.norm(td.get(("obstacles", "sphere_velocities")).numpy(), axis=-1), spec.peak_speed, atol=1e-12)
    assert not np.allclose(td.get(("obstacles", "sphere_centers")).numpy(), c[0])


def test_parked_moving_spheres_stay_parked():
    env = DoorEnv(2, eval_obstacles=False, seed=0, scene=SceneSpec(motion="constant", speed=0.3))
    td = env.reset()
    for _ in range(3):
        td = env.step(_hold(env, td))["next"]
    np.testing.assert_array_equal(td.get(("obstacles", "sphere_centers")).numpy(), np.tile(scene.PARKED_POSITION, (2, 2, 1)))
    assert np.all(td.get(("obstacles", "sphere_velocities")).numpy() == 0.0)


def test_samplers_default_to_the_paper_radius():
    """The sampler functions' defaults are the 5 cm spheres: explicit and default arguments draw the same centres."""
    a = D.sample_door_obstacles(np.random.default_rng(3))
    b = D.sample_door_obstacles(np.random.default_rng(3), 2, np.array([0.05, 0.05]), D.DOOR_OBSTACLE_VOLUME, W.OBSTACLE_CLEARANCE)
    np.testing.assert_array_equal(a, b)
    start, goal = B.sample_block_task(np.random.default_rng(1))
    np.testing.assert_array_equal(
        B.sample_block_obstacles(np.random.default_rng(2), start, goal),
        B.sample_block_obstacles(np.random.default_rng(2), start, goal, 2, 0.05),
    )
