"""A 2-D point robot with a goal attractor and one circular obstacle, integrated for 2 s with
semi-implicit Euler, against a small plain-numpy reference written here (closed-form Jacobians,
metrics and accelerations by hand, ``q̈ = (Σ JᵀMJ)⁻¹ Σ JᵀM(a − J̇q̇)``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rmp_torch import CollisionDamper, DifferentiableMap, DistanceToSpheres, ImpedanceAttractor, RMPTree

#: a float64 regulariser at rounding level: the tree's resolve is M⁺f itself (the default ε is float32's, for every dtype)
EXACT_EPS_REL = 8 * torch.finfo(torch.float64).eps

DT = torch.float64
STEP, STEPS = 0.01, 200  # 2 s
ETA, FLOOR, CAP = 10.0, 1e-3, 1e4

# scenarios (one batch): start, goal, obstacle centre, radius, stiffness
SCENARIOS = {
    "head_on": ((-1.0, 0.0), (2.0, 0.0), (0.5, 0.0), 0.3, 9.0),
    "head_on_stiff": ((-1.0, 0.0), (2.0, 0.0), (0.5, 0.0), 0.3, 100.0),
    "oblique": ((-1.0, 0.12), (2.0, -0.05), (0.5, 0.0), 0.3, 9.0),
    "off_path": ((-1.0, 0.0), (1.0, 0.0), (0.0, 1.0), 0.3, 25.0),
}


def _arrays():
    start = np.array([s[0] for s in SCENARIOS.values()])
    goal = np.array([s[1] for s in SCENARIOS.values()])
    centre = np.array([s[2] for s in SCENARIOS.values()])
    radius = np.array([s[3] for s in SCENARIOS.values()])
    kp = np.array([s[4] for s in SCENARIOS.values()])
    return start, goal, centre, radius, kp


# ---------------------------------------------------------------------------------------------
# the numpy reference
# ---------------------------------------------------------------------------------------------
def reference_qdd(q, qd, goal, centre, radius, kp, damper: bool = True):
    """One sample: attractor on (q, 0) ∈ R³ (J = [I₂; 0], J̇q̇ = 0, M = I₃) + damper on ‖q − c‖ − R."""
    jac_a = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    x, xd = np.array([q[0], q[1], 0.0]), jac_a @ qd
    g = np.array([goal[0], goal[1], 0.0])
    a_att = kp * (g - x) - 2.0 * np.sqrt(kp) * xd
    metric = jac_a.T @ jac_a
    force = jac_a.T @ a_att
    if damper:
        diff = q - centre
        r = np.linalg.norm(diff)
        n = diff / r  # J = nᵀ
        d, dd = r - radius, n @ qd
        curv = (qd @ qd - dd**2) / r  # J̇q̇ of the distance
        m_raw = max(-dd, 0.0) ** 2 / max(d, FLOOR) ** 4
        m = m_raw / (1.0 + m_raw / CAP)
        a_c = -ETA * dd
        metric = metric + m * np.outer(n, n)
        force = force + n * m * (a_c - curv)
    return np.linalg.solve(metric, force)


def reference_trajectory(damper: bool = True) -> np.ndarray:
    start, goal, centre, radius, kp = _arrays()
    traj = np.zeros((STEPS + 1, len(start), 2, 2))  # [t, B, (q, qd), 2]
    q, qd = start.copy(), np.zeros_like(start)
    traj[0, :, 0], traj[0, :, 1] = q, qd
    for t in range(STEPS):
        qdd = np.stack([reference_qdd(q[i], qd[i], goal[i], centre[i], radius[i], kp[i], damper) for i in range(len(start))])
        qd = qd + STEP * qdd
        q = q + STEP * qd
        traj[t + 1, :, 0], traj[t + 1, :, 1] = q, qd
    return traj


# ---------------------------------------------------------------------------------------------
# the RMP trees
# ---------------------------------------------------------------------------------------------
def _embed(q: torch.Tensor) -> torch.Tensor:
    return torch.stack([q[0], q[1], torch.zeros_like(q[0])])


def tree_with_spheres() -> RMPTree:
    """Obstacle as a context sphere on the 3-D embedding (the DistanceToSpheres path)."""
    tree = RMPTree(2, eps_rel=EXACT_EPS_REL)
    point = tree.add_map("point", DifferentiableMap(_embed, 3))
    point.add_leaf("goal", ImpedanceAttractor())
    point.add_map("dist", DistanceToSpheres()).add_leaf("damper", CollisionDamper(eta=ETA, distance_floor=FLOOR, metric_cap=CAP))
    return tree


def tree_with_circle(centre, radius) -> RMPTree:
    """Obstacle as a scalar DifferentiableMap ``q ↦ ‖q − c‖ − R`` (one scenario per tree)."""
    c = torch.tensor(centre, dtype=DT)
    tree = RMPTree(2, eps_rel=EXACT_EPS_REL)
    tree.add_map("point", DifferentiableMap(_embed, 3)).add_leaf("goal", ImpedanceAttractor())
    circle = tree.add_map("dist", DifferentiableMap(lambda q: (torch.sqrt(((q - c) ** 2).sum()) - radius)[None], 1))
    circle.add_leaf("damper", CollisionDamper(eta=ETA, distance_floor=FLOOR, metric_cap=CAP))
    return tree


def simulate(tree: RMPTree, start, goal, centre, radius, kp, spheres: bool) -> np.ndarray:
    b = start.shape[0]
    ctx = {
        "goal_position": torch.tensor(np.concatenate([goal, np.zeros((b, 1))], axis=1)),
        "stiffness_position": torch.tensor(np.repeat(kp[:, None], 3, axis=1)),
    }
    if spheres:
        ctx["sphere_centers"] = torch.tensor(np.concatenate([centre, np.zeros((b, 1))], axis=1))[:, None]
        ctx["sphere_radii"] = torch.tensor(radius)[:, None]
    q, qd = torch.tensor(start), torch.zeros(b, 2, dtype=DT)
    traj = np.zeros((STEPS + 1, b, 2, 2))
    traj[0, :, 0] = start
    for t in range(STEPS):
        qdd = tree(q, qd, ctx).qdd
        qd = qd + STEP * qdd
        q = q + STEP * qd
        traj[t + 1, :, 0], traj[t + 1, :, 1] = q.numpy(), qd.numpy()
    return traj


@pytest.fixture(scope="module")
def reference() -> np.ndarray:
    return reference_trajectory()


@pytest.fixture(scope="module")
def rmp_trajectory() -> np.ndarray:
    start, goal, centre, radius, kp = _arrays()
    return simulate(tree_with_spheres(), start, goal, centre, radius, kp, spheres=True)


def test_single_step_matches_reference() -> None:
    rng = np.random.default_rng(0)
    start, goal, centre, radius, kp = _arrays()
    tree = tree_with_spheres()
    b = len(start)
    ctx = {
        "goal_position": torch.tensor(np.concatenate([goal, np.zeros((b, 1))], axis=1)),
        "stiffness_position": torch.tensor(np.repeat(kp[:, None], 3, axis=1)),
        "sphere_centers": torch.tensor(np.concatenate([centre, np.zeros((b, 1))], axis=1))[:, None],
        "sphere_radii": torch.tensor(radius)[:, None],
    }
    for _ in range(5):
        direction = rng.normal(size=(b, 2))
        q = centre + direction / np.linalg.norm(direction, axis=1, keepdims=True) * (radius[:, None] + rng.uniform(0.01, 0.5, size=(b, 1)))
        qd = rng.normal(size=(b, 2))
        qdd = tree(torch.tensor(q), torch.tensor(qd), ctx).qdd.numpy()
        expected = np.stack([reference_qdd(q[i], qd[i], goal[i], centre[i], radius[i], kp[i]) for i in range(b)])
        np.testing.assert_allclose(qdd, expected, rtol=0, atol=1e-10 * max(1.0, np.abs(expected).max()))  # M up to 1e4-conditioned


def test_trajectory_matches_reference(reference, rmp_trajectory) -> None:
    np.testing.assert_allclose(rmp_trajectory, reference, rtol=0, atol=1e-8)
    # the damper shaped the trajectory: it differs from the obstacle-free one
    free = reference_trajectory(damper=False)
    assert np.abs(free[-1, 0, 0] - reference[-1, 0, 0]).max() > 0.1


def test_circle_map_trajectory_matches_reference(reference) -> None:
    """Same scenario with the obstacle written as a scalar DifferentiableMap (oblique approach)."""
    start, goal, centre, radius, kp = _arrays()
    i = list(SCENARIOS).index("oblique")
    sl = slice(i, i + 1)
    tree = tree_with_circle(tuple(centre[i]), float(radius[i]))
    traj = simulate(tree, start[sl], goal[sl], centre[sl], radius[sl], kp[sl], spheres=False)
    np.testing.assert_allclose(traj[:, 0], reference[:, i], rtol=0, atol=1e-8)


def _distances(traj: np.ndarray) -> np.ndarray:
    _, _, centre, radius, _ = _arrays()
    return np.linalg.norm(traj[:, :, 0] - centre[None], axis=-1) - radius[None]


def _approach_speed(traj: np.ndarray, i: int) -> np.ndarray:
    """``−ḋ = −nᵀq̇`` of scenario ``i`` over time."""
    _, _, centre, _, _ = _arrays()
    diff = traj[:, i, 0] - centre[i]
    return -((diff / np.linalg.norm(diff, axis=-1, keepdims=True)) * traj[:, i, 1]).sum(-1)


def test_approach_is_slowed_and_never_penetrates(rmp_trajectory) -> None:
    free = reference_trajectory(damper=False)
    d_rmp, d_free = _distances(rmp_trajectory), _distances(free)
    for name in ("head_on", "head_on_stiff", "oblique"):
        i = list(SCENARIOS).index(name)
        assert d_free[:, i].min() < -0.1, f"{name}: the obstacle is not on the free path"
        assert d_rmp[:, i].min() > 0.0, f"{name}: penetrated ({d_rmp[:, i].min():.3e})"
        # at equal distance from the obstacle the damped robot approaches more slowly than the
        # free one, and much more slowly close to it
        hit = int(np.argmax(d_free[:, i] < 0.0))
        free_d, free_v = d_free[: hit + 1, i][::-1], _approach_speed(free, i)[: hit + 1][::-1]  # increasing distance
        assert (np.diff(free_d) > 0).all()
        v = _approach_speed(rmp_trajectory, i)
        window = (d_rmp[:, i] < 1.0) & (v > 0)
        assert window.sum() > 20
        ratio = v[window] / np.interp(d_rmp[window, i], free_d, free_v)
        assert ratio.max() < 1.0, name
        closest = int(np.argmin(d_rmp[:, i]))
        assert v[closest] < 0.1 * np.interp(d_rmp[closest, i], free_d, free_v), name
    # the stiff push gets close (within 5 cm) but stays out; head-on runs come to (near) rest in front
    i = list(SCENARIOS).index("head_on_stiff")
    assert 0.0 < d_rmp[:, i].min() < 0.05
    for name in ("head_on", "head_on_stiff"):
        i = list(SCENARIOS).index(name)
        assert abs(rmp_trajectory[-1, i, 0, 1]) < 1e-12 and np.linalg.norm(rmp_trajectory[-1, i, 1]) < 0.15


def test_reaches_goal_when_obstacle_is_off_path(rmp_trajectory) -> None:
    _, goal, _, _, _ = _arrays()
    i = list(SCENARIOS).index("off_path")
    assert np.linalg.norm(rmp_trajectory[-1, i, 0] - goal[i]) < 5e-3
    assert np.linalg.norm(rmp_trajectory[-1, i, 1]) < 5e-2
    assert _distances(rmp_trajectory)[:, i].min() > 0.3
