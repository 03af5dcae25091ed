"""A structured PPO actor with the RMP tree inside it, so PPO's gradient reaches the learned metrics.

Why: collectors run under ``torch.no_grad()`` and PPO only re-scores the stored action (docs/modelling.md, Tool notes),
so a metric computed inside an env transform (``RMPVICESTransform(learn_metric=True)``) is learned only
as a black-box action dimension.  Here the tree moves into the policy (RMP²-style): the loss re-evaluates
the actor on the stored states and differentiates the log-probability of the stored joint acceleration
through the tree's resolve ``q̈ = M⁺ f`` into the metric parameters.

Pipeline (one agent step)::

    "observation" ─ 2×64 tanh trunk ─┬─ vices_head (12) ─ tanh ─ VICES command (docs/maths.md §6) ─ goal pose ─┐
                                     └─ metric_head (13) ─ tanh ─ metrics (rmp_torch.metric) ──────────────────┤
    ("robot", q, qd, ee pose, base pose), ("obstacles", …) ──────────────────── RMP-VICES tree (learned_metric) ┴→ loc = q̈ [*B, 7]
    loc, scale (state-independent) → IndependentNormal → "action" = sampled q̈ (rad/s²), "action_log_prob"
    (noise="metric": loc, scale and the tree's root metric M → MetricShapedNormal, see below)

and in the env, :class:`rmp_torch.transforms.InverseDynamicsTransform` turns the sampled ``q̈`` into ``τ = M_q q̈ + b`` (clipped to
the torque limits), re-evaluated on the current state at every control tick of the agent step while
:class:`rmp_torch.transforms.AgentRateTransform` holds ``q̈`` (its ``HELD_ACCELERATION_KEY``).

Distribution choice: a diagonal **Normal over joint accelerations** with a learned state-independent std
(``AddStateIndependentNormalScale``, initial std ``init_std`` rad/s²), not a TanhNormal: the tree's ``q̈`` is
already bounded by the resolve's acceleration cap and the torque clip bounds what reaches the robot, the
Normal's mean *is* the RMP-VICES acceleration (the deterministic policy is the tree's ``q̈`` exactly), and its
log-probability and entropy are analytic.  The action spec is ``Unbounded [*B, 7]``.

Exploration noise (``noise``): ``"isotropic"`` is the diagonal Normal above — its noise is added after the
tree, so the tree's collision avoidance and joint-limit leaves do not shape it.  ``"metric"``
(:class:`MetricShapedNormal`) keeps the same mean and learned std ``σ`` but gives the Normal the precision
``D⁻¹ (I + M/m0) D⁻¹`` with ``D = diag(σ)`` and ``M [*B, n, n]`` the tree's root metric at that state (the resolve
computes it anyway), i.e. the covariance ``D (I + M/m0)⁻¹ D ⪯ D²``: at most ``σ`` in every direction, and shrunk
along the directions the leaves weight heavily (an approaching obstacle's collision metric, a joint limit).
``m0`` (``metric_scale``) is a fixed reference metric scale: directions with ``M ≫ m0`` get little noise.

Differences from ``RMPVICESTransform``: the tree runs at the agent rate (once per agent step, on the state
at its start), and during an agent step the joint acceleration, not the goal pose, is held.

Initialisation: the trunk and ``vices_head`` as trainers/models.py's actor (orthogonal, zero biases);
``metric_head`` has zero weights and biases, so the metrics start exactly at the paper's (``I₃``, scale 1).
The tree's constants are not trained (``requires_grad=False``); the trunk, both heads and the std are.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import Tensor, nn
from torch.distributions import MultivariateNormal
from torchrl.data import Composite
from torchrl.envs import ExplorationType
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor

from rmp_torch.controllers import POSITION_SCALE, ROTATION_SCALE, STIFFNESS_RANGE, goal_command
from rmp_torch.metric import COLLISION_SCALE, DIAGONAL_SCALE, METRIC_ACTION_SIZE, OFF_DIAGONAL_SCALE, scale_metric_action
from rmp_torch.rmp_vices import build_rmp_vices_tree
from rmp_torch.robots import jaco2
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.schema import tree_context
from rmp_torch.transforms import (
    OBSTACLE_KEYS,
    OPTIONAL_OBSTACLE_KEYS,
    VICES_ACTION_SIZE,
)
from rmp_torch.tree_config import RMPVICESTreeConfig, default_tree_config

#: State entries the policy reads (besides ``"observation"``): robot state and scene, as the env writes them.
POLICY_ROBOT_KEYS = ("q", "qd", "ee_position", "ee_rotation", "base_position", "base_rotation")
#: The scene, with the entries only some tree options read (``plane_hand_contact`` for ``hand_geoms`` /
#: ``contact_plane_collision``, the plane rates for ``moving_planes``): every env of ``envs`` publishes them, and a
#: TensorDictModule's in_keys are fixed, so the policy reads them whatever its tree (unused entries pass through).
POLICY_OBSTACLE_KEYS = (*OBSTACLE_KEYS, *OPTIONAL_OBSTACLE_KEYS)
POLICY_IN_KEYS = ["observation", *[("robot", k) for k in POLICY_ROBOT_KEYS], *[("obstacles", k) for k in POLICY_OBSTACLE_KEYS]]
#: ``noise`` options of :class:`StructuredRMPPolicy`: where the exploration noise of ``q̈`` comes from.
NOISE_TYPES = ("isotropic", "metric")
#: Actor output with ``noise="metric"``: the tree's root metric ``M [*B, n, n]`` the Normal's precision is built from.
METRIC_KEY = "rmp_metric"


def _orthogonal_(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def metric_noise_scale_tril(scale: Tensor, metric: Tensor, metric_scale: float = 1.0) -> Tensor:
    """Lower Cholesky factor ``L [*B, n, n]`` of the covariance ``Σ = D (I + M/m0)⁻¹ D`` (``L Lᵀ = Σ``).

    Args:
        scale: ``σ [*B, n]`` (or broadcastable), the std along every direction where ``M`` is 0, rad/s².
        metric: ``M [*B, n, n]``, the RMP tree's root metric (positive semi-definite; symmetrised here, since
            the tree's sums of ``Jᵀ G J`` are symmetric only up to rounding).
        metric_scale: ``m0 > 0``: along an eigenvector of ``M`` with eigenvalue ``m0`` the variance is halved
            (for an isotropic ``σ``).

    ``A = I + M/m0`` has eigenvalues ``≥ 1``, so its Cholesky factorisation cannot fail in exact arithmetic; it is
    done in float64 whatever the input dtype, so that float32 rounding of a large collision metric cannot break
    it (door states reach eigenvalues ~2e2 next to obstacles; tests/test_metric.py factorises 1e6).
    ``Σ⁻¹ = D⁻¹ A D⁻¹`` is never inverted explicitly: with the reversal permutation ``J``, ``chol(J A J) = K``
    gives ``A = U Uᵀ`` with the upper factor ``U = J K J``, so ``A⁻¹ = U⁻ᵀ U⁻¹`` and ``L = D U⁻ᵀ`` is lower
    triangular (one triangular solve, as torch's own precision → scale_tril conversion).  Differentiable in
    ``scale`` and ``metric``.
    """
    n = metric.shape[-1]
    a = 0.5 * (metric + metric.transpose(-1, -2)).to(torch.float64) / float(metric_scale)
    eye = torch.eye(n, dtype=torch.float64, device=metric.device)
    a = a + eye
    upper = torch.linalg.cholesky(a.flip(-2, -1)).flip(-2, -1)  # A = U Uᵀ, U upper triangular
    inv_upper = torch.linalg.solve_triangular(upper, eye.expand_as(a), upper=True)  # U⁻¹, upper triangular
    return scale[..., :, None] * inv_upper.transpose(-1, -2).to(metric.dtype)  # D U⁻ᵀ (row i times σ_i)


class MetricShapedNormal(MultivariateNormal):
    """Normal over ``q̈ [*B, n]`` (rad/s²) with mean ``loc`` and precision ``D⁻¹ (I + M/m0) D⁻¹`` (``D = diag(scale)``).

    The construction is :func:`metric_noise_scale_tril`; ``log_prob``, ``entropy`` and ``rsample`` are
    :class:`torch.distributions.MultivariateNormal`'s, differentiable in ``loc``, ``scale`` and ``metric``.  The
    deterministic sample (``ExplorationType.DETERMINISTIC``) is the mean: the tree's ``q̈``.
    """

    def __init__(self, loc: Tensor, scale: Tensor, metric: Tensor, metric_scale: float = 1.0, validate_args: bool | None = None) -> None:
        super().__init__(loc, scale_tril=metric_noise_scale_tril(scale, metric, metric_scale), validate_args=validate_args)

    @property
    def deterministic_sample(self) -> Tensor:
        return self.mean


class StructuredRMPPolicy(nn.Module):
    """Observation + robot state → mean joint acceleration through the RMP-VICES tree, and its std.

    ``forward(observation, q, qd, ee_position, ee_rotation, base_position, base_rotation, sphere_centers,
    sphere_radii, sphere_mask, plane_points, plane_normals, plane_mask, plane_hand_contact, plane_velocities,
    plane_angular_velocities) -> (loc, scale)``, all ``[*B, …]``
    (shapes of the env's ``("robot", …)`` / ``("obstacles", …)`` entries, world frame, SI units);
    ``loc [*B, n]`` is the tree's ``q̈`` (rad/s²), ``scale [*B, n]`` the std; with ``noise="metric"`` it returns
    ``(loc, scale, metric)``, ``metric [*B, n, n]`` the tree's root metric.  The dtype of the parameters
    must match the state's (``.double()`` for a float64 env).

    Args:
        obs_size: length of ``"observation"``.
        robot: default :func:`rmp_torch.robots.jaco2`.
        hidden: trunk widths (paper: 2 × 64 tanh).
        init_gain: orthogonal gain of the trunk and the VICES head.
        init_std: initial std of the joint-acceleration Normal, rad/s² (with ``noise="metric"``: its upper
            bound, reached along the directions the root metric does not weight).
        noise: ``"isotropic"`` (diagonal Normal) or ``"metric"`` (:class:`MetricShapedNormal`); see the module doc.
        metric_scale: ``m0`` of ``noise="metric"`` (in the root metric's units), > 0.
        scale_lb: lower bound of the std.
        tree_options: :func:`build_rmp_vices_tree` options (default :data:`DEFAULT_TREE_OPTIONS`; the tree is
            always built with ``learned_metric=True``).
        metric_scales: ``(diagonal, off-diagonal, collision)`` bounds of :mod:`rmp_torch.metric`.
        metric_shape_only: attractor metrics of determinant 1 and collision scale 1
            (:func:`rmp_torch.metric.scale_metric_action` ``shape_only``).
    """

    def __init__(
        self,
        obs_size: int,
        robot: SerialRobot | None = None,
        *,
        hidden: Sequence[int] = (64, 64),
        init_gain: float = 1.0,
        init_std: float = 1.0,
        noise: str = "isotropic",
        metric_scale: float = 1.0,
        scale_lb: float = 1e-4,
        tree_options: RMPVICESTreeConfig | dict | None = None,
        metric_scales: tuple[float, float, float] = (DIAGONAL_SCALE, OFF_DIAGONAL_SCALE, COLLISION_SCALE),
        metric_shape_only: bool = False,
        position_scale: float = POSITION_SCALE,
        rotation_scale: float = ROTATION_SCALE,
        stiffness_range: tuple[float, float] = STIFFNESS_RANGE,
    ) -> None:
        super().__init__()
        if noise not in NOISE_TYPES:
            raise ValueError(f"noise must be one of {list(NOISE_TYPES)}, got {noise!r}")
        if isinstance(metric_scale, bool) or not isinstance(metric_scale, int | float) or not metric_scale > 0:
            raise ValueError(f"metric_scale must be a positive number, got {metric_scale!r}")
        if not isinstance(metric_shape_only, bool):
            raise ValueError(f"metric_shape_only must be true or false, got {metric_shape_only!r}")
        self.noise, self.metric_scale, self.metric_shape_only = noise, float(metric_scale), metric_shape_only
        self.robot = robot if robot is not None else jaco2()
        hidden = list(hidden)
        self.trunk = MLP(in_features=obs_size, out_features=hidden[-1], num_cells=hidden[:-1], activation_class=nn.Tanh)
        self.trunk.append(nn.Tanh())  # the MLP's last layer is linear; the trunk ends in a hidden (tanh) layer
        for layer in self.trunk.modules():
            if isinstance(layer, nn.Linear):
                _orthogonal_(layer, init_gain)
        self.vices_head = _orthogonal_(nn.Linear(hidden[-1], VICES_ACTION_SIZE), init_gain)
        self.metric_head = nn.Linear(hidden[-1], METRIC_ACTION_SIZE)
        nn.init.zeros_(self.metric_head.weight)  # metrics start exactly at the paper's
        nn.init.zeros_(self.metric_head.bias)
        self.std = AddStateIndependentNormalScale(self.robot.dof, scale_mapping=f"biased_softplus_{float(init_std)}", scale_lb=scale_lb)
        self.tree = build_rmp_vices_tree(self.robot, default_tree_config(tree_options).replace(learned_metric=True))
        self.metric_scales = tuple(float(v) for v in metric_scales)
        self.position_scale, self.rotation_scale, self.stiffness_range = position_scale, rotation_scale, stiffness_range

    def agent_command(self, observation: Tensor) -> tuple[Tensor, Tensor]:
        """``(vices [*B, 12], metric [*B, 13])`` in ``(−1, 1)`` (``tanh``, so the gradient never vanishes by clipping)."""
        features = self.trunk(observation)
        return torch.tanh(self.vices_head(features)), torch.tanh(self.metric_head(features))

    def tree_context(self, vices: Tensor, metric: Tensor, state: dict[str, Tensor]) -> dict[str, Tensor]:
        """The tree's context from the agent's command and the state (goal pose as ``RMPVICESTransform``)."""
        command = {
            **goal_command(
                vices, state["ee_position"], state["ee_rotation"], self.position_scale, self.rotation_scale, self.stiffness_range
            ),
            **scale_metric_action(metric, *self.metric_scales, shape_only=self.metric_shape_only).as_context(),
        }
        return tree_context(state, command)

    def forward(self, observation: Tensor, *state_values: Tensor) -> tuple[Tensor, ...]:
        state = dict(zip(POLICY_ROBOT_KEYS + POLICY_OBSTACLE_KEYS, state_values, strict=True))
        vices, metric = self.agent_command(observation)
        result = self.tree(state["q"], state["qd"], self.tree_context(vices, metric, state))
        if self.noise == "isotropic":
            return self.std(result.qdd)
        return (*self.std(result.qdd), result.metric)


def make_structured_actor(policy: StructuredRMPPolicy, action_spec: Composite) -> ProbabilisticActor:
    """A TorchRL actor with the keys of trainers/models.py's: ``"loc"``, ``"scale"`` → ``"action"`` (``q̈``), ``"action_log_prob"``.

    ``action_spec``: the env's ``full_action_spec_unbatched`` (with :class:`InverseDynamicsTransform`, an
    ``Unbounded [n]`` joint acceleration).  Reads :data:`POLICY_IN_KEYS`, so a PPO batch must keep the
    ``("robot", …)`` and ``("obstacles", …)`` entries of :data:`POLICY_IN_KEYS`.  With ``policy.noise ==
    "metric"`` it also writes :data:`METRIC_KEY` (the root metric) and samples from :class:`MetricShapedNormal`;
    the loss recomputes it from the stored state, so PPO's batch need not keep it.
    """
    if policy.noise == "isotropic":
        out_keys, dist_keys, dist_class, dist_kwargs = ["loc", "scale"], ["loc", "scale"], IndependentNormal, {}
    else:
        out_keys = ["loc", "scale", METRIC_KEY]
        dist_keys = {"loc": "loc", "scale": "scale", "metric": METRIC_KEY}
        dist_class, dist_kwargs = MetricShapedNormal, {"metric_scale": policy.metric_scale}
    return ProbabilisticActor(
        TensorDictModule(policy, in_keys=list(POLICY_IN_KEYS), out_keys=out_keys),
        in_keys=dist_keys,
        spec=action_spec,
        distribution_class=dist_class,
        distribution_kwargs=dist_kwargs,
        return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )
