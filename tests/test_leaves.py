"""Every leaf against its closed form (docs/maths.md §4), written out independently here.

The oracles are plain formulas (numpy / torch elementwise), Rodrigues' formula for the rotations
and ``torch.autograd`` for the partial derivatives of the metrics used by the GDS curvature terms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rmp_torch import (
    CollisionDamper,
    ImpedanceAttractor,
    JointDamping,
    JointLimit,
    OrientationAttractor,
    TaskState,
    critical_damping,
    orientation_error,
)

DT = torch.float64


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _state(x: torch.Tensor, xd: torch.Tensor) -> TaskState:
    """A bank state ``[B, K, m]`` (Jacobians are irrelevant to the leaves)."""
    return TaskState(x=x, xd=xd)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _exp_so3(theta: float, axis: np.ndarray) -> np.ndarray:
    """Rodrigues: ``Exp(θ a) = I + sin θ [a]× + (1 − cos θ) [a]×²`` for a unit axis ``a``."""
    k = _skew(axis)
    return np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return _exp_so3(rng.uniform(0, math.pi), axis)


# ---------------------------------------------------------------------------------------------
# position impedance, paper eq. 3
# ---------------------------------------------------------------------------------------------
def test_impedance_attractor_closed_form() -> None:
    rng = np.random.default_rng(0)
    b = 5
    x = rng.normal(size=(b, 1, 3))
    xd = rng.normal(size=(b, 1, 3))
    goal = rng.normal(size=(b, 3))
    kp = rng.uniform(1.0, 300.0, size=(b, 3))
    ctx = {"goal_position": torch.tensor(goal), "stiffness_position": torch.tensor(kp)}
    out = ImpedanceAttractor()(_state(torch.tensor(x), torch.tensor(xd)), ctx)
    expected = kp[:, None] * (goal[:, None] - x) - 2.0 * np.sqrt(kp)[:, None] * xd
    np.testing.assert_allclose(out.accel.numpy(), expected, rtol=1e-14, atol=1e-12)
    # metric is the identity, stored diagonally; no own force (f = M a)
    assert out.diagonal
    np.testing.assert_array_equal(out.metric.numpy(), np.ones((b, 1, 3)))
    assert out.force is None


def test_impedance_attractor_damping_ratio_and_weight() -> None:
    rng = np.random.default_rng(1)
    x, xd, goal = rng.normal(size=(2, 1, 3)), rng.normal(size=(2, 1, 3)), rng.normal(size=(2, 3))
    kp = rng.uniform(5.0, 50.0, size=(2, 3))
    ctx = {"g": torch.tensor(goal), "k": torch.tensor(kp)}
    leaf = ImpedanceAttractor(goal_key="g", stiffness_key="k", damping_ratio=0.3, weight=2.5)
    out = leaf(_state(torch.tensor(x), torch.tensor(xd)), ctx)
    expected = kp[:, None] * (goal[:, None] - x) - 2.0 * 0.3 * np.sqrt(kp)[:, None] * xd
    np.testing.assert_allclose(out.accel.numpy(), expected, rtol=1e-14, atol=1e-12)
    np.testing.assert_array_equal(out.metric.numpy(), np.full((2, 1, 3), 2.5))


def test_critical_damping_values() -> None:
    kp = torch.tensor([0.0, 1e-14, 1.0, 4.0, 100.0], dtype=DT)
    kd = critical_damping(kp)
    # 2√K_p above the documented floor 1e-12, the line 2 K_p/√1e-12 below it (exactly 0 at 0)
    k = kp.numpy()
    want = np.where(k > 1e-12, 2.0 * np.sqrt(np.maximum(k, 1e-12)), 2.0 * k / 1e-6)
    np.testing.assert_allclose(kd.numpy(), want, rtol=1e-15)
    assert kd[0] == 0.0
    # zero stiffness: finite gradient
    kp0 = torch.zeros(3, dtype=DT, requires_grad=True)
    critical_damping(kp0).sum().backward()
    assert torch.isfinite(kp0.grad).all()


# ---------------------------------------------------------------------------------------------
# orientation impedance, paper eq. 4–5
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("theta", [1e-4, 0.3, 1.0, math.pi / 2, 2.5])
def test_orientation_error_is_sin_theta_axis(theta: float) -> None:
    rng = np.random.default_rng(int(theta * 1000))
    for _ in range(4):
        rot = _random_rotation(rng)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        goal = _exp_so3(theta, axis) @ rot  # rotation R → R_g is Exp(θ axis), world frame
        err = orientation_error(torch.tensor(rot), torch.tensor(goal)).numpy()
        np.testing.assert_allclose(err, math.sin(theta) * axis, rtol=0, atol=1e-13)
        # the paper's definition, column by column
        paper = 0.5 * sum(np.cross(rot[:, i], goal[:, i]) for i in range(3))
        np.testing.assert_allclose(err, paper, rtol=0, atol=1e-14)


def test_orientation_error_zero_at_goal_and_at_pi() -> None:
    rng = np.random.default_rng(7)
    rot = _random_rotation(rng)
    axis = np.array([0.0, 0.6, 0.8])
    np.testing.assert_allclose(orientation_error(torch.tensor(rot), torch.tensor(rot)).numpy(), 0.0, atol=1e-15)
    # θ = π: sin θ = 0 (the known blind spot of the paper's error)
    goal = _exp_so3(math.pi, axis) @ rot
    np.testing.assert_allclose(orientation_error(torch.tensor(rot), torch.tensor(goal)).numpy(), 0.0, atol=1e-14)


def test_orientation_attractor_closed_form() -> None:
    rng = np.random.default_rng(3)
    b = 4
    rots, goals, expected_err = [], [], []
    for _ in range(b):
        rot = _random_rotation(rng)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        theta = rng.uniform(0.05, 3.0)
        rots.append(rot)
        goals.append(_exp_so3(theta, axis) @ rot)
        expected_err.append(math.sin(theta) * axis)
    omega = rng.normal(size=(b, 1, 3))
    kp = rng.uniform(10.0, 300.0, size=(b, 3))
    state = _state(torch.tensor(np.stack(rots))[:, None], torch.tensor(omega))
    ctx = {"goal_rotation": torch.tensor(np.stack(goals)), "stiffness_rotation": torch.tensor(kp)}
    out = OrientationAttractor()(state, ctx)
    expected = kp[:, None] * np.stack(expected_err)[:, None] - 2.0 * np.sqrt(kp)[:, None] * omega
    np.testing.assert_allclose(out.accel.numpy(), expected, rtol=1e-12, atol=1e-10)
    np.testing.assert_array_equal(out.metric.numpy(), np.ones((b, 1, 3)))


# ---------------------------------------------------------------------------------------------
# collision damper, paper eq. 6
# ---------------------------------------------------------------------------------------------
def _damper_metric_oracle(x, xd, floor, cap, cutoff=None):
    """The documented bounded metric, written independently (works on numpy arrays and tensors)."""
    lib = torch if isinstance(x, torch.Tensor) else np
    xc = lib.maximum(x, lib.zeros_like(x) + floor) if lib is np else torch.clamp(x, min=floor)
    raw = lib.maximum(-xd, lib.zeros_like(xd)) ** 2 / xc**4 if lib is np else torch.relu(-xd) ** 2 / xc**4
    if cutoff is not None:
        t = np.clip(x / cutoff, 0.0, 1.0) if lib is np else torch.clamp(x / cutoff, 0.0, 1.0)
        raw = raw * (1 - t) ** 2 * (1 + 2 * t)
    return raw / (1.0 + raw / cap)


def test_collision_damper_bounded_metric_exact() -> None:
    rng = np.random.default_rng(4)
    x = rng.uniform(0.01, 1.0, size=(3, 40, 1))
    xd = rng.uniform(-3.0, 1.0, size=(3, 40, 1))
    leaf = CollisionDamper(eta=7.0, distance_floor=1e-3, metric_cap=1e4)
    out = leaf(_state(torch.tensor(x), torch.tensor(xd)), {})
    np.testing.assert_allclose(out.metric.numpy(), _damper_metric_oracle(x, xd, 1e-3, 1e4), rtol=1e-13, atol=0)
    np.testing.assert_allclose(out.accel.numpy(), -7.0 * xd, rtol=1e-15)
    assert out.diagonal and out.force is None


def test_collision_damper_matches_raw_metric_when_small() -> None:
    x = np.array([0.3, 0.5, 1.0, 2.0])[None, :, None]
    xd = np.array([-0.2, -0.3, -1.0, -0.5])[None, :, None]
    raw = xd**2 / x**4  # the paper's m = max(−ẋ, 0)² / x⁴ (all approaching here)
    assert raw.max() < 10.0
    out = CollisionDamper(metric_cap=1e4)(_state(torch.tensor(x), torch.tensor(xd)), {})
    # saturation changes m by the factor 1/(1 + m/cap): relative error ≤ m/cap ≤ 1e-3
    np.testing.assert_allclose(out.metric.numpy(), raw, rtol=raw.max() / 1e4 * 1.01)
    # the paper example of the docstring: 0.5 m at 0.3 m/s approaching gives ≈ 1.44
    assert abs(out.metric[0, 1, 0].item() - 0.09 / 0.0625) < 1e-3


@pytest.mark.parametrize("curvature", [False, True])
def test_collision_damper_zero_metric_when_receding(curvature: bool) -> None:
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.5, 2.0, size=(2, 30, 1))
    xd = rng.uniform(0.0, 3.0, size=(2, 30, 1))
    xd[0, :5] = 0.0  # exactly at rest
    leaf = CollisionDamper(curvature=curvature, cutoff=1.0 if curvature else None)
    out = leaf(_state(torch.tensor(x), torch.tensor(xd)), {})
    assert bool((out.metric == 0).all())
    if curvature:
        assert bool((out.force == 0).all())


@pytest.mark.parametrize("curvature", [False, True])
def test_collision_damper_penetration_is_bounded(curvature: bool) -> None:
    x = torch.tensor([0.0, -1e-6, -0.05, -1.0, -1e3, 1e-3, 5e-4], dtype=DT)[None, :, None]
    xd = torch.tensor([-1.0, -1e3, -0.1, -5.0, -1e-3, -2.0, -1e6], dtype=DT)[None, :, None]
    cap, floor = 1e4, 1e-3
    out = CollisionDamper(distance_floor=floor, metric_cap=cap, curvature=curvature)(_state(x, xd), {})
    for value in (out.accel, out.metric) + (() if out.force is None else (out.force,)):
        assert torch.isfinite(value).all()
    m = _damper_metric_oracle(x.numpy(), xd.numpy(), floor, cap)
    assert (m <= cap).all()
    if not curvature:
        # inside the floor the metric is the bounded metric at the floor
        np.testing.assert_allclose(out.metric.numpy(), m, rtol=1e-13)
        assert bool((out.metric <= cap).all()) and bool((out.metric > 0).all())
    else:
        # M = m + ½ ẋ ∂m/∂ẋ stays ≤ 2·cap (and ≥ m); no ∂/∂x term below the floor
        assert bool((out.metric <= 2 * cap).all()) and bool((out.metric >= torch.tensor(m) - 1e-9).all())


def test_collision_damper_cutoff_taper() -> None:
    cutoff = 0.4
    x = torch.linspace(-0.1, 0.8, 91, dtype=DT)[None, :, None]
    xd = torch.full_like(x, -0.7)
    out = CollisionDamper(cutoff=cutoff, distance_floor=1e-3, metric_cap=1e4)(_state(x, xd), {})
    np.testing.assert_allclose(out.metric.numpy(), _damper_metric_oracle(x.numpy(), xd.numpy(), 1e-3, 1e4, cutoff), rtol=1e-13)
    beyond = x >= cutoff
    assert bool((out.metric[beyond] == 0).all())
    assert bool((out.metric[~beyond] > 0).all())


def test_collision_damper_rest_metric_and_repulsion_closed_form() -> None:
    """``rest_speed`` v₀: m = (max(−ẋ,0)² + v₀²)/x⁴ (then taper and cap); ``repulsion`` α, ``length`` ℓ:
    a = −η ẋ + α exp(−x/ℓ), with x clamped at −ℓ inside an obstacle; both 0 give the paper's leaf."""
    rng = np.random.default_rng(11)
    x = rng.uniform(-0.05, 0.3, size=(2, 40, 1))
    xd = rng.uniform(-1.0, 1.0, size=(2, 40, 1))
    xd[0, :5] = 0.0  # at rest: the floor keeps a metric where the paper's is 0
    v0, alpha, ell, eta, cutoff, floor, cap = 0.02, 3.0, 0.04, 5.0, 0.2, 1e-3, 1e4
    leaf = CollisionDamper(eta=eta, rest_speed=v0, repulsion=alpha, length=ell, cutoff=cutoff, distance_floor=floor, metric_cap=cap)
    out = leaf(_state(torch.tensor(x), torch.tensor(xd)), {})
    xc = np.maximum(x, floor)
    raw = (np.maximum(-xd, 0.0) ** 2 + v0**2) / xc**4
    t = np.clip(x / cutoff, 0.0, 1.0)
    raw = raw * (1 - t) ** 2 * (1 + 2 * t)
    np.testing.assert_allclose(out.metric.numpy(), raw / (1 + raw / cap), rtol=1e-13, atol=0)
    np.testing.assert_allclose(out.accel.numpy(), -eta * xd + alpha * np.exp(-np.maximum(x, -ell) / ell), rtol=1e-13)
    near = (x < cutoff) & (xd == 0)
    assert near.any() and bool((out.metric.numpy()[near] > 0).all())
    assert bool(torch.isfinite(out.accel).all()) and out.accel.max().item() <= eta * 1.0 + alpha * np.e + 1e-12
    paper = CollisionDamper(eta=eta, cutoff=cutoff)(_state(torch.tensor(x), torch.tensor(xd)), {})
    assert bool((paper.metric.numpy()[near] == 0).all())  # the option is what makes the difference
    with pytest.raises(ValueError, match="length"):
        CollisionDamper(length=0.0)


def test_sphere_collision_overrides_only_the_sphere_dampers() -> None:
    from rmp_torch import build_rmp_vices_tree
    from rmp_torch.robots import jaco2

    tree = build_rmp_vices_tree(jaco2(), collision={"eta": 4.0}, sphere_collision={"repulsion": 2.0, "rest_speed": 0.01})
    dampers = {n: m for n, m in tree.named_modules() if isinstance(m, CollisionDamper)}
    (sphere,) = [m for n, m in dampers.items() if n.endswith("sphere_damper")]
    (plane,) = [m for n, m in dampers.items() if n.endswith("plane_damper")]
    assert (sphere.repulsion, sphere.rest_speed, float(sphere.eta)) == (2.0, 0.01, 4.0)
    assert (plane.repulsion, plane.rest_speed, float(plane.eta)) == (0.0, 0.0, 4.0)


def test_collision_damper_gds_plain_metric() -> None:
    """docs/maths.md §4: for m = max(−ẋ,0)²/x⁴, M = 2m while approaching and f = m a + 2 m ẋ² / x."""
    rng = np.random.default_rng(6)
    x = rng.uniform(0.1, 1.0, size=(1, 50, 1))
    xd = rng.uniform(-2.0, -0.1, size=(1, 50, 1))
    eta = 3.0
    leaf = CollisionDamper(eta=eta, distance_floor=1e-9, metric_cap=1e30, curvature=True)
    out = leaf(_state(torch.tensor(x), torch.tensor(xd)), {})
    m = xd**2 / x**4
    a = -eta * xd
    np.testing.assert_allclose(out.accel.numpy(), a, rtol=1e-15)
    np.testing.assert_allclose(out.metric.numpy(), 2.0 * m, rtol=1e-12)
    np.testing.assert_allclose(out.force.numpy(), m * a + 2.0 * m * xd**2 / x, rtol=1e-12)
    # without the flag: the plain metric and f = M a (force left to the tree)
    plain = CollisionDamper(eta=eta, distance_floor=1e-9, metric_cap=1e30)(_state(torch.tensor(x), torch.tensor(xd)), {})
    np.testing.assert_allclose(plain.metric.numpy(), m, rtol=1e-12)
    assert plain.force is None


@pytest.mark.parametrize("cutoff", [None, 0.6])
def test_collision_damper_partials_vs_autograd(cutoff: float | None) -> None:
    rng = np.random.default_rng(8)
    # away from the kinks (floor, cutoff, ẋ = 0); includes penetration and large metrics near the cap
    x = np.concatenate([rng.uniform(0.01, 0.55, 30), rng.uniform(0.65, 1.5, 10), [-0.3, -0.01, 0.002, 0.004]])
    xd = np.concatenate([rng.uniform(-3.0, -0.05, 40), [-1.0, -0.2, -0.5, -0.01]])
    cap, floor, eta = 50.0, 1e-3, 4.0
    xt = torch.tensor(x, requires_grad=True)
    xdt = torch.tensor(xd, requires_grad=True)
    # the same bounded metric, written as 1/(1/m + 1/cap): its autograd has no cancellation when m ≫ cap
    raw = _damper_metric_oracle(xt, xdt, floor, cap=math.inf, cutoff=cutoff)
    active = raw > 0  # beyond the cutoff m = 0 (keep 1/raw out of the graph there)
    m = torch.where(active, 1.0 / (1.0 / torch.where(active, raw, torch.ones_like(raw)) + 1.0 / cap), torch.zeros_like(raw))
    dm_dx, dm_dxd = torch.autograd.grad(m.sum(), (xt, xdt))
    leaf = CollisionDamper(eta=eta, distance_floor=floor, metric_cap=cap, cutoff=cutoff, curvature=True)
    mb, px, pxd = leaf.metric_and_partials(torch.tensor(x), torch.tensor(xd))
    np.testing.assert_allclose(mb.numpy(), m.detach().numpy(), rtol=1e-13, atol=0)
    np.testing.assert_allclose(px.numpy(), dm_dx.numpy(), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(pxd.numpy(), dm_dxd.numpy(), rtol=1e-11, atol=1e-12)
    # the leaf's GDS terms: M = m + ½ ẋ ∂m/∂ẋ, f = m a − ½ (∂m/∂x) ẋ²
    out = leaf(_state(torch.tensor(x)[None, :, None], torch.tensor(xd)[None, :, None]), {})
    m_np, gx, gxd = m.detach().numpy(), dm_dx.numpy(), dm_dxd.numpy()
    np.testing.assert_allclose(out.metric[0, :, 0].numpy(), m_np + 0.5 * xd * gxd, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(out.force[0, :, 0].numpy(), m_np * (-eta * xd) - 0.5 * gx * xd**2, rtol=1e-11, atol=1e-12)


def test_collision_damper_rejects_bad_settings() -> None:
    for kwargs in ({"distance_floor": 0.0}, {"metric_cap": -1.0}, {"cutoff": 0.0}):
        with pytest.raises(ValueError):
            CollisionDamper(**kwargs)


# ---------------------------------------------------------------------------------------------
# joint limits (Cheng et al., docs/maths.md §4)
# ---------------------------------------------------------------------------------------------
LOWER = np.array([-1.0, -np.inf, 0.5, -2.0])
UPPER = np.array([1.5, np.inf, 3.0, 2.0])
LIMITED = np.array([True, False, True, True])


def _joint_limit_oracle(q, qd, lam, sigma, b_min, lib=np):
    """docs/maths.md §4's metric with the documented b_min and s clamped to [0, 1]; q, qd ``[..., n]``."""
    lo = np.where(LIMITED, LOWER, 0.0)
    up = np.where(LIMITED, UPPER, 1.0)
    if lib is torch:
        lo, up = torch.tensor(lo), torch.tensor(up)
        s = torch.clamp((q - lo) / (up - lo), 0.0, 1.0)
        exp, pos, neg = torch.exp, torch.clamp(qd, min=0.0), torch.clamp(qd, max=0.0)
    else:
        s = np.clip((q - lo) / (up - lo), 0.0, 1.0)
        exp, pos, neg = np.exp, np.maximum(qd, 0.0), np.minimum(qd, 0.0)
    d = 4 * s * (1 - s)
    au = 1 - exp(-(pos**2) / (2 * sigma**2))
    al = 1 - exp(-(neg**2) / (2 * sigma**2))
    b = s * (au * d + 1 - au) + (1 - s) * (al * d + 1 - al)
    g = lam / (b + b_min) ** 2
    return g * (lib.tensor(LIMITED) if lib is torch else LIMITED)


def _jl(**kwargs) -> JointLimit:
    return JointLimit(torch.tensor(LOWER), torch.tensor(UPPER), torch.tensor(LIMITED), **kwargs)


def test_joint_limit_closed_form() -> None:
    rng = np.random.default_rng(9)
    b = 64
    q = rng.uniform(-2.5, 3.5, size=(b, 1, 4))  # inside and outside the ranges
    qd = rng.normal(scale=0.3, size=(b, 1, 4))
    # constants exact in float32 (see test_leaf_constants_are_not_rounded_to_float32)
    lam, sigma, nu_p, nu_d = 0.0625, 0.25, 0.75, 0.375
    out = _jl(lam=lam, sigma=sigma, nu_p=nu_p, nu_d=nu_d, b_min=1e-3)(_state(torch.tensor(q), torch.tensor(qd)), {})
    np.testing.assert_allclose(out.metric.numpy(), _joint_limit_oracle(q, qd, lam, sigma, 1e-3), rtol=1e-13, atol=0)
    mid = np.where(LIMITED, 0.5 * (np.where(LIMITED, LOWER, 0.0) + np.where(LIMITED, UPPER, 1.0)), 0.0)
    expected_accel = np.where(LIMITED, nu_p * (mid - q) - nu_d * qd, 0.0)
    np.testing.assert_allclose(out.accel.numpy(), expected_accel, rtol=1e-14, atol=1e-15)
    assert out.force is None and out.diagonal


def test_joint_limit_equals_math_md_without_b_min() -> None:
    """G = λ b⁻² exactly (docs/maths.md §4) inside the range when b_min = 0; b is d-weighted as written there."""
    rng = np.random.default_rng(10)
    q = rng.uniform(0.6, 1.4, size=(32, 1, 4))
    qd = rng.normal(scale=0.5, size=(32, 1, 4))
    lam, sigma = 0.015625, 0.125  # exact in float32
    out = _jl(b_min=0.0, lam=lam, sigma=sigma)(_state(torch.tensor(q), torch.tensor(qd)), {})
    lo, up = np.where(LIMITED, LOWER, 0.0), np.where(LIMITED, UPPER, 1.0)
    s = (q - lo) / (up - lo)
    d = 4 * s * (1 - s)
    au = 1 - np.exp(-(np.maximum(qd, 0) ** 2) / (2 * sigma**2))
    al = 1 - np.exp(-(np.minimum(qd, 0) ** 2) / (2 * sigma**2))
    bb = s * (au * d + 1 - au) + (1 - s) * (al * d + 1 - al)
    np.testing.assert_allclose(out.metric.numpy(), np.where(LIMITED, lam / bb**2, 0.0), rtol=1e-13)
    # at rest b = 1: G = λ everywhere in range
    rest = _jl(b_min=0.0, lam=lam, sigma=sigma)(_state(torch.tensor(q), torch.zeros(32, 1, 4, dtype=DT)), {})
    np.testing.assert_allclose(rest.metric.numpy(), np.where(LIMITED, lam, 0.0) * np.ones_like(q), rtol=1e-14)


@pytest.mark.parametrize("curvature", [False, True])
def test_joint_limit_unlimited_joint_is_zero(curvature: bool) -> None:
    rng = np.random.default_rng(11)
    q = torch.tensor(rng.normal(scale=3.0, size=(10, 1, 4)))
    qd = torch.tensor(rng.normal(scale=2.0, size=(10, 1, 4)))
    out = _jl(curvature=curvature)(_state(q, qd), {})
    assert bool((out.metric[..., 1] == 0).all()) and bool((out.accel[..., 1] == 0).all())
    if curvature:
        assert bool((out.force[..., 1] == 0).all())


@pytest.mark.parametrize("curvature", [False, True])
def test_joint_limit_finite_at_limits(curvature: bool) -> None:
    lo, up = np.where(LIMITED, LOWER, 0.0), np.where(LIMITED, UPPER, 1.0)
    q = np.stack([lo, up, lo - 1e-9, up + 1e-9])[:, None, :]
    qd = np.stack([-np.full(4, 10.0), np.full(4, 10.0), -np.full(4, 1e3), np.full(4, 1e3)])[:, None, :]  # into the limit
    b_min, lam = 1e-3, 0.015625
    out = _jl(b_min=b_min, lam=lam, sigma=0.125, curvature=curvature)(_state(torch.tensor(q), torch.tensor(qd)), {})
    for t in (out.metric, out.accel) + (() if out.force is None else (out.force,)):
        assert torch.isfinite(t).all()
    g = _joint_limit_oracle(q, qd, lam, 0.125, b_min)
    # moving into the limit the metric reaches its documented bound λ / b_min²
    np.testing.assert_allclose(g[..., LIMITED], lam / b_min**2, rtol=1e-9)
    if not curvature:
        np.testing.assert_allclose(out.metric.numpy(), g, rtol=1e-12)
    else:
        assert bool((out.metric >= 0).all())


def test_joint_limit_curvature_partials_vs_autograd() -> None:
    rng = np.random.default_rng(12)
    b = 40
    lo, up = np.where(LIMITED, LOWER, 0.0), np.where(LIMITED, UPPER, 1.0)
    q = lo + (up - lo) * rng.uniform(0.02, 0.98, size=(b, 4))
    qd = rng.normal(scale=0.2, size=(b, 4))
    qd[np.abs(qd) < 1e-3] = 0.01
    lam, sigma, nu_p, nu_d, b_min = 0.375, 0.15625, 0.8125, 0.40625, 1e-3  # exact in float32
    qt, qdt = torch.tensor(q, requires_grad=True), torch.tensor(qd, requires_grad=True)
    g = _joint_limit_oracle(qt, qdt, lam, sigma, b_min, lib=torch)
    dg_dq, dg_dqd = torch.autograd.grad(g.sum(), (qt, qdt))  # G is diagonal: ∂G_ii/∂q_i
    out = _jl(lam=lam, sigma=sigma, nu_p=nu_p, nu_d=nu_d, b_min=b_min, curvature=True)(
        _state(torch.tensor(q)[:, None], torch.tensor(qd)[:, None]), {}
    )
    g, dg_dq, dg_dqd = g.detach().numpy(), dg_dq.numpy(), dg_dqd.numpy()
    accel = np.where(LIMITED, nu_p * (0.5 * (lo + up) - q) - nu_d * qd, 0.0)
    np.testing.assert_allclose(out.accel[:, 0].numpy(), accel, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(out.metric[:, 0].numpy(), g + 0.5 * qd * dg_dqd, rtol=1e-11, atol=1e-14)
    # ξ = ½ (∂G/∂q) q̇² with the factor λ included (f = G a − ξ)
    np.testing.assert_allclose(out.force[:, 0].numpy(), g * accel - 0.5 * dg_dq * qd**2, rtol=1e-11, atol=1e-14)
    # and the curvature force really is there (not a vacuous comparison)
    assert np.abs(0.5 * dg_dq * qd**2).max() > 1e-3


def test_leaf_constants_are_not_rounded_to_float32() -> None:
    """float64 evaluation must use the constants as given: λ = 0.01, σ = 0.1, ν = 1e-5 (the
    published defaults) and η = 0.3 are not float32 numbers."""
    q = torch.tensor([[[0.25, 0.0, 1.75, 0.0]]], dtype=DT)  # s = 0.5 on the limited joints
    jl = _jl()(_state(q, torch.zeros_like(q)), {})
    # at rest b = 1, so G = λ / (1 + b_min)², a = ν_p (q₀ − q) = 0 here except joint 3 (q₀ = 0)
    expected = np.where(LIMITED, 0.01 / (1.0 + 1e-3) ** 2, 0.0)
    xd = torch.tensor([[[-0.7]]], dtype=DT)
    damper = CollisionDamper(eta=0.3)(_state(torch.ones_like(xd), xd), {})
    errors = {
        "JointLimit metric (lam)": float(np.max(np.abs(jl.metric[0, 0].numpy() - expected) / np.maximum(expected, 1e-300))),
        "CollisionDamper accel (eta)": abs(damper.accel.item() - 0.21) / 0.21,
    }
    assert max(errors.values()) < 1e-14, f"relative errors {errors} (leaf constants are stored as float32 parameters)"


def test_joint_limit_rejects_empty_range() -> None:
    with pytest.raises(ValueError):
        JointLimit(torch.tensor([1.0]), torch.tensor([1.0]), torch.tensor([True]))


# ---------------------------------------------------------------------------------------------
# joint damping / posture
# ---------------------------------------------------------------------------------------------
def test_joint_damping_closed_form() -> None:
    rng = np.random.default_rng(13)
    q, qd, q0 = rng.normal(size=(3, 1, 5)), rng.normal(size=(3, 1, 5)), rng.normal(size=(3, 5))
    state = _state(torch.tensor(q), torch.tensor(qd))
    out = JointDamping(damping=0.7, weight=0.2)(state, {})
    np.testing.assert_allclose(out.accel.numpy(), -0.7 * qd, rtol=1e-15)
    np.testing.assert_array_equal(out.metric.numpy(), np.full((3, 1, 5), 0.2))
    out = JointDamping(damping=0.7, stiffness=3.0, posture_key="q0")(state, {"q0": torch.tensor(q0)})
    np.testing.assert_allclose(out.accel.numpy(), 3.0 * (q0[:, None] - q) - 0.7 * qd, rtol=1e-14, atol=1e-15)
    out = JointDamping(damping=0.0, stiffness=2.0, posture=torch.tensor(q0[0]))(state, {})
    np.testing.assert_allclose(out.accel.numpy(), 2.0 * (q0[0] - q), rtol=1e-14, atol=1e-15)


def test_joint_limit_margin_is_a_shifted_range() -> None:
    """``margin`` acts on ``[l + m, u − m]``: same outputs as the leaf built on the shifted limits."""
    from rmp_torch.state import TaskState

    lower = torch.tensor([0.5, -math.inf, 1.0], dtype=torch.float64)
    upper = torch.tensor([5.5, math.inf, 5.0], dtype=torch.float64)
    limited = torch.tensor([True, False, True])
    gen = torch.Generator().manual_seed(3)
    q = 0.4 + 5.2 * torch.rand(16, 1, 3, generator=gen, dtype=torch.float64)
    qd = torch.randn(16, 1, 3, generator=gen, dtype=torch.float64)
    state = TaskState.root(q[:, 0], qd[:, 0])
    shifted = JointLimit(lower + 0.15, upper - 0.15, limited, lam=0.1, nu_d=5.0, curvature=True)(state, {})
    margin = JointLimit(lower, upper, limited, lam=0.1, nu_d=5.0, curvature=True, margin=0.15)(state, {})
    for a, b in zip(shifted, margin):
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="margin"):
        JointLimit(lower, upper, limited, margin=2.5)


def test_joint_limit_barrier_pushes_back_only_beyond_the_soft_range() -> None:
    """``nu_b``: ``a += ν_b (clamp(q, l', u') − q)`` on limited joints, with ``[l', u']`` the soft range; metric unchanged."""
    rng = np.random.default_rng(11)
    q = rng.uniform(-2.5, 3.5, size=(64, 1, 4))  # inside and outside the ranges
    qd = rng.normal(scale=0.3, size=(64, 1, 4))
    state = _state(torch.tensor(q), torch.tensor(qd))
    margin, nu_b = 0.25, 40.0
    plain = _jl(lam=0.0625, sigma=0.25, nu_d=0.375, margin=margin)(state, {})
    barrier = _jl(lam=0.0625, sigma=0.25, nu_d=0.375, margin=margin, nu_b=nu_b)(state, {})
    lo = np.where(LIMITED, np.asarray(LOWER) + margin, 0.0)
    hi = np.where(LIMITED, np.asarray(UPPER) - margin, 1.0)
    expected = np.where(LIMITED, nu_b * (np.clip(q, lo, hi) - q), 0.0)
    np.testing.assert_allclose((barrier.accel - plain.accel).numpy(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(barrier.metric.numpy(), plain.metric.numpy())
    outside = (q < lo) | (q > hi)
    assert (outside & np.asarray(LIMITED)).any() and (~outside & np.asarray(LIMITED)).any()  # both cases drawn
