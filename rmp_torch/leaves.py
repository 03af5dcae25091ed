"""Leaf policies of the RMP tree (docs/maths.md §4).

A leaf is an ``nn.Module`` ``forward(state, context) -> LeafOutput`` on a :class:`TaskState`
bank ``[B, K, m]``.  It returns the desired acceleration ``a [B, K, m]`` and the metric, either
diagonal ``[B, K, m]`` (banks of scalar leaves, identity metrics) or full ``[B, K, m, m]``.  A
leaf with GDS curvature terms also returns its natural-form force ``f [B, K, m]`` (then
``f ≠ M a`` in general; the tree pulls back ``f``); a leaf may return ``(f, M)`` alone
(:meth:`LeafOutput.natural`, ``accel=None``).  Every context key a leaf reads must be declared in
its ``context_spec()``: the tree passes it only those (:mod:`rmp_torch.tree_checks`).

Learnable metrics (docs/maths.md §7, :mod:`rmp_torch.metric`): the attractors take an optional full SPD
metric from the context (``metric_key``, ``[B, 3, 3]``) in place of ``w I₃``, and the collision
dampers an optional positive scale (``scale_key``, ``[B]``) on their metric.  Both are off by default
(``None``): the leaves then behave exactly as before.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from rmp_torch.state import TaskState
from rmp_torch.vec import cross

#: Below this stiffness ``√K_p`` is linearised (keeps the gradient of ``K_d = 2√K_p`` finite at 0).
_STIFFNESS_FLOOR = 1e-12


def _constant(value: float) -> nn.Parameter:
    """A leaf constant as a float64 parameter that does not require grad by default.

    float64 so that float64 evaluations use the exact value (``.to(x)`` casts for float32 runs);
    a parameter so that a user can learn it with ``requires_grad_(True)``.
    """
    return nn.Parameter(torch.tensor(float(value), dtype=torch.float64), requires_grad=False)


class LeafOutput(NamedTuple):
    """``accel [B, K, m]``, ``metric [B, K, m]`` (diagonal) or ``[B, K, m, m]``, optional ``force [B, K, m]``.

    A leaf in natural form only returns ``accel=None`` with its force (:meth:`natural`): the tree
    pulls back ``f`` and ``M`` and never needs ``a = M⁺ f``.
    """

    accel: Tensor | None
    metric: Tensor
    force: Tensor | None = None

    @classmethod
    def natural(cls, force: Tensor, metric: Tensor) -> LeafOutput:
        """A natural-form output ``(f, M)``, without an acceleration."""
        return cls(None, metric, force)

    @property
    def diagonal(self) -> bool:
        return self.metric.dim() == (self.accel if self.accel is not None else self.force).dim()


class Leaf(nn.Module):
    """Base class.  ``context_spec`` maps context keys to their trailing shape."""

    stage: str = "leaves"

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        return {}

    def optional_context(self) -> set[str]:
        return set()

    def context_domains(self) -> dict[str, tuple[str, str | None]]:
        """``key -> (domain, mask key or None)``: value domains of context entries (:data:`rmp_torch.checks.DOMAINS`),
        checked once per tree call."""
        return {}


def critical_damping(stiffness: Tensor, damping_ratio: float | Tensor = 1.0) -> Tensor:
    """``K_d = 2 ζ √K_p`` (unit mass); exactly 0 at ``K_p = 0``.

    Below ``_STIFFNESS_FLOOR`` the square root is replaced by the line ``K_p / √floor`` (continuous
    at the floor), so the gradient stays finite (≤ 1/√floor) instead of √'s infinite slope at 0.
    """
    root = torch.sqrt(torch.clamp(stiffness, min=_STIFFNESS_FLOOR))
    below = torch.clamp(stiffness, min=0.0) / _STIFFNESS_FLOOR**0.5
    return 2.0 * damping_ratio * torch.where(stiffness > _STIFFNESS_FLOOR, root, below)


def _context_metric(context: dict[str, Tensor], key: str | None, accel: Tensor) -> Tensor | None:
    """The attractor metric ``[B, 1, 3, 3]`` from ``context[key]`` (``[B, 3, 3]``), or ``None`` when unset / absent."""
    if key is None or key not in context:
        return None
    metric = context[key][:, None]
    return metric.expand(*accel.shape, accel.shape[-1])


def orientation_error(rotation: Tensor, goal: Tensor) -> Tensor:
    """Paper eq. 4: ``e_r = ½ Σ_i r_i × r_gi`` (= sin θ · axis of the rotation ``R → R_g``, world).

    Args:
        rotation, goal: ``[..., 3, 3]`` rotation matrices (columns are the frame axes).
    """
    return 0.5 * cross(rotation.transpose(-1, -2), goal.transpose(-1, -2)).sum(-2)


class _Attractor(Leaf):
    """What the two attractors share: context keys, critical damping, identity-or-context metric.

    Subclasses set ``goal_shape`` (trailing shape of the goal entry) and implement :meth:`task_error`;
    ``a = K_p · error − K_d ẋ`` with ``K_d = 2ζ√K_p``, ``M = w I₃`` or the context metric.
    """

    goal_shape: tuple[int, ...] = (3,)
    #: context keys used when ``goal_key`` / ``stiffness_key`` are not given
    default_goal_key: str = "goal"
    default_stiffness_key: str = "stiffness"

    def __init__(
        self,
        goal_key: str | None = None,
        stiffness_key: str | None = None,
        damping_ratio: float = 1.0,
        weight: float = 1.0,
        metric_key: str | None = None,
    ) -> None:
        super().__init__()
        self.goal_key = self.default_goal_key if goal_key is None else goal_key
        self.stiffness_key = self.default_stiffness_key if stiffness_key is None else stiffness_key
        self.damping_ratio, self.weight = damping_ratio, weight
        self.metric_key = metric_key

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        spec: dict[str, tuple[int | str | None, ...]] = {self.goal_key: self.goal_shape, self.stiffness_key: (3,)}
        if self.metric_key is not None:
            spec[self.metric_key] = (3, 3)
        return spec

    def optional_context(self) -> set[str]:
        return set() if self.metric_key is None else {self.metric_key}

    def context_domains(self) -> dict[str, tuple[str, str | None]]:
        return {self.stiffness_key: ("nonnegative", None)}

    def task_error(self, x: Tensor, goal: Tensor) -> Tensor:
        """``[B, 1, 3]`` error toward the goal (``goal`` with a singleton point axis)."""
        raise NotImplementedError

    def forward(self, state: TaskState, context: dict[str, Tensor]) -> LeafOutput:
        goal = context[self.goal_key][:, None]
        kp = context[self.stiffness_key][:, None, :]
        accel = kp * self.task_error(state.x, goal) - critical_damping(kp, self.damping_ratio) * state.xd
        metric = _context_metric(context, self.metric_key, accel)
        return LeafOutput(accel, torch.full_like(accel, self.weight) if metric is None else metric)


class ImpedanceAttractor(_Attractor):
    """Position impedance, paper eq. 3: ``a = K_p (x_g − x) − K_d ẋ``, ``M = w I₃``.

    Context: ``goal [B, 3]`` (m, world), ``stiffness [B, 3]`` (diagonal ``K_p``, 1/s²).
    ``K_d = 2ζ√K_p`` (critical damping at ``ζ = 1``).  ``weight`` scales the identity metric (1 in
    the paper).  With ``metric_key`` set and present in the context, the metric is that entry
    (``[B, 3, 3]``, SPD, world axes; ``weight`` is then not used) and the tree pulls back ``f = M a``;
    the acceleration does not change.  ``metric_key`` is optional context (absent: ``w I₃``).
    """

    goal_shape = (3,)
    default_goal_key = "goal_position"
    default_stiffness_key = "stiffness_position"

    def task_error(self, x: Tensor, goal: Tensor) -> Tensor:
        return goal - x


class OrientationAttractor(_Attractor):
    """Orientation impedance on SO(3), paper eq. 4–5: ``a = K_p e_r(R, R_g) − K_d ω``, ``M = w I₃``.

    Context: ``goal [B, 3, 3]`` (rotation matrix, world), ``stiffness [B, 3]`` (1/s²); optional
    ``metric_key`` ``[B, 3, 3]`` (SPD, on the world angular velocity) as in :class:`ImpedanceAttractor`.
    """

    goal_shape = (3, 3)
    default_goal_key = "goal_rotation"
    default_stiffness_key = "stiffness_rotation"

    def task_error(self, x: Tensor, goal: Tensor) -> Tensor:
        return orientation_error(x, goal)

    def context_domains(self) -> dict[str, tuple[str, str | None]]:
        return {**super().context_domains(), self.goal_key: ("rotation", None)}


class CollisionDamper(Leaf):
    """Collision avoidance on scalar distances, paper eq. 6: ``a = −η ẋ``, ``m = max(−ẋ, 0)² / x⁴``.

    Damping only (no repulsion): the metric is non-zero only while the distance *decreases*.
    Numerical guards (the paper does not need to state them; we document them here):

    * ``x`` is clamped at ``distance_floor`` (m) so penetration (``x ≤ 0``) stays finite;
    * the metric is saturated smoothly, ``m_b = m / (1 + m / metric_cap)`` (≤ ``metric_cap``,
      ≈ ``m`` while ``m ≪ metric_cap``);
    * optional ``cutoff`` (m): beyond it the metric is multiplied by a C¹ taper to zero
      (``None``, the default, keeps the paper's metric: at 0.5 m approaching at 0.3 m/s it is
      ~1.4, small next to the attractors' identity metrics but not zero).

    With ``curvature=True`` the GDS terms of docs/maths.md §4 are added: ``M = m + ½ ẋ ∂m/∂ẋ`` and
    ``f = m a − ½ (∂m/∂x) ẋ²`` (for the plain metric: ``M = 2m`` while approaching and
    ``f = m a + 2 m ẋ² / x``).

    ``scale_key`` (optional context ``[B]``, positive; default ``None``: no scale): a learned factor
    ``s`` on the metric (after the cap, so the effective cap is ``s · metric_cap``) and, with
    curvature, on both GDS terms, i.e. the leaf of metric ``s · m_b``; ``a`` is unchanged.

    Beyond the paper (both off by default): ``rest_speed`` ``v₀`` (m/s) gives the metric a floor that
    does not vanish at rest, ``m = (max(−ẋ,0)² + v₀²) / x⁴``, and ``repulsion`` ``α`` (m/s²) with
    ``length`` ``ℓ`` (m) adds RMPflow's repulsive term, ``a = −η ẋ + α exp(−x/ℓ)`` (Cheng et al. 2018,
    collision-avoidance RMP; the paper's eq. 6 keeps only the damping).  Why: eq. 6's metric vanishes as
    the approach stops, so a persistent pull (an attractor goal behind an obstacle) walks a control point
    into it slowly; trained door policies collided that way in long evaluation episodes (RESULTS.md).
    Use a ``cutoff`` with ``v₀ > 0``: the floor ``v₀²/x⁴`` would otherwise weigh far obstacles too.
    """

    def __init__(
        self,
        eta: float = 10.0,
        distance_floor: float = 1e-3,
        metric_cap: float = 1e4,
        cutoff: float | None = None,
        curvature: bool = False,
        scale_key: str | None = None,
        rest_speed: float = 0.0,
        repulsion: float = 0.0,
        length: float = 0.02,
    ) -> None:
        super().__init__()
        if distance_floor <= 0 or metric_cap <= 0 or (cutoff is not None and cutoff <= 0):
            raise ValueError("CollisionDamper: 'distance_floor', 'metric_cap' and 'cutoff' must be positive")
        if rest_speed < 0 or repulsion < 0 or length <= 0:
            raise ValueError("CollisionDamper: 'rest_speed' and 'repulsion' must be >= 0 and 'length' positive")
        self.eta = _constant(eta)
        self.rest_speed, self.repulsion, self.length = float(rest_speed), float(repulsion), float(length)
        self.distance_floor, self.metric_cap, self.cutoff, self.curvature = distance_floor, metric_cap, cutoff, curvature
        self.scale_key = scale_key

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        return {} if self.scale_key is None else {self.scale_key: ()}

    def optional_context(self) -> set[str]:
        return set() if self.scale_key is None else {self.scale_key}

    def context_domains(self) -> dict[str, tuple[str, str | None]]:
        return {} if self.scale_key is None else {self.scale_key: ("positive", None)}

    def metric_and_partials(self, x: Tensor, xd: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Bounded metric ``m_b`` and its partials ``∂m_b/∂x``, ``∂m_b/∂ẋ`` (closed form)."""
        xc = torch.clamp(x, min=self.distance_floor)
        inside = (x > self.distance_floor).to(x.dtype)  # ∂xc/∂x
        approach = torch.relu(-xd)
        m = (approach**2 + self.rest_speed**2) / xc**4  # rest_speed 0: the paper's metric
        dm_dx = -4.0 * m / xc * inside
        dm_dxd = -2.0 * approach / xc**4
        if self.cutoff is not None:
            t = torch.clamp(x / self.cutoff, 0.0, 1.0)
            taper = (1 - t) ** 2 * (1 + 2 * t)  # C¹, 1 at x ≤ 0, 0 at x ≥ cutoff
            dtaper = -6 * t * (1 - t) / self.cutoff * ((x > 0) & (x < self.cutoff)).to(x.dtype)
            dm_dx = dm_dx * taper + m * dtaper
            dm_dxd = dm_dxd * taper
            m = m * taper
        scale = 1.0 / (1.0 + m / self.metric_cap)
        return m * scale, dm_dx * scale**2, dm_dxd * scale**2

    def forward(self, state: TaskState, context: dict[str, Tensor]) -> LeafOutput:
        x, xd = state.x, state.xd
        metric, dm_dx, dm_dxd = self.metric_and_partials(x, xd)
        accel = -self.eta.to(x) * xd
        if self.repulsion > 0:  # x unclamped: inside an obstacle (x < 0) the push only grows, and stays finite
            accel = accel + self.repulsion * torch.exp(-torch.clamp(x, min=-self.length) / self.length)
        if self.curvature:
            metric, force = metric + 0.5 * xd * dm_dxd, metric * accel - 0.5 * dm_dx * xd**2
        else:
            force = None
        if self.scale_key is not None and self.scale_key in context:
            # a product, applied only when the key is given: without it the outputs stay bit-identical
            scale = context[self.scale_key].reshape(-1, *([1] * (metric.dim() - 1)))
            metric = scale * metric
            force = None if force is None else scale * force
        return LeafOutput(accel, metric, force)


class JointLimit(Leaf):
    """Joint-limit RMP (Cheng et al., RMPflow; the form of docs/maths.md §4) on the joint space.

    Per limited joint with range ``[l, u]``: ``s = (q − l)/(u − l)`` (clamped to [0, 1]),
    ``d = 4 s (1 − s)``, ``α_u = 1 − exp(−max(q̇,0)²/2σ²)``, ``α_l = 1 − exp(−min(q̇,0)²/2σ²)``,
    ``b = s (α_u d + 1 − α_u) + (1 − s)(α_l d + 1 − α_l)``, metric ``G = λ / (b + b_min)²`` and
    ``a = ν_p (q₀ − q) − ν_d q̇`` with ``q₀`` mid-range.  ``b_min`` keeps ``G`` finite at a limit
    (``G ≤ λ / b_min²``).  Continuous joints get metric 0 (no leaf).

    Defaults are the published ones (λ 0.01, σ 0.1, ν_p = ν_d = 1e-5); the default tree
    tunes them for the Jaco.  ``curvature=True`` adds the GDS terms with the factor λ included:
    ``M = G + ½ q̇ ∂G/∂q̇``, ``f = G a − ½ (∂G/∂q) q̇²``.

    Args:
        lower, upper: ``[n]`` limits (rad); ±inf or ``limited=False`` for continuous joints.
        limited: ``[n]`` bool.
        margin: the leaf acts on the soft range ``[l + margin, u − margin]`` (rad), so that its metric
            peaks before a joint reaches an env's joint-limit event margin.
        nu_b: barrier gain (1/s²): beyond the soft range the acceleration gains ``ν_b (clamp(q, l', u') − q)``,
            pushing the joint back; 0 inside it.  Default 0 (the published leaf).  Why: the published
            leaf only damps (ν_p ≈ 0), so a persistent external torque (contact, not modelled by the
            tree) walks a joint through its metric; a mid-range pull (large ν_p) fixes that but fights
            the task everywhere (RESULTS.md, BENCHMARKS.md).
    """

    def __init__(
        self,
        lower: Tensor,
        upper: Tensor,
        limited: Tensor,
        lam: float = 0.01,
        sigma: float = 0.1,
        nu_p: float = 1e-5,
        nu_d: float = 1e-5,
        b_min: float = 1e-3,
        curvature: bool = False,
        margin: float = 0.0,
        nu_b: float = 0.0,
    ) -> None:
        super().__init__()
        limited = torch.as_tensor(limited, dtype=torch.bool)
        lower = torch.where(limited, torch.as_tensor(lower, dtype=torch.float64) + margin, torch.zeros(()).double())
        upper = torch.where(limited, torch.as_tensor(upper, dtype=torch.float64) - margin, torch.ones(()).double())
        if bool((upper <= lower).any()):
            raise ValueError("JointLimit: every limited joint needs 'upper' - 'lower' > 2 'margin'")
        self.register_buffer("lower", lower, persistent=False)
        self.register_buffer("upper", upper, persistent=False)
        self.register_buffer("limited", limited, persistent=False)
        self.lam = _constant(lam)
        self.sigma = _constant(sigma)
        self.nu_p = _constant(nu_p)
        self.nu_d = _constant(nu_d)
        self.nu_b = _constant(nu_b)
        self.b_min, self.curvature = b_min, curvature

    def forward(self, state: TaskState, context: dict[str, Tensor]) -> LeafOutput:
        q, qd = state.x, state.xd  # [B, 1, n]
        lower, upper = self.lower.to(q), self.upper.to(q)
        span = upper - lower
        lam, sigma = self.lam.to(q), self.sigma.to(q)
        s = torch.clamp((q - lower) / span, 0.0, 1.0)
        ds_dq = ((q > lower) & (q < upper)).to(q.dtype) / span
        d = 4.0 * s * (1.0 - s)
        up, down = torch.relu(qd), -torch.relu(-qd)
        e_u, e_l = torch.exp(-(up**2) / (2 * sigma**2)), torch.exp(-(down**2) / (2 * sigma**2))
        alpha_u, alpha_l = 1.0 - e_u, 1.0 - e_l
        b = s * (alpha_u * d + 1 - alpha_u) + (1 - s) * (alpha_l * d + 1 - alpha_l)
        bc = b + self.b_min
        metric = lam / bc**2
        accel = self.nu_p.to(q) * (0.5 * (lower + upper) - q) - self.nu_d.to(q) * qd
        accel = accel + self.nu_b.to(q) * (torch.minimum(torch.maximum(q, lower), upper) - q)  # 0 inside the soft range
        keep = self.limited.to(q.device)
        metric = torch.where(keep, metric, torch.zeros_like(metric))
        accel = torch.where(keep, accel, torch.zeros_like(accel))
        if not self.curvature:
            return LeafOutput(accel, metric)
        db_ds = (alpha_u * d + 1 - alpha_u) - (alpha_l * d + 1 - alpha_l) + (s * alpha_u + (1 - s) * alpha_l) * 4.0 * (1 - 2 * s)
        db_dqd = s * (d - 1) * e_u * up / sigma**2 + (1 - s) * (d - 1) * e_l * down / sigma**2
        dG = -2.0 * lam / bc**3
        dG_dq = torch.where(keep, dG * db_ds * ds_dq, torch.zeros_like(metric))
        dG_dqd = torch.where(keep, dG * db_dqd, torch.zeros_like(metric))
        return LeafOutput(accel, metric + 0.5 * qd * dG_dqd, metric * accel - 0.5 * dG_dq * qd**2)


class JointDamping(Leaf):
    """Weak joint-space damping / posture leaf for the null space: ``a = k (q₀ − q) − d q̇``, ``M = w I``.

    ``q₀`` comes from the context key ``posture_key`` (``[B, n]``) if set, else the ``posture``
    given here (default: no posture term, ``k`` ignored).
    """

    def __init__(
        self,
        damping: float = 1.0,
        stiffness: float = 0.0,
        weight: float = 1e-2,
        posture: Tensor | None = None,
        posture_key: str | None = None,
    ) -> None:
        super().__init__()
        self.damping, self.stiffness, self.weight, self.posture_key = damping, stiffness, weight, posture_key
        self.register_buffer("posture", None if posture is None else torch.as_tensor(posture, dtype=torch.float64), persistent=False)

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        return {} if self.posture_key is None else {self.posture_key: (None,)}

    def forward(self, state: TaskState, context: dict[str, Tensor]) -> LeafOutput:
        q, qd = state.x, state.xd
        accel = -self.damping * qd
        posture = context[self.posture_key][:, None, :] if self.posture_key is not None else self.posture
        if posture is not None and self.stiffness:
            accel = accel + self.stiffness * (posture.to(q) - q)
        return LeafOutput(accel, torch.full_like(accel, self.weight))
