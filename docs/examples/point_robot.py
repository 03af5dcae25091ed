"""A 2-D point robot steered by an RMP tree whose task map and leaves are written here, on the library's API.

The robot is a unit point mass at ``q ∈ R²`` (m) with ``q̈`` as its command.  The tree has two leaves:

* :class:`GoalAttractor` on the configuration space itself: ``a = k (g − q) − 2√k q̇``, metric ``w I₂``;
* :class:`ObstacleAvoidance` on the distance to a circle (the task map :class:`CircleDistance`,
  ``x = ‖q − c‖ − R``): ``a = α exp(−x/ℓ) − η ẋ``, metric ``μ / max(x, x_min)²`` (grows near the circle).

The resolved acceleration has a closed form (:func:`closed_form_qdd`, Sherman–Morrison on
``w I + m n nᵀ``), and :func:`simulate` integrates the robot around the circle to the goal.
Run ``python docs/examples/point_robot.py`` to see both checks; ``tests/test_docs_example.py`` asserts them.
See ``docs/custom_leaf.md`` for the walk-through.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from rmp_torch import Leaf, LeafOutput, RMPTree, TaskMap, TaskState

#: Context keys of the example (one entry per sample of the batch).
GOAL_KEY, CENTER_KEY, RADIUS_KEY = "goal", "circle_center", "circle_radius"
#: Leaf settings of the example: attractor stiffness k (1/s²) and metric weight w; obstacle repulsion α (m/s²),
#: length ℓ (m), damping η (1/s), metric scale μ (m²) and distance floor x_min (m).
STIFFNESS, WEIGHT = 4.0, 1.0
ALPHA, LENGTH, ETA, MU, FLOOR = 10.0, 0.1, 4.0, 0.1, 1e-3
#: A float64 regulariser at rounding level, so that the tree's resolve is ``M⁻¹ f`` to float64 precision
#: (the default regulariser is sized for float32 and would differ from the closed form by ~1e-6 relative).
EXACT_EPS_REL = 8 * torch.finfo(torch.float64).eps


# ---------------------------------------------------------------------------------------------
# the user's task map
# ---------------------------------------------------------------------------------------------
class CircleDistance(TaskMap):
    """Signed distance from the point to a circle: parent ``x [B, 1, 2]`` (m) → ``x = ‖p − c‖ − R`` ``[B, 1, 1]`` (m).

    With ``n = (p − c)/‖p − c‖``: Jacobian ``nᵀ J_parent`` and curvature ``nᵀ J̇q̇_parent + (‖ṗ‖² − (nᵀṗ)²)/‖p − c‖``
    (the rate of change of ``n`` along ``ṗ``, dotted with ``ṗ``).  Context: ``circle_center [B, 2]`` (m),
    ``circle_radius [B]`` (m, ≥ 0).
    """

    def __init__(self, center_key: str = CENTER_KEY, radius_key: str = RADIUS_KEY) -> None:
        super().__init__()
        self.center_key, self.radius_key = center_key, radius_key

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        # trailing shapes after the batch dims: the tree checks them (and the dtype) before calling forward
        return {self.center_key: (2,), self.radius_key: ()}

    def context_domains(self) -> dict[str, tuple[str, str | None]]:
        return {self.radius_key: ("nonnegative", None)}

    def forward(self, parent: TaskState, context: dict[str, Tensor]) -> TaskState:
        p, pd = parent.x[:, 0], parent.xd[:, 0]  # [B, 2], [B, 2]
        diff = p - context[self.center_key]
        # a floor under the norm keeps x and its gradient finite with the point exactly at the centre
        dist = torch.sqrt((diff * diff).sum(-1) + 1e-18)  # [B]
        normal = diff / dist[:, None]
        x = dist - context[self.radius_key]
        xd = (normal * pd).sum(-1)
        curvature = ((pd * pd).sum(-1) - xd**2) / dist
        # chain rule to the root, so that the leaf on this space pulls back in one step
        parent_j, parent_jdqd = parent.root_jacobian()  # [B, 1, 2, n], [B, 1, 2]
        jac = normal[:, None, None, :] @ parent_j  # [B, 1, 1, n]
        jdqd = (normal * parent_jdqd[:, 0]).sum(-1) + curvature
        return TaskState(x=x[:, None, None], xd=xd[:, None, None], J=jac, Jdqd=jdqd[:, None, None])


# ---------------------------------------------------------------------------------------------
# the user's leaves
# ---------------------------------------------------------------------------------------------
class GoalAttractor(Leaf):
    """``a = k (g − x) − 2√k ẋ`` (critically damped for unit mass), diagonal metric ``w I`` on an ``[B, K, m]`` space.

    Context: ``goal [B, m]`` (m).
    """

    def __init__(self, stiffness: float = STIFFNESS, weight: float = WEIGHT, goal_key: str = GOAL_KEY) -> None:
        super().__init__()
        self.stiffness, self.weight, self.goal_key = stiffness, weight, goal_key

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        return {self.goal_key: (None,)}

    def forward(self, state: TaskState, context: dict[str, Tensor]) -> LeafOutput:
        goal = context[self.goal_key][:, None, :]  # [B, 1, m]
        accel = self.stiffness * (goal - state.x) - 2.0 * math.sqrt(self.stiffness) * state.xd
        # a metric with the acceleration's shape is read as diagonal; [B, K, m, m] would be a full metric
        return LeafOutput(accel, torch.full_like(accel, self.weight))


class ObstacleAvoidance(Leaf):
    """On a distance space ``[B, K, 1]``: ``a = α exp(−x/ℓ) − η ẋ``, metric ``μ / max(x, x_min)²`` (diagonal).

    Repulsion that fades over ``ℓ`` plus damping of the distance rate; the metric makes the leaf win over the
    attractor near the obstacle and fade far from it.  The floor ``x_min`` bounds the metric inside the obstacle.
    """

    def __init__(self, alpha: float = ALPHA, length: float = LENGTH, eta: float = ETA, mu: float = MU, floor: float = FLOOR) -> None:
        super().__init__()
        self.alpha, self.length, self.eta, self.mu, self.floor = alpha, length, eta, mu, floor

    def forward(self, state: TaskState, context: dict[str, Tensor]) -> LeafOutput:
        x, xd = state.x, state.xd
        accel = self.alpha * torch.exp(-x / self.length) - self.eta * xd
        metric = self.mu / torch.clamp(x, min=self.floor) ** 2
        return LeafOutput(accel, metric)


def build_tree(eps_rel: float | None = EXACT_EPS_REL, obstacle: bool = True) -> RMPTree:
    """The point robot's tree: the attractor on the root, the avoidance leaf on :class:`CircleDistance`."""
    tree = RMPTree(2, eps_rel=eps_rel)
    tree.add_leaf("goal_attractor", GoalAttractor())
    if obstacle:
        tree.add_map("circle", CircleDistance()).add_leaf("avoid_circle", ObstacleAvoidance())
    return tree


def make_context(goal: np.ndarray, center: np.ndarray, radius: np.ndarray) -> dict[str, Tensor]:
    """float64 context tensors from ``goal [B, 2]``, ``center [B, 2]``, ``radius [B]`` (the tree does not broadcast)."""
    return {
        GOAL_KEY: torch.as_tensor(goal, dtype=torch.float64),
        CENTER_KEY: torch.as_tensor(center, dtype=torch.float64),
        RADIUS_KEY: torch.as_tensor(radius, dtype=torch.float64),
    }


# ---------------------------------------------------------------------------------------------
# the closed form, in plain numpy
# ---------------------------------------------------------------------------------------------
def closed_form_qdd(
    q: np.ndarray, qd: np.ndarray, goal: np.ndarray, center: np.ndarray, radius: float, obstacle: bool = True
) -> np.ndarray:
    """``q̈ = (Σ Jᵢᵀ Gᵢ Jᵢ)⁻¹ Σ Jᵢᵀ Gᵢ (aᵢ − J̇ᵢq̇)`` for one sample, written out by hand.

    Attractor: ``J = I``, ``G = w I``, ``J̇q̇ = 0``.  Obstacle: ``J = nᵀ``, ``G = m``, ``J̇q̇ = c``.  So
    ``M = w I + m n nᵀ`` and ``f = w a_g + m (a_o − c) n``; Sherman–Morrison gives
    ``M⁻¹ = (I − m/(w + m) n nᵀ) / w``.
    """
    a_goal = STIFFNESS * (goal - q) - 2.0 * math.sqrt(STIFFNESS) * qd
    if not obstacle:
        return a_goal
    diff = q - center
    dist = float(np.linalg.norm(diff))
    n = diff / dist
    x, xd = dist - radius, float(n @ qd)
    curvature = (float(qd @ qd) - xd**2) / dist
    m = MU / max(x, FLOOR) ** 2
    a_obs = ALPHA * math.exp(-x / LENGTH) - ETA * xd
    force = WEIGHT * a_goal + m * (a_obs - curvature) * n
    return (force - m / (WEIGHT + m) * n * float(n @ force)) / WEIGHT


# ---------------------------------------------------------------------------------------------
# a rollout
# ---------------------------------------------------------------------------------------------
def simulate(tree: RMPTree, start: np.ndarray, context: dict[str, Tensor], steps: int = 800, dt: float = 0.01) -> np.ndarray:
    """Semi-implicit Euler from rest at ``start [B, 2]``: ``[steps + 1, B, 2]`` positions (m)."""
    q = torch.as_tensor(start, dtype=torch.float64)
    qd = torch.zeros_like(q)
    path = [q.numpy().copy()]
    for _ in range(steps):
        qdd = tree(q, qd, context).qdd
        qd = qd + dt * qdd
        q = q + dt * qd
        path.append(q.numpy().copy())
    return np.stack(path)


#: Three starts behind a circle that blocks the straight line to the goal.
STARTS = np.array([[-1.0, 0.1], [-1.0, -0.2], [-0.8, 0.35]])
GOALS = np.array([[1.5, 0.0], [1.5, 0.1], [1.5, -0.1]])
CENTERS = np.array([[0.25, 0.0], [0.25, 0.0], [0.25, 0.0]])
RADII = np.array([0.3, 0.3, 0.3])


def circle_distance(path: np.ndarray, center: np.ndarray = CENTERS, radius: np.ndarray = RADII) -> np.ndarray:
    """``[T, B]`` distance of each position in ``path [T, B, 2]`` to the circle's edge (negative inside), m."""
    return np.linalg.norm(path - center[None], axis=-1) - radius[None]


def main() -> None:
    context = make_context(GOALS, CENTERS, RADII)
    tree = build_tree()
    rng = np.random.default_rng(0)
    q = STARTS + rng.normal(scale=0.3, size=STARTS.shape)
    qd = rng.normal(size=STARTS.shape)
    qdd = tree(torch.as_tensor(q), torch.as_tensor(qd), context).qdd.numpy()
    expected = np.stack([closed_form_qdd(q[i], qd[i], GOALS[i], CENTERS[i], RADII[i]) for i in range(len(q))])
    print(f"resolved q̈ vs closed form: max |difference| = {np.abs(qdd - expected).max():.2e} m/s²")
    path = simulate(tree, STARTS, context)
    free = simulate(build_tree(obstacle=False), STARTS, context)
    print(f"final distance to the goal: {np.linalg.norm(path[-1] - GOALS, axis=-1).round(4)} m")
    print(f"closest approach to the circle: {circle_distance(path).min(0).round(3)} m (goal only: {circle_distance(free).min(0).round(3)})")


if __name__ == "__main__":
    main()
