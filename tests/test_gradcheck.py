"""Gradient checks (float64 ``gradcheck`` / ``gradgradcheck``) of every task map, every leaf and the
whole Jaco RMP-VICES tree.

Inputs checked: ``q``, ``q̇``, base pose, goal pose (position and the 9 entries of the goal rotation
matrix, treated as free inputs), stiffness, obstacles (sphere centres and radii, plane points and
normals) and the leaf parameters (``CollisionDamper.eta``, ``JointLimit.lam/sigma/nu_p/nu_d/nu_b``; they
are ``nn.Parameter`` with ``requires_grad=False``, so they are passed functionally through
:func:`torch.func.functional_call`).

Every check is run at a state where the function is smooth (C² for ``gradgradcheck``): the functions
have kinks at ``ẋ = 0`` (collision metric ``max(−ẋ, 0)``, joint-limit gates ``max(q̇, 0)``), at the
distance floor, at the joint limits and at the acceleration cap.  :func:`_assert_smooth_tree_state`
asserts that a tree state is clear of all of them, so a failure of a check is a real bug and not
a finite difference across a kink.
"""

from __future__ import annotations

import functools

import pytest
import torch
from torch.autograd import gradcheck, gradgradcheck
from torch.func import functional_call

from rmp_torch import (
    CollisionDamper,
    DifferentiableMap,
    DistanceToPlanes,
    DistanceToSpheres,
    ForwardKinematics,
    ImpedanceAttractor,
    JointDamping,
    JointLimit,
    JointSpace,
    LinkOrientation,
    LinkPoints,
    OrientationAttractor,
    SelectCoordinates,
    TaskState,
    build_rmp_vices_tree,
    resolve,
)
from rmp_torch.robots import jaco2
from rmp_torch.tree import pullback

DT = torch.float64
B = 2
#: margin by which ẋ of a distance stays away from the kink of max(−ẋ, 0) at 0, relative to the norm of
#: its Jacobian row ‖∂x/∂q‖ (the control point next to joint 1's axis moves at ~1e-3 m/s only, so an
#: absolute margin would not do): a finite-difference step h (≤ 1e-4 here) moves ẋ by about
#: h ‖∂x/∂q‖ (1 + ‖q̇‖), far below the margin, so no step crosses the kink
_RATE_MARGIN = 0.05
#: absolute margin of q̇ of the limited joints from the kinks of the joint-limit gates at 0, rad/s
_JOINT_RATE_MARGIN = 0.1
#: finite-difference step of the tree's gradgradchecks: first derivatives there reach ~1e4 (stiff collision
#: metrics through M⁻¹), so at the default 1e-6 the round-off of the numerical second derivatives
#: (~1e4 · 1e-16 / 1e-6 · cond) exceeds the tolerance on entries ~1e-7 (checked by hand: the analytic
#: entries match central differences with steps 1e-2…1e-4); 1e-4 keeps truncation error negligible
_TREE_GRADGRAD_EPS = 1e-4
#: seed of the random projections of fast-mode checks (deterministic runs)
_FAST_MODE_SEED = 0


def _rand(*shape: int, seed: int, scale: float = 1.0, offset: float = 0.0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return offset + scale * (2 * torch.rand(*shape, generator=gen, dtype=DT) - 1)


@functools.lru_cache(maxsize=1)
def _robot():
    return jaco2(control_point_density=3.0)


def _q(batch: int = B) -> torch.Tensor:
    """Home posture plus a small offset: the limited joints (2, 4, 6) stay well inside their ranges."""
    home = torch.tensor(_robot().home, dtype=DT)
    return home + _rand(batch, 7, seed=1, scale=0.3)


def _qd(batch: int = B) -> torch.Tensor:
    """Joint velocities with fixed signs and |q̇| ≥ 0.3 rad/s (clear of the joint-limit gates at 0)."""
    signs = torch.tensor([1.0, -1.0, 1.0, 1.0, -1.0, 1.0, -1.0], dtype=DT)
    return signs * (0.3 + 0.5 * _rand(batch, 7, seed=2, scale=0.5, offset=0.5))


def _rotation(axis_angle: torch.Tensor) -> torch.Tensor:
    eye = torch.eye(3, dtype=DT).expand(*axis_angle.shape[:-1], 3, 3)
    return torch.linalg.matrix_exp(torch.linalg.cross(eye, axis_angle[..., None, :], dim=-1))


def _context(batch: int = B) -> dict[str, torch.Tensor]:
    """Goals, stiffness and one sphere + one plane, placed so that every distance stays > 0.05 m."""
    return {
        "goal_position": torch.tensor([0.45, 0.15, 0.35], dtype=DT) + _rand(batch, 3, seed=3, scale=0.05),
        "goal_rotation": _rotation(torch.tensor([0.3, -0.2, 2.5], dtype=DT) + _rand(batch, 3, seed=4, scale=0.2)),
        "stiffness_position": _rand(batch, 3, seed=5, scale=50.0, offset=150.0),
        "stiffness_rotation": _rand(batch, 3, seed=6, scale=50.0, offset=100.0),
        "sphere_centers": torch.tensor([[0.55, 0.35, 0.45]], dtype=DT) + _rand(batch, 1, 3, seed=7, scale=0.03),
        "sphere_radii": torch.full((batch, 1), 0.06, dtype=DT),
        "sphere_mask": torch.ones(batch, 1, dtype=DT),
        "plane_points": torch.tensor([[0.0, 0.0, -0.05]], dtype=DT).expand(batch, 1, 3).clone(),
        "plane_normals": torch.tensor([[0.4, -0.1, 1.0]], dtype=DT) + _rand(batch, 1, 3, seed=8, scale=0.05),
        "plane_mask": torch.ones(batch, 1, dtype=DT),
    }


def _base(batch: int = B) -> tuple[torch.Tensor, torch.Tensor]:
    return _rand(batch, 3, seed=9, scale=0.05), _rotation(_rand(batch, 3, seed=10, scale=0.1))


#: a subset of the control points (one per link 1, 3, 5, 7; the full set is covered by the tree tests)
_POINT_SUBSET = [0, 5, 9, 13]


def _frames_and_points(q: torch.Tensor, qd: torch.Tensor, subset: list[int] | None = _POINT_SUBSET):
    robot = _robot()
    cp = robot.control_points
    idx = slice(None) if subset is None else subset
    fk = ForwardKinematics(robot)
    points = LinkPoints(torch.as_tensor(cp.link_index)[idx], torch.as_tensor(cp.local_centers)[idx], torch.as_tensor(cp.radii)[idx])
    frames = fk(TaskState.root(q, qd), {})
    return frames, points(frames, {})


def _leaf_tensors(out) -> tuple[torch.Tensor, ...]:
    return tuple(t for t in (out.accel, out.metric, out.force) if t is not None)


def _check(fn, inputs: tuple[torch.Tensor, ...], *, second_order: bool = True, fast: bool = False, fast_second: bool = True) -> None:
    inputs = tuple(x.detach().clone().requires_grad_(True) for x in inputs)
    with torch.random.fork_rng():
        torch.manual_seed(_FAST_MODE_SEED)  # fast mode draws random projections
        assert gradcheck(fn, inputs, fast_mode=fast)
        if second_order:
            assert gradgradcheck(fn, inputs, fast_mode=fast_second)


# ---------------------------------------------------------------------------------------------
# task maps
# ---------------------------------------------------------------------------------------------
_FRAME_FIELDS = (
    "rotation",
    "position",
    "axis",
    "qd",
    "omega",
    "origin_velocity",
    "sum_w_cross_o",
    "sum_u",
    "sum_u_cross_o",
    "sum_w_cross_odot",
)


def test_forward_kinematics_q_qd_base_pose() -> None:
    fk = ForwardKinematics(_robot())
    base_position, base_rotation = _base()

    def fn(q, qd, pos, rot):
        frames = fk(TaskState.root(q, qd), {"base_position": pos, "base_rotation": rot})
        return tuple(getattr(frames, name) for name in _FRAME_FIELDS)

    _check(fn, (_q(), _qd(), base_position, base_rotation))


def test_forward_kinematics_default_base() -> None:
    fk = ForwardKinematics(_robot())

    def fn(q, qd):
        frames = fk(TaskState.root(q, qd), {})
        return tuple(getattr(frames, name) for name in _FRAME_FIELDS)

    _check(fn, (_q(), _qd()))


def _state_tensors(state: TaskState) -> tuple[torch.Tensor, ...]:
    jac, jdqd = state.root_jacobian()
    return state.x, state.xd, jac, jdqd


def test_link_points() -> None:
    robot = _robot()
    fk = ForwardKinematics(robot)
    local = torch.tensor([[0.0, 0.02, 0.1], [0.05, 0.0, -0.1], [0.0, -0.03, 0.02], list(robot.ee_offset), [0.01, 0.0, 0.0]])
    points = LinkPoints([0, 2, 4, 6, 6], local, torch.tensor([0.05, 0.06, 0.07, 0.0, 0.02]))

    def fn(q, qd):
        return _state_tensors(points(fk(TaskState.root(q, qd), {}), {}))

    _check(fn, (_q(), _qd()))


def test_link_orientation() -> None:
    robot = _robot()
    fk = ForwardKinematics(robot)
    ee = LinkOrientation(robot.ee_link_index, torch.as_tensor(robot.ee_rotation_offset))
    mid = LinkOrientation(3)
    base_position, base_rotation = _base()

    def fn(q, qd, rot):
        frames = fk(TaskState.root(q, qd), {"base_position": base_position, "base_rotation": rot})
        return _state_tensors(ee(frames, {})) + _state_tensors(mid(frames, {}))

    _check(fn, (_q(), _qd(), base_rotation))


def test_distance_to_spheres() -> None:
    ctx = _context()
    centers = torch.cat([ctx["sphere_centers"], torch.tensor([[[0.1, -0.35, 0.3]]], dtype=DT).expand(B, 1, 3)], dim=1)  # S = 2
    radii = torch.tensor([[0.06, 0.04]], dtype=DT).expand(B, 2).clone()
    dist = DistanceToSpheres()

    def fn(q, qd, c, r):
        _, points = _frames_and_points(q, qd)
        out = dist(points, {"sphere_centers": c, "sphere_radii": r, "sphere_mask": torch.ones(B, 2, dtype=DT)})
        return _state_tensors(out) + (out.local_J, out.local_curvature)

    with torch.no_grad():
        x = fn(_q(), _qd(), centers, radii)[0]
    assert float(x.min()) > 0.05
    _check(fn, (_q(), _qd(), centers, radii))


def test_distance_to_moving_spheres() -> None:
    """``moving=True``: the centres' velocities enter the rate and the curvature, in every input (the velocities too)."""
    ctx = _context()
    centers = torch.cat([ctx["sphere_centers"], torch.tensor([[[0.1, -0.35, 0.3]]], dtype=DT).expand(B, 1, 3)], dim=1)  # S = 2
    radii = torch.tensor([[0.06, 0.04]], dtype=DT).expand(B, 2).clone()
    velocity = torch.randn(B, 2, 3, generator=torch.Generator().manual_seed(11), dtype=DT)
    dist = DistanceToSpheres(moving=True)

    def fn(q, qd, c, r, v):
        _, points = _frames_and_points(q, qd)
        out = dist(points, {"sphere_centers": c, "sphere_radii": r, "sphere_velocities": v})
        return _state_tensors(out) + (out.local_J, out.local_curvature)

    with torch.no_grad():
        x = fn(_q(), _qd(), centers, radii, velocity)[0]
    assert float(x.min()) > 0.05
    _check(fn, (_q(), _qd(), centers, radii, velocity))


def test_distance_to_planes() -> None:
    ctx = _context()
    points_ = torch.cat([ctx["plane_points"], torch.tensor([[[0.0, 0.6, 0.0]]], dtype=DT).expand(B, 1, 3)], dim=1)  # L = 2
    normals = torch.cat([ctx["plane_normals"], torch.tensor([[[0.1, -2.0, 0.2]]], dtype=DT).expand(B, 1, 3)], dim=1)  # not unit
    dist = DistanceToPlanes()

    def fn(q, qd, p, n):
        _, points = _frames_and_points(q, qd)
        out = dist(points, {"plane_points": p, "plane_normals": n, "plane_mask": torch.ones(B, 2, dtype=DT)})
        return _state_tensors(out) + (out.local_J,)

    with torch.no_grad():
        x = fn(_q(), _qd(), points_, normals)[0]
    assert float(x.min()) > 0.05
    _check(fn, (_q(), _qd(), points_, normals))


def test_distance_to_moving_planes() -> None:
    """``moving=True``: the rate and curvature terms of the planes' own motion, in every input (the rates too)."""
    ctx = _context()
    points_ = torch.cat([ctx["plane_points"], torch.tensor([[[0.0, 0.6, 0.0]]], dtype=DT).expand(B, 1, 3)], dim=1)
    normals = torch.cat([ctx["plane_normals"], torch.tensor([[[0.1, -2.0, 0.2]]], dtype=DT).expand(B, 1, 3)], dim=1)
    gen = torch.Generator().manual_seed(8)
    velocity, omega = (torch.randn(B, 2, 3, generator=gen, dtype=DT) for _ in range(2))
    dist = DistanceToPlanes(moving=True)

    def fn(q, qd, p, n, v, w):
        _, points = _frames_and_points(q, qd)
        context = {"plane_points": p, "plane_normals": n, "plane_velocities": v, "plane_angular_velocities": w}
        out = dist(points, context)
        return _state_tensors(out) + (out.local_J, out.local_curvature)

    _check(fn, (_q(), _qd(), points_, normals, velocity, omega), fast=True)


def test_select_coordinates_and_joint_space() -> None:
    robot = _robot()
    fk = ForwardKinematics(robot)
    ee = LinkPoints([robot.ee_link_index], torch.as_tensor(robot.ee_offset)[None])
    select_task = SelectCoordinates([2, 0])
    select_joints = SelectCoordinates([1, 3, 5])
    joints = JointSpace()

    def fn(q, qd):
        root = TaskState.root(q, qd)
        return _state_tensors(select_task(ee(fk(root, {}), {}), {})) + _state_tensors(select_joints(joints(root, {}), {}))

    _check(fn, (_q(), _qd()))


def _planar_arm(z: torch.Tensor) -> torch.Tensor:
    a, b = z[0], z[0] + z[1]
    return torch.stack([torch.cos(a) + 0.7 * torch.cos(b), torch.sin(a) + 0.7 * torch.sin(b)])


def _nonlinear_point_map(p: torch.Tensor) -> torch.Tensor:
    return torch.stack([(p * p).sum(), torch.sin(3 * p[0]) * p[1] + p[2] ** 3])


def test_differentiable_map_on_joint_space() -> None:
    arm = DifferentiableMap(lambda z: _planar_arm(z[:2]), 2)

    def fn(q, qd):
        return _state_tensors(arm(TaskState.root(q, qd), {}))

    _check(fn, (_q(), _qd()))


def test_differentiable_map_composed_with_link_points() -> None:
    """A ``DifferentiableMap`` whose parent has a non-identity root Jacobian (chain rule path)."""
    robot = _robot()
    fk = ForwardKinematics(robot)
    ee = LinkPoints([robot.ee_link_index], torch.as_tensor(robot.ee_offset)[None])
    dmap = DifferentiableMap(_nonlinear_point_map, 2)

    def fn(q, qd):
        return _state_tensors(dmap(ee(fk(TaskState.root(q, qd), {}), {}), {}))

    _check(fn, (_q(), _qd()))


# ---------------------------------------------------------------------------------------------
# leaves
# ---------------------------------------------------------------------------------------------
def test_impedance_attractor() -> None:
    leaf = ImpedanceAttractor(damping_ratio=0.8, weight=2.0)

    def fn(x, xd, goal, kp):
        state = TaskState(x=x, xd=xd)
        return _leaf_tensors(leaf(state, {"goal_position": goal, "stiffness_position": kp}))

    ctx = _context()
    inputs = (_rand(B, 1, 3, seed=11, scale=0.3), _rand(B, 1, 3, seed=12), ctx["goal_position"], ctx["stiffness_position"])
    _check(fn, inputs, fast_second=False)


def test_orientation_attractor() -> None:
    leaf = OrientationAttractor()

    def fn(rot, omega, goal, kp):
        state = TaskState(x=rot, xd=omega)
        return _leaf_tensors(leaf(state, {"goal_rotation": goal, "stiffness_rotation": kp}))

    ctx = _context()
    rot = _rotation(_rand(B, 1, 3, seed=13))
    _check(fn, (rot, _rand(B, 1, 3, seed=14), ctx["goal_rotation"], ctx["stiffness_rotation"]), fast_second=False)


def _distances_and_rates(k: int = 6) -> tuple[torch.Tensor, torch.Tensor]:
    """A bank ``[B, K, 1]`` of distances in (0.05, 0.6) m and rates of both signs, |ẋ| ≥ 0.1 m/s."""
    x = 0.325 + _rand(B, k, 1, seed=15, scale=0.275)
    signs = torch.tensor([-1.0, 1.0] * (k // 2), dtype=DT)[None, :, None]
    xd = signs * (0.1 + 0.4 * (1 + _rand(B, k, 1, seed=16)) / 2)
    return x, xd


@pytest.mark.parametrize("curvature", [False, True], ids=["plain", "curvature"])
@pytest.mark.parametrize(
    "kwargs",
    [{}, {"cutoff": 0.8}, {"metric_cap": 30.0}, {"cutoff": 0.8, "rest_speed": 0.05, "repulsion": 2.0, "length": 0.1}],
    ids=["paper", "cutoff", "saturated", "rest_repulsion"],
)
def test_collision_damper(curvature: bool, kwargs: dict) -> None:
    leaf = CollisionDamper(eta=7.0, curvature=curvature, **kwargs)
    x, xd = _distances_and_rates()
    x = x.clone()
    x[:, 0] = 0.06  # approaching closely: m = ẋ²/x⁴ ≈ 1e2–1e4, saturates for metric_cap = 30
    eta = leaf.eta.detach().to(DT)  # a float64 copy, whatever dtype the parameter was created in

    def fn(x, xd, eta):
        state = TaskState(x=x, xd=xd)
        return _leaf_tensors(functional_call(leaf, {"eta": eta}, (state, {})))

    _check(fn, (x, xd, eta), fast_second=False)


def test_collision_damper_eta_as_trainable_parameter() -> None:
    """The in-module route: ``eta.requires_grad_(True)`` and a plain backward."""
    leaf = CollisionDamper(curvature=True).to(DT)
    leaf.eta.requires_grad_(True)
    x, xd = _distances_and_rates()
    out = leaf(TaskState(x=x, xd=xd), {})
    (out.accel.sum() + out.metric.sum() + out.force.sum()).backward()
    assert leaf.eta.grad is not None and torch.isfinite(leaf.eta.grad)
    # ∂/∂η of Σ a + Σ M + Σ f with a = −η ẋ, M free of η, f = m a − ½ (∂m/∂x) ẋ²: Σ −ẋ + Σ −m ẋ
    with torch.no_grad():
        m, _, _ = leaf.metric_and_partials(x, xd)
    assert float(leaf.eta.grad) == pytest.approx(float((-xd).sum() + (-m * xd).sum()), rel=1e-12)


def _joint_limit(curvature: bool) -> JointLimit:
    robot = _robot()
    # tuned-like values (not the 1e-5 defaults) so that every term has a visible size
    return JointLimit(
        torch.as_tensor(robot.joint_lower),
        torch.as_tensor(robot.joint_upper),
        torch.as_tensor(robot.limited),
        lam=0.5,
        sigma=0.4,
        nu_p=2.0,
        nu_d=1.5,
        nu_b=3.0,
        margin=JOINT_LIMIT_MARGIN,
        curvature=curvature,
    )


_JOINT_LIMIT_PARAMS = ("lam", "sigma", "nu_p", "nu_d", "nu_b")
#: Soft-range margin (rad) of the tested joint-limit leaves: joint 4 sits 0.65 rad above its lower limit at
#: home, so with ``_q()``'s ±0.3 rad some samples lie beyond the soft range, where the barrier ``nu_b`` acts.
JOINT_LIMIT_MARGIN = 0.75


@pytest.mark.parametrize("curvature", [False, True], ids=["plain", "curvature"])
def test_joint_limit(curvature: bool) -> None:
    leaf = _joint_limit(curvature)
    # q near the limits (s ≈ 0.1 / 0.9) and mid-range, all strictly inside
    lower, upper = leaf.lower, leaf.upper
    frac = torch.tensor([[0.5, 0.1, 0.5, 0.85, 0.5, 0.4], [0.5, 0.9, 0.5, 0.2, 0.5, 0.6]], dtype=DT)
    frac = torch.cat([frac, torch.full((B, 1), 0.5, dtype=DT)], dim=1)
    q = torch.where(leaf.limited, lower + frac * (upper - lower), _q())
    params = tuple(getattr(leaf, name).detach().to(DT) for name in _JOINT_LIMIT_PARAMS)

    def fn(q, qd, *params):
        state = TaskState(x=q[:, None], xd=qd[:, None])
        return _leaf_tensors(functional_call(leaf, dict(zip(_JOINT_LIMIT_PARAMS, params, strict=True)), (state, {})))

    _check(fn, (q, _qd(), *params), fast_second=False)


def test_joint_limit_parameters_as_trainable() -> None:
    leaf = _joint_limit(curvature=True).to(DT)
    for name in _JOINT_LIMIT_PARAMS:
        getattr(leaf, name).requires_grad_(True)
    out = leaf(TaskState(x=_q()[:, None], xd=_qd()[:, None]), {})
    (out.accel.sum() + out.metric.sum() + out.force.sum()).backward()
    for name in _JOINT_LIMIT_PARAMS:
        grad = getattr(leaf, name).grad
        assert grad is not None and bool(torch.isfinite(grad)) and float(grad) != 0.0, name


def test_joint_damping_with_posture() -> None:
    leaf = JointDamping(damping=1.3, stiffness=4.0, weight=0.1, posture_key="posture")

    def fn(q, qd, posture):
        state = TaskState(x=q[:, None], xd=qd[:, None])
        return _leaf_tensors(leaf(state, {"posture": posture}))

    _check(fn, (_q(), _qd(), _rand(B, 7, seed=17, offset=3.0)), fast_second=False)


# ---- the hand-written GDS partials agree with autograd ---------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [{}, {"cutoff": 0.8}, {"metric_cap": 30.0}, {"cutoff": 0.8, "rest_speed": 0.05}],
    ids=["paper", "cutoff", "saturated", "rest_speed"],
)
def test_collision_damper_closed_form_partials_match_autograd(kwargs: dict) -> None:
    leaf = CollisionDamper(**kwargs)
    x, xd = _distances_and_rates()
    x, xd = x.clone().requires_grad_(True), xd.clone().requires_grad_(True)
    m, dm_dx, dm_dxd = leaf.metric_and_partials(x, xd)
    gx, gxd = torch.autograd.grad(m.sum(), (x, xd))
    torch.testing.assert_close(dm_dx, gx, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(dm_dxd, gxd, rtol=1e-10, atol=1e-12)


def test_joint_limit_curvature_terms_match_autograd() -> None:
    """``M = G + ½ q̇ ∂G/∂q̇`` and ``f = G a − ½ (∂G/∂q) q̇²`` with the partials of the plain metric by autograd."""
    plain, gds = _joint_limit(False), _joint_limit(True)
    q, qd = _q().requires_grad_(True), _qd().requires_grad_(True)
    out = plain(TaskState(x=q[:, None], xd=qd[:, None]), {})
    dg_dq, dg_dqd = torch.autograd.grad(out.metric.sum(), (q, qd))  # G is diagonal, G_ii depends on (q_i, q̇_i) only
    expected_metric = out.metric + 0.5 * qd[:, None] * dg_dqd[:, None]
    expected_force = out.metric * out.accel - 0.5 * dg_dq[:, None] * qd[:, None] ** 2
    got = gds(TaskState(x=q[:, None], xd=qd[:, None]), {})
    torch.testing.assert_close(got.metric, expected_metric, rtol=1e-10, atol=1e-14)
    torch.testing.assert_close(got.force, expected_force, rtol=1e-10, atol=1e-14)


# ---------------------------------------------------------------------------------------------
# resolve and pullback
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("max_accel", [None, 1.0], ids=["uncapped", "cap-active"])
def test_resolve(max_accel: float | None) -> None:
    a = _rand(B, 7, 7, seed=18)
    metric = a @ a.transpose(-1, -2) + 0.5 * torch.eye(7, dtype=DT)
    force = _rand(B, 7, seed=19, scale=5.0)
    if max_accel is not None:
        assert float(torch.linalg.solve(metric, force).norm(dim=-1).min()) > 1.5 * max_accel

    def fn(m, f):
        return resolve(0.5 * (m + m.transpose(-1, -2)), f, max_accel=max_accel)

    _check(fn, (metric, force))


def test_pullback_of_factored_distance_leaf() -> None:
    """``pullback`` through the factored path (distance → control point → root), all control points."""
    leaf = CollisionDamper(curvature=True).to(DT)
    dist = DistanceToSpheres()
    q, qd, ctx = _tree_state(B)
    ctx = {k: v for k, v in ctx.items() if not k.startswith("base_")}
    _assert_smooth_tree_state(q, qd, ctx, resolve_check=False)  # no resolve here

    def fn(q, qd, centers, radii):
        _, points = _frames_and_points(q, qd, subset=None)
        state = dist(points, {"sphere_centers": centers, "sphere_radii": radii})
        return pullback(state, leaf(state, {}))

    _check(fn, (q, qd, ctx["sphere_centers"], ctx["sphere_radii"]))


# ---------------------------------------------------------------------------------------------
# the whole Jaco RMP-VICES tree
# ---------------------------------------------------------------------------------------------
_CONTEXT_INPUTS = (
    "goal_position",
    "goal_rotation",
    "stiffness_position",
    "stiffness_rotation",
    "sphere_centers",
    "sphere_radii",
    "plane_points",
    "plane_normals",
    "base_position",
    "base_rotation",
)


def _tree(curvature: bool):
    joint_limit = {"lam": 0.5, "sigma": 0.4, "nu_p": 2.0, "nu_d": 1.5, "nu_b": 3.0, "margin": JOINT_LIMIT_MARGIN, "curvature": curvature}
    return build_rmp_vices_tree(_robot(), collision={"eta": 7.0, "curvature": curvature}, joint_limit=joint_limit, max_accel=None)


def _leaf_parameters(tree) -> dict[str, torch.Tensor]:
    params = {name: p.detach().to(DT) for name, p in tree.named_parameters()}
    leaf_names = {name.rsplit(".", 1)[-1] for name in params}
    assert leaf_names == {"eta", *_JOINT_LIMIT_PARAMS}, leaf_names
    assert sum(name.endswith(".eta") for name in params) == 2  # sphere and plane dampers
    return params


def _tree_state(batch: int) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """``q``, ``q̇`` and a full context (base pose included) at which the root metric is well conditioned.

    The tree's null space is held only by the joint-limit leaves (joints 2, 4, 6) and the velocity-gated
    collision metrics, so at many postures the root metric has eigenvalues ~1e-5 and ``q̈ = M⁻¹ f``
    amplifies the round-off of the finite differences of gradcheck (step 1e-6) past its tolerance.  This
    posture (smallest eigenvalues ≈ 5e-3 and 1.6e-2) with goals near the current end-effector pose keeps
    ``‖q̈‖`` ≈ 20–40 rad/s², where the finite differences are accurate; :func:`_assert_smooth_tree_state`
    checks both.
    """
    home = torch.tensor(_robot().home, dtype=DT)
    q = home + _rand(2, 7, seed=126, scale=0.6)[:batch]
    qd = _qd(2)[:batch]
    ctx = {k: v[:batch] for k, v in _context(2).items()}
    ctx["base_position"], ctx["base_rotation"] = (v[:batch] for v in _base(2))
    with torch.no_grad():
        states = _tree(False)(q, qd, ctx, keep=True).states
    ctx["goal_position"] = states["ee_position"].x[:, 0] + _rand(2, 3, seed=3, scale=0.04)[:batch]
    ctx["goal_rotation"] = states["ee_rotation"].x[:, 0] @ _rotation(_rand(2, 3, seed=4, scale=0.15)[:batch])
    ctx["stiffness_position"] = _rand(2, 3, seed=5, scale=20.0, offset=50.0)[:batch]
    ctx["stiffness_rotation"] = _rand(2, 3, seed=6, scale=20.0, offset=40.0)[:batch]
    return q, qd, ctx


def _assert_smooth_tree_state(q: torch.Tensor, qd: torch.Tensor, ctx: dict[str, torch.Tensor], resolve_check: bool = True) -> None:
    """The state is clear of every kink of the tree (distances > floor, ẋ ≠ 0, q inside limits, q̇ ≠ 0)
    and, with ``resolve_check``, its root metric is well conditioned (see :func:`_tree_state`)."""
    with torch.no_grad():
        result = _tree(False)(q, qd, ctx, keep=True)
        for node in ("sphere_distances", "plane_distances"):
            state = result.states[node]
            assert float(state.x.min()) > 0.05, node
            # entries whose ẋ is identically zero (a control point on joint 1's axis, which never moves)
            # are smooth; every other rate must be clear of the kink of max(−ẋ, 0) at 0
            jac, _ = state.root_jacobian()
            row_norm = jac.norm(dim=-1)[..., 0]
            moving = row_norm > 1e-12
            ratio = state.xd[..., 0].abs()[moving] / row_norm[moving]
            assert float(ratio.min()) > _RATE_MARGIN, node
            assert bool((state.xd[..., 0][~moving] == 0).all()), node
        robot = _robot()
        limited = torch.as_tensor(robot.limited)
        lower, upper = torch.as_tensor(robot.joint_lower)[limited], torch.as_tensor(robot.joint_upper)[limited]
        assert bool(((q[:, limited] > lower + 0.1) & (q[:, limited] < upper - 0.1)).all())
        assert float(qd[:, limited].abs().min()) > _JOINT_RATE_MARGIN
        if resolve_check:
            assert float(torch.linalg.eigvalsh(result.metric)[:, 0].min()) > 1e-3
            assert float(result.qdd.norm(dim=-1).max()) < 100.0


def _tree_fn(tree, names: tuple[str, ...], fixed: dict[str, torch.Tensor], param_names: tuple[str, ...]):
    """``(q, q̇, *context inputs, *leaf parameters) ↦ (q̈, f, M)`` of the tree."""

    def fn(q, qd, *args):
        ctx = dict(fixed)
        ctx.update(zip(names, args[: len(names)], strict=True))
        params = dict(zip(param_names, args[len(names) :], strict=True))
        result = functional_call(tree, params, (q, qd, ctx))
        return result.qdd, result.force, result.metric

    return fn


def _tree_check_inputs(tree, batch: int):
    q, qd, ctx = _tree_state(batch)
    _assert_smooth_tree_state(q, qd, ctx)
    params = _leaf_parameters(tree)
    fixed = {k: v for k, v in ctx.items() if k not in _CONTEXT_INPUTS}  # the masks
    fn = _tree_fn(tree, _CONTEXT_INPUTS, fixed, tuple(params))
    inputs = tuple(x.detach().clone().requires_grad_(True) for x in (q, qd, *(ctx[k] for k in _CONTEXT_INPUTS), *params.values()))
    # no vacuous check: every input (both dampers' η included: some entries approach each obstacle) moves the outputs
    grads = torch.autograd.grad(sum(out.sum() for out in fn(*inputs)), inputs)
    names = ("q", "qd", *_CONTEXT_INPUTS, *params)
    assert all(bool((g != 0).any()) for g in grads), [n for n, g in zip(names, grads, strict=True) if not bool((g != 0).any())]
    return fn, inputs


@pytest.mark.parametrize("curvature", [False, True], ids=["plain", "curvature"])
def test_rmp_vices_tree_gradcheck(curvature: bool) -> None:
    """First order (slow mode, B = 2), every input at once: q, q̇, goal pose, stiffness, obstacles, base pose,
    leaf parameters (both dampers' η, the joint limit's λ, σ, ν_p, ν_d)."""
    tree = _tree(curvature)
    fn, inputs = _tree_check_inputs(tree, B)
    assert gradcheck(fn, inputs)


@pytest.mark.parametrize("curvature", [False, True], ids=["plain", "curvature"])
def test_rmp_vices_tree_gradgradcheck(curvature: bool) -> None:
    """Second order (fast mode, B = 1), every input at once."""
    tree = _tree(curvature)
    fn, inputs = _tree_check_inputs(tree, 1)
    with torch.random.fork_rng():
        torch.manual_seed(_FAST_MODE_SEED)  # fast mode draws random projections
        assert gradgradcheck(fn, inputs, fast_mode=True, eps=_TREE_GRADGRAD_EPS)


@pytest.mark.parametrize("curvature", [False, True], ids=["plain", "curvature"])
def test_rmp_vices_tree_gradgradcheck_q_qd_slow_mode(curvature: bool) -> None:
    """Second order in slow mode (full Hessian-vector Jacobians) for the state inputs q, q̇ (B = 1)."""
    tree = _tree(curvature)
    q, qd, ctx = _tree_state(1)
    _assert_smooth_tree_state(q, qd, ctx)

    def fn(q, qd):
        result = tree(q, qd, ctx)
        return result.qdd, result.force, result.metric

    assert gradgradcheck(fn, (q.clone().requires_grad_(True), qd.clone().requires_grad_(True)), eps=_TREE_GRADGRAD_EPS)


@pytest.mark.parametrize("curvature", [False, True], ids=["plain", "curvature"])
def test_rmp_vices_tree_masked_padding(curvature: bool) -> None:
    """Padded obstacles (mask 0) get exactly zero, finite gradients and leave the checks passing, even when
    the padding is degenerate: a sphere of radius 0 centred on a control point, a plane with a zero normal."""
    tree = _tree(curvature)
    q, qd, ctx = _tree_state(1)
    _assert_smooth_tree_state(q, qd, ctx)
    with torch.no_grad():
        on_point = tree(q, qd, ctx, keep=True).states["control_points"].x[:, 4]
    ctx["sphere_centers"] = torch.cat([ctx["sphere_centers"], on_point[:, None]], dim=1)
    ctx["sphere_radii"] = torch.cat([ctx["sphere_radii"], torch.zeros(1, 1, dtype=DT)], dim=1)
    ctx["sphere_mask"] = torch.tensor([[1.0, 0.0]], dtype=DT)
    ctx["plane_points"] = torch.cat([ctx["plane_points"], torch.zeros(1, 1, 3, dtype=DT)], dim=1)
    ctx["plane_normals"] = torch.cat([ctx["plane_normals"], torch.zeros(1, 1, 3, dtype=DT)], dim=1)
    ctx["plane_mask"] = torch.tensor([[1.0, 0.0]], dtype=DT)
    keys = ("sphere_centers", "sphere_radii", "plane_points", "plane_normals")
    fn = _tree_fn(tree, keys, {k: v for k, v in ctx.items() if k not in keys}, ())
    inputs = tuple(x.clone().requires_grad_(True) for x in (q, qd, *(ctx[k] for k in keys)))
    grads = torch.autograd.grad(sum(out.sum() for out in fn(*inputs)), inputs)
    assert all(bool(torch.isfinite(g).all()) for g in grads)
    centers_grad, radii_grad, points_grad, normals_grad = grads[2:]
    assert bool((centers_grad[:, 1] == 0).all() and (radii_grad[:, 1] == 0).all())
    assert bool((points_grad[:, 1] == 0).all() and (normals_grad[:, 1] == 0).all())
    assert bool((centers_grad[:, 0] != 0).any() and (points_grad[:, 0] != 0).any())
    assert gradcheck(fn, inputs)
    with torch.random.fork_rng():
        torch.manual_seed(_FAST_MODE_SEED)  # fast mode draws random projections
        assert gradgradcheck(fn, inputs, fast_mode=True, eps=_TREE_GRADGRAD_EPS)
