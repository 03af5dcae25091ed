"""Learnable leaf metrics (docs/maths.md §7): bounded agent parameters → SPD attractor metrics and a collision scale.

The agent's metric action (13 numbers in ``[−1, 1]``, appended to the 12-D VICES action by
``RMPVICESTransform(learn_metric=True)`` and output by the structured actor of
``trainers/structured.py``) is laid out as

* ``[0:6]`` position attractor, ``[6:12]`` orientation attractor: a lower-triangular Cholesky factor
  ``L`` per attractor, ``diag(L) = exp(s_d · a[0:3])`` (positive diagonal) and the off-diagonals
  ``L₁₀, L₂₀, L₂₁ = s_o · a[3:6]``; the metric is ``M = L Lᵀ`` (task-space units of the attractor:
  position metric on R³ in m, orientation metric on the world angular velocity, both dimensionless
  weights relative to the paper's ``I₃``);
* ``[12]`` collision metric scale ``exp(s_c · a)``, multiplying every collision damper's metric
  (and its GDS curvature terms).

At ``a = 0`` this is exactly the paper's metrics: ``L = I`` (``exp(0) = 1``, ``s_o · 0 = 0``), so
``M = I₃`` bit for bit, and the collision scale is 1.  No ``εI`` is added (docs/maths.md §7 allows one):
with ``a`` clipped to ``[−1, 1]`` the diagonal of ``L`` is ``≥ exp(−s_d)`` and the off-diagonals are
bounded by ``s_o``, so ``L`` is invertible with ``σ_min(L) ≥ det L / σ_max(L)² > 0`` and ``M`` is SPD
with a uniformly bounded condition number; an ``ε`` would only break the exact identity at ``a = 0``.

Shape only (``shape_only=True``): each factor's log-diagonal is centred, ``diag(L) = exp(s_d (a[0:3] − mean a[0:3]))``,
so ``det L = 1`` and ``det M = 1``, and the collision scale is 1 whatever ``a[12]`` says.  The agent then chooses only the
attractors' *shape* (which directions it holds stiffly, relative to the others), not their overall weight against the
safety leaves nor the collision dampers' weight: it cannot buy reward by turning the safety behaviours down.  The
action keeps its 13 entries (``a[12]`` is read and ignored) so the layout is the same for both kinds.

Default bounds (``s_d = ln 3``, ``s_o = 0.5``, ``s_c = ln 10``): each diagonal entry of ``L`` in
``[1/3, 3]`` (a metric eigenvalue range of roughly ``[1/9, 9]`` along the axes), off-diagonals in
``[−0.5, 0.5]``, collision scale in ``[0.1, 10]``.  Parameters outside ``[−1, 1]`` are clipped
(gradient 0 there), as the VICES dims are (docs/maths.md §6); a network that must keep its gradient should
bound its outputs itself (the structured actor uses ``tanh``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from rmp_torch.checks import check_tensor

#: Numbers per attractor Cholesky factor (3 diagonal + 3 strictly-lower entries).
CHOLESKY_SIZE = 6
#: Size of the metric part of the agent's action: position factor, orientation factor, collision scale.
METRIC_ACTION_SIZE = 2 * CHOLESKY_SIZE + 1
#: Default bounds (see the module docstring).
DIAGONAL_SCALE = math.log(3.0)
OFF_DIAGONAL_SCALE = 0.5
COLLISION_SCALE = math.log(10.0)
#: Context keys of the metric inputs of the attractor leaves and the collision dampers.
METRIC_POSITION_KEY = "metric_position"
METRIC_ROTATION_KEY = "metric_rotation"
COLLISION_SCALE_KEY = "collision_metric_scale"
#: Rows / columns of the strictly-lower entries of a 3×3 factor, in the order of ``a[3:6]``.
_LOWER_ROWS = (1, 2, 2)
_LOWER_COLS = (0, 0, 1)


class MetricCommand(NamedTuple):
    """Metrics of one agent step (batch ``[*B]``).

    Attributes:
        metric_position: ``[*B, 3, 3]`` SPD metric of the EE position attractor.
        metric_rotation: ``[*B, 3, 3]`` SPD metric of the EE orientation attractor.
        collision_metric_scale: ``[*B]`` positive factor on the collision dampers' metrics.
    """

    metric_position: Tensor
    metric_rotation: Tensor
    collision_metric_scale: Tensor

    def as_context(self) -> dict[str, Tensor]:
        """The tree's context entries (keys :data:`METRIC_POSITION_KEY`, … of :func:`build_rmp_vices_tree`)."""
        return {
            METRIC_POSITION_KEY: self.metric_position,
            METRIC_ROTATION_KEY: self.metric_rotation,
            COLLISION_SCALE_KEY: self.collision_metric_scale,
        }


def cholesky_factor(params: Tensor, diagonal_scale: float = DIAGONAL_SCALE, off_diagonal_scale: float = OFF_DIAGONAL_SCALE) -> Tensor:
    """Lower-triangular ``L [*B, 3, 3]`` from ``params [*B, 6]``: ``diag = exp(s_d p[0:3])``, ``(L₁₀, L₂₀, L₂₁) = s_o p[3:6]``.

    Built by scattering into zeros (not by masking a dense matrix), so the upper triangle is exactly 0
    and ``params = 0`` gives exactly ``I``.
    """
    diag = torch.exp(diagonal_scale * params[..., 0:3])
    lower = off_diagonal_scale * params[..., 3:6]
    strict_lower = torch.zeros(*diag.shape, 3, dtype=diag.dtype, device=diag.device)
    strict_lower[..., list(_LOWER_ROWS), list(_LOWER_COLS)] = lower
    return torch.diag_embed(diag) + strict_lower


def spd_metric(params: Tensor, diagonal_scale: float = DIAGONAL_SCALE, off_diagonal_scale: float = OFF_DIAGONAL_SCALE) -> Tensor:
    """``M = L Lᵀ [*B, 3, 3]`` with ``L = cholesky_factor(params)``; exactly ``I₃`` at ``params = 0``."""
    factor = cholesky_factor(params, diagonal_scale, off_diagonal_scale)
    return factor @ factor.transpose(-1, -2)


def unit_determinant_params(params: Tensor) -> Tensor:
    """``params [*B, 6]`` of :func:`cholesky_factor` with the log-diagonal ``params[..., 0:3]`` centred (mean 0), so
    the factor they give has determinant 1 for any diagonal scale; the off-diagonals are unchanged, and ``0`` stays
    exactly ``0``."""
    diagonal = params[..., 0:3]
    return torch.cat((diagonal - diagonal.mean(dim=-1, keepdim=True), params[..., 3:6]), dim=-1)


def scale_metric_action(
    action: Tensor,
    diagonal_scale: float = DIAGONAL_SCALE,
    off_diagonal_scale: float = OFF_DIAGONAL_SCALE,
    collision_scale: float = COLLISION_SCALE,
    shape_only: bool = False,
) -> MetricCommand:
    """The metric part of the agent's action, ``action [*B, 13]`` in ``[−1, 1]`` (clipped) → :class:`MetricCommand`.

    ``shape_only``: attractor metrics of determinant 1 and a collision scale of 1 (the module docstring).
    Raises ``ValueError`` naming ``'metric action'`` for a wrong trailing size or NaN/inf entries.
    """
    check_tensor("metric action", action, (METRIC_ACTION_SIZE,))
    a = torch.clamp(action, -1.0, 1.0)
    position, rotation = a[..., 0:CHOLESKY_SIZE], a[..., CHOLESKY_SIZE : 2 * CHOLESKY_SIZE]
    collision = a[..., 2 * CHOLESKY_SIZE]
    if shape_only:
        position, rotation = unit_determinant_params(position), unit_determinant_params(rotation)
        collision = torch.zeros_like(collision)  # exp(0) = 1: the dampers keep their own weight
    return MetricCommand(
        metric_position=spd_metric(position, diagonal_scale, off_diagonal_scale),
        metric_rotation=spd_metric(rotation, diagonal_scale, off_diagonal_scale),
        collision_metric_scale=torch.exp(collision_scale * collision),
    )
