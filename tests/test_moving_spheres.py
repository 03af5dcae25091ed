"""Moving spheres (``DistanceToSpheres(moving=True)``, ``build_rmp_vices_tree(moving_spheres=True)``): the rate and
curvature of a sphere distance against time differences along a trajectory of the arm and of the centre, the static
limit, the tree option, and a sphere driven into an arm at rest in MuJoCo."""

from __future__ import annotations

import functools

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from envs import scene
from envs.base import JacoBatchedEnv
from rmp_torch import DistanceToSpheres, ForwardKinematics, LinkPoints, TaskState, build_rmp_vices_tree
from rmp_torch.robots import jaco2
from rmp_torch.transforms import GOAL_KEYS, RMPVICESTransform
from rmp_torch.tree_config import PAPER_TREE_OPTIONS, RMPVICESTreeConfig, TreeConfigError

DT = torch.float64


@functools.lru_cache(maxsize=1)
def _robot():
    return jaco2()


def _points(q: torch.Tensor, qd: torch.Tensor) -> TaskState:
    """The Jaco's control points at ``q`` moving with ``qd`` (root-referred Jacobians from the FK)."""
    robot = _robot()
    cp = robot.control_points
    points = LinkPoints(torch.as_tensor(cp.link_index), torch.as_tensor(cp.local_centers), torch.as_tensor(cp.radii))
    return points(ForwardKinematics(robot)(TaskState.root(q, qd), {}), {})


def _scene(seed: int = 3) -> dict[str, torch.Tensor]:
    """A configuration, joint velocity, two sphere centres near the arm and their velocities (float64)."""
    gen = torch.Generator().manual_seed(seed)
    b, s = 2, 2
    return {
        "q": torch.as_tensor(_robot().home, dtype=DT) + 0.3 * torch.randn(b, 7, generator=gen, dtype=DT),
        "qd": torch.randn(b, 7, generator=gen, dtype=DT),
        "centers": torch.tensor([0.3, 0.0, 0.5], dtype=DT) + 0.2 * torch.randn(b, s, 3, generator=gen, dtype=DT),
        "radii": torch.tensor([[0.05, 0.08]], dtype=DT).expand(b, s).clone(),
        "velocity": 0.5 * torch.randn(b, s, 3, generator=gen, dtype=DT),
    }


def test_moving_sphere_rate_and_curvature_match_time_differences() -> None:
    """Along ``q(t) = q₀ + q̇ t`` (so ``q̈ = 0``) and ``c(t) = c₀ + ċ t`` the moving map's ``ẋ`` and its root-referred
    ``J̇q̇`` (the whole ``ẍ``) equal central differences in time of the static map's distance ``d(q(t), c(t))``."""
    sc = _scene()
    q0, qd, c0, v = sc["q"], sc["qd"], sc["centers"], sc["velocity"]
    static = DistanceToSpheres()

    def distance(t: float) -> torch.Tensor:
        return static(_points(q0 + qd * t, qd), {"sphere_centers": c0 + v * t, "sphere_radii": sc["radii"]}).x[..., 0]

    moving = DistanceToSpheres(moving=True)
    context = {"sphere_centers": c0, "sphere_radii": sc["radii"], "sphere_velocities": v}
    out = moving(_points(q0, qd), context)
    h = 1e-4
    rate = (distance(h) - distance(-h)) / (2 * h)
    second = (distance(h) - 2 * distance(0.0) + distance(-h)) / h**2
    torch.testing.assert_close(out.xd[..., 0], rate, atol=1e-7, rtol=1e-7)
    _, jdqd = out.root_jacobian()
    torch.testing.assert_close(jdqd[..., 0], second, atol=1e-4, rtol=1e-5)
    # the distance and the Jacobian are the static map's; the rate is not (the centres move at ~0.5 m/s)
    still = static(_points(q0, qd), context)
    torch.testing.assert_close(out.x, still.x)
    torch.testing.assert_close(out.root_jacobian()[0], still.root_jacobian()[0])
    assert (out.xd - still.xd).abs().max() > 0.1
    assert (jdqd - still.root_jacobian()[1]).abs().max() > 0.1


def test_moving_sphere_curvature_of_points_at_constant_velocity_is_the_relative_closed_form() -> None:
    """Points moving straight past a moving centre: ``ẍ = (‖u̇‖² − (nᵀu̇)²)/‖u‖`` with ``u̇ = ṗ − ċ`` (closed form),
    and the central second difference of ``‖p(t) − c(t)‖`` agrees."""
    gen = torch.Generator().manual_seed(5)
    b, p_count, s_count = 2, 3, 2
    p0, pd = (torch.randn(b, p_count, 3, generator=gen, dtype=DT) for _ in range(2))
    c0, v = (torch.randn(b, s_count, 3, generator=gen, dtype=DT) for _ in range(2))
    radii = torch.zeros(b, s_count, dtype=DT)

    def bank(x: torch.Tensor) -> TaskState:
        return TaskState(x=x, xd=pd, J=torch.zeros(b, p_count, 3, 1, dtype=DT), Jdqd=torch.zeros(b, p_count, 3, dtype=DT))

    out = DistanceToSpheres(moving=True)(bank(p0), {"sphere_centers": c0, "sphere_radii": radii, "sphere_velocities": v})
    u = p0[:, :, None] - c0[:, None]
    ud = pd[:, :, None] - v[:, None]
    norm = torch.linalg.vector_norm(u, dim=-1)
    radial = (u * ud).sum(-1) / norm
    closed = ((ud * ud).sum(-1) - radial**2) / norm
    torch.testing.assert_close(out.local_curvature[..., 0], closed)
    torch.testing.assert_close(out.xd.reshape(b, p_count, s_count), radial)
    h = 1e-4

    def dist(t: float) -> torch.Tensor:
        return torch.linalg.vector_norm(p0[:, :, None] + pd[:, :, None] * t - c0[:, None] - v[:, None] * t, dim=-1)

    torch.testing.assert_close(out.local_curvature[..., 0], (dist(h) - 2 * dist(0.0) + dist(-h)) / h**2, atol=1e-5, rtol=1e-5)


def test_static_spheres_give_exactly_the_static_map() -> None:
    """Zero or absent sphere velocities give the static map's outputs bit for bit, and ``moving=False`` ignores the
    velocities."""
    sc = _scene(seed=7)
    points = _points(sc["q"], sc["qd"])
    base = {"sphere_centers": sc["centers"], "sphere_radii": sc["radii"]}
    static = DistanceToSpheres()(points, base)
    moving = DistanceToSpheres(moving=True)
    ignoring = DistanceToSpheres()(points, {**base, "sphere_velocities": sc["velocity"]})
    for out in (moving(points, base), moving(points, {**base, "sphere_velocities": torch.zeros_like(sc["velocity"])}), ignoring):
        for name in ("x", "xd", "local_J", "local_curvature"):
            assert torch.equal(getattr(out, name), getattr(static, name)), name
    assert "sphere_velocities" in moving.context_spec() and "sphere_velocities" in moving.optional_context()
    assert "sphere_velocities" not in DistanceToSpheres().context_spec()


def test_the_tree_option_moving_spheres() -> None:
    """``moving_spheres`` round-trips through the option dicts, is a ``diff`` entry, defaults to off (the paper's and
    old runs' tree), and switches the tree's sphere map; the default tree's torques ignore the velocities."""
    config = RMPVICESTreeConfig.from_dict({"moving_spheres": True})
    assert config.moving_spheres and not RMPVICESTreeConfig().moving_spheres and PAPER_TREE_OPTIONS["moving_spheres"] is False
    assert config.to_dict() == {"version": 1, "moving_spheres": True}
    assert RMPVICESTreeConfig.from_dict(config.to_dict()) == config
    assert "moving_spheres" not in RMPVICESTreeConfig().to_dict()
    assert config.diff(RMPVICESTreeConfig()) == {"moving_spheres": (True, False)}
    with pytest.raises(TreeConfigError, match="'moving_spheres'"):
        RMPVICESTreeConfig.from_dict({"moving_spheres": 1})

    robot = _robot()
    sc = _scene(seed=9)
    context = {
        "goal_position": torch.tensor([[0.4, 0.0, 0.3]], dtype=DT).expand(2, 3),
        "goal_rotation": torch.eye(3, dtype=DT).expand(2, 3, 3),
        "stiffness_position": torch.full((2, 3), 100.0, dtype=DT),
        "stiffness_rotation": torch.full((2, 3), 100.0, dtype=DT),
        "sphere_centers": sc["centers"],
        "sphere_radii": sc["radii"],
        "sphere_mask": torch.ones(2, 2, dtype=DT),
        "plane_points": torch.zeros(2, 1, 3, dtype=DT),
        "plane_normals": torch.tensor([0.0, 0.0, 1.0], dtype=DT).expand(2, 1, 3),
        "plane_mask": torch.zeros(2, 1, dtype=DT),
    }
    paper, moving = build_rmp_vices_tree(robot), build_rmp_vices_tree(robot, moving_spheres=True)
    maps = [m for m in moving.modules() if isinstance(m, DistanceToSpheres)]
    assert [m.moving for m in maps] == [True] and not any(m.moving for m in paper.modules() if isinstance(m, DistanceToSpheres))
    _, optional = moving.context_spec()
    assert "sphere_velocities" in optional and "sphere_velocities" not in paper.context_spec()[1]
    with_rates = {**context, "sphere_velocities": sc["velocity"]}
    q, qd = sc["q"], sc["qd"]
    assert torch.equal(paper(q, qd, with_rates).qdd, paper(q, qd, context).qdd)
    assert torch.equal(moving(q, qd, context).qdd, paper(q, qd, context).qdd)
    assert (moving(q, qd, with_rates).qdd - paper(q, qd, context).qdd).abs().max() > 1e-6


# ---- a sphere driven into an arm at rest, in MuJoCo ----------------------------------------------------------------
#: the sphere's start, 0.35 m to the side of the forearm (link 4, its axis at about (0.27, −0.01, 0.545) at home), and
#: its path: 0.32 m towards the forearm, where it stops, overlapping the forearm's place at home by ~4 cm
_START = np.array([0.27, 0.35, 0.545])
_TRAVEL = 0.32


def _sphere_into_the_arm(moving_spheres: bool, speed: float) -> tuple[float, int]:
    """The arm holds its home end-effector pose (a zero VICES action, the default tree) while obstacle sphere 0, a mocap
    body, is moved each 10 ms control tick at ``speed`` m/s towards the forearm and then stops; its centre is written
    with :meth:`JacoBatchedEnv.set_spheres` and its velocity into the ``("obstacles", "sphere_velocities")`` entry
    the transform reads.  Returns MuJoCo's minimum distance (``mj_geomDistance``) between the sphere and the robot's
    geoms over the run (negative: penetration) and the env's collision count."""
    env = JacoBatchedEnv(1, seed=0, dtype=DT, terminate_on_collision=False, reset_noise=0.0)
    model = env.model
    transform = RMPVICESTransform(env.robot, tree_options={"moving_spheres": moving_spheres})
    sphere = model.geom(scene.obstacle_geom_name(0)).id
    robot_geoms = sorted({model.geom(name).id for name in env.robot.control_points.geom_names})
    centers = np.tile(np.asarray(scene.PARKED_POSITION, dtype=np.float64), (1, env.n_spheres, 1))
    mask = np.zeros((1, env.n_spheres))
    mask[0, 0] = 1.0
    centers[0, 0] = _START
    env.set_spheres([0], centers, mask)
    state = env.current_state()
    command = transform.command_from_action(torch.zeros(1, 12, dtype=DT), {k: state["robot", k] for k in ("ee_position", "ee_rotation")})
    dt = env.substeps * model.opt.timestep
    travel_ticks = int(round(_TRAVEL / speed / dt))
    velocity = np.array([0.0, -speed, 0.0])
    closest, fromto = np.inf, np.zeros(6)
    for tick in range(travel_ticks + 40):
        moving_now = tick < travel_ticks
        td = state.clone()
        rates = torch.zeros(1, env.n_spheres, 3, dtype=DT)
        if moving_now:
            rates[0, 0] = torch.as_tensor(velocity)
        td["obstacles", "sphere_velocities"] = rates
        for key in GOAL_KEYS:
            td.set(key, command[key[-1]])
        torques = transform.inv(td).get("action")
        env.step(TensorDict({"action": torques}, batch_size=[1]))
        if moving_now:
            centers[0, 0] = centers[0, 0] + velocity * dt
            env.set_spheres([0], centers, mask)
        state = env.current_state()
        data = env.datas[0]
        closest = min(closest, *(mujoco.mj_geomDistance(model, data, sphere, g, 1.0, fromto) for g in robot_geoms))
    return float(closest), int(state["safety", "collision_count"].item())


@pytest.mark.parametrize("speed", [0.3, 0.5])
def test_an_approaching_sphere_is_avoided_only_by_the_moving_tree(speed: float) -> None:
    """The static-sphere tree sees the arm at rest, so its dampers stay silent until the sphere is within reach of
    the repulsion and the sphere hits the forearm (measured: 1.3–2.1 cm penetration, one collision at 0.3–0.5 m/s);
    with ``moving_spheres`` the dampers see the distance closing and the arm gives way (measured: ≥ 4.6 cm clearance,
    no contact)."""
    static_gap, static_hits = _sphere_into_the_arm(False, speed)
    moving_gap, moving_hits = _sphere_into_the_arm(True, speed)
    assert static_hits >= 1 and static_gap < 0.0
    assert moving_hits == 0 and moving_gap > 0.025
