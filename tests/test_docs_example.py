"""The user-extension example of docs/custom_leaf.md (docs/examples/point_robot.py) against closed forms.

The example's own task map and leaves go through the library's tree; the resolved ``q̈`` must equal the
hand-written Sherman–Morrison formula, that formula must equal a dense solve of ``Σ JᵀGJ``, the task map's
Jacobian and curvature must match central finite differences, and the rollout must reach the goal around the
circle (which the goal-only tree runs into).  A change to the extension API (``TaskMap``, ``Leaf``,
``LeafOutput``, ``TaskState``, ``RMPTree.add_map`` / ``add_leaf``) breaks these."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch

_PATH = Path(__file__).resolve().parents[1] / "docs" / "examples" / "point_robot.py"
_SPEC = importlib.util.spec_from_file_location("point_robot_example", _PATH)
example = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(example)


def _random_states(rng: np.random.Generator, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """States around the circle of sample 0, from inside it (below the metric's floor) to 1.5 m away."""
    direction = rng.normal(size=(batch, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    dist = rng.uniform(0.05, 1.8, size=(batch, 1))  # from the centre: inside the 0.3 m circle too
    q = example.CENTERS[0] + direction * dist
    return q, rng.normal(scale=0.8, size=(batch, 2))


def _context(batch: int) -> dict[str, torch.Tensor]:
    return example.make_context(
        np.repeat(example.GOALS[:1], batch, 0), np.repeat(example.CENTERS[:1], batch, 0), np.repeat(example.RADII[:1], batch, 0)
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_resolved_qdd_matches_closed_form(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q, qd = _random_states(rng, 64)
    qdd = example.build_tree()(torch.as_tensor(q), torch.as_tensor(qd), _context(64)).qdd.numpy()
    goal, center, radius = example.GOALS[0], example.CENTERS[0], float(example.RADII[0])
    expected = np.stack([example.closed_form_qdd(q[i], qd[i], goal, center, radius) for i in range(64)])
    # the metric reaches μ/x_min² = 1e5 inside the circle: allow that conditioning times float64 rounding
    np.testing.assert_allclose(qdd, expected, rtol=1e-9, atol=1e-9)


def test_closed_form_is_the_dense_solve() -> None:
    """The Sherman–Morrison formula against ``np.linalg.solve`` of the assembled ``M = Σ JᵀGJ``, ``f = Σ JᵀG(a − J̇q̇)``."""
    rng = np.random.default_rng(3)
    q, qd = _random_states(rng, 16)
    goal, center, radius = example.GOALS[0], example.CENTERS[0], float(example.RADII[0])
    k, w = example.STIFFNESS, example.WEIGHT
    for qi, vi in zip(q, qd):
        r = np.linalg.norm(qi - center)
        jac = ((qi - center) / r)[None, :]  # J of the distance, [1, 2]
        x, xd = r - radius, float((jac @ vi)[0])
        jdqd = (vi @ vi - xd**2) / r
        g = example.MU / max(x, example.FLOOR) ** 2
        a_obs = example.ALPHA * math.exp(-x / example.LENGTH) - example.ETA * xd
        a_goal = k * (goal - qi) - 2 * math.sqrt(k) * vi
        metric = w * np.eye(2) + g * jac.T @ jac
        force = w * a_goal + (jac.T * g * (a_obs - jdqd))[:, 0]
        np.testing.assert_allclose(
            example.closed_form_qdd(qi, vi, goal, center, radius), np.linalg.solve(metric, force), rtol=1e-10, atol=1e-10
        )


def test_circle_distance_against_finite_differences() -> None:
    rng = np.random.default_rng(4)
    q, qd = _random_states(rng, 8)
    ctx = _context(8)
    center, radius = ctx[example.CENTER_KEY], ctx[example.RADIUS_KEY]
    task_map = example.CircleDistance()

    def state(qq: torch.Tensor):
        return task_map(example.TaskState.root(qq, torch.as_tensor(qd)), ctx)

    def distance(qq: torch.Tensor) -> torch.Tensor:
        return torch.linalg.vector_norm(qq - center, dim=-1) - radius

    q_t = torch.as_tensor(q)
    out = state(q_t)
    torch.testing.assert_close(out.x[:, 0, 0], distance(q_t), rtol=0, atol=1e-14)
    h = 1e-6
    fd_jac = torch.stack([(distance(q_t + h * e) - distance(q_t - h * e)) / (2 * h) for e in torch.eye(2, dtype=q_t.dtype)], -1)
    torch.testing.assert_close(out.J[:, 0, 0], fd_jac, rtol=0, atol=1e-8)
    torch.testing.assert_close(out.xd[:, 0, 0], (fd_jac * torch.as_tensor(qd)).sum(-1), rtol=0, atol=1e-8)
    # J̇q̇ = d/dt (J(q + t q̇)) q̇ at t = 0
    v = torch.as_tensor(qd)
    fd_curv = ((state(q_t + h * v).J - state(q_t - h * v).J)[:, 0, 0] * v).sum(-1) / (2 * h)
    torch.testing.assert_close(out.Jdqd[:, 0, 0], fd_curv, rtol=0, atol=1e-6)


def test_leaf_terms_are_the_hand_pullbacks() -> None:
    """``keep=True`` exposes each leaf pulled back to the root: the obstacle's is ``(m (a − c) n, m n nᵀ)``."""
    rng = np.random.default_rng(5)
    q, qd = _random_states(rng, 4)
    result = example.build_tree()(torch.as_tensor(q), torch.as_tensor(qd), _context(4), keep=True)
    force, metric = (t.numpy() for t in result.leaf_terms["avoid_circle"])
    center, radius = example.CENTERS[0], float(example.RADII[0])
    for i in range(4):
        r = np.linalg.norm(q[i] - center)
        n = (q[i] - center) / r
        x, xd = r - radius, float(n @ qd[i])
        g = example.MU / max(x, example.FLOOR) ** 2
        a = example.ALPHA * math.exp(-x / example.LENGTH) - example.ETA * xd
        np.testing.assert_allclose(metric[i], g * np.outer(n, n), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(force[i], g * (a - (qd[i] @ qd[i] - xd**2) / r) * n, rtol=1e-11, atol=1e-11)


def test_goal_only_tree_is_the_attractor() -> None:
    rng = np.random.default_rng(6)
    q, qd = _random_states(rng, 8)
    qdd = example.build_tree(obstacle=False)(torch.as_tensor(q), torch.as_tensor(qd), _context(8)).qdd.numpy()
    k = example.STIFFNESS
    np.testing.assert_allclose(qdd, k * (example.GOALS[0] - q) - 2 * math.sqrt(k) * qd, rtol=1e-12, atol=1e-12)


def test_point_goes_around_the_circle_to_the_goal() -> None:
    context = example.make_context(example.GOALS, example.CENTERS, example.RADII)
    path = example.simulate(example.build_tree(), example.STARTS, context)
    free = example.simulate(example.build_tree(obstacle=False), example.STARTS, context)
    # the circle blocks the straight line: the goal-only robot runs through it
    assert (example.circle_distance(free).min(0) < -0.1).all()
    assert (example.circle_distance(path).min(0) > 0.02).all()
    assert (np.linalg.norm(path[-1] - example.GOALS, axis=-1) < 5e-3).all()
