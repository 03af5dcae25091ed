"""Resolve ``q̈ = M⁺ f`` at the root of an RMP tree, numerically safe.

* Regularised Cholesky solve of ``(M + ε I) q̈ = f`` with ``ε = eps_rel · tr(M)/n + eps_abs``:
  relative to the scale of ``M`` so it behaves the same for metrics of any magnitude.  The
  default ``eps_rel`` is ``8 · machine epsilon`` of the dtype (≈1e-6 in float32, ≈2e-15 in
  float64): large enough that Cholesky succeeds on rank-deficient ``M`` (e.g. the two
  attractors alone have rank 6 on a 7-DOF arm), small enough that the task-space solution
  is unchanged to the dtype's precision.  In a rank-deficient direction the solve returns the
  damped least-squares (minimum-norm) answer, as ``M⁺`` would.
* Fallback: samples whose Cholesky fails (non-PSD ``M`` from a user leaf) are solved with an
  eigen-decomposition pseudo-inverse that drops eigenvalues below the same ε.
* Cap: ``‖q̈‖ ≤ max_accel`` (rad/s², default 1000) by scaling, so a degenerate metric cannot
  produce an unbounded command.
"""

from __future__ import annotations

import torch
from torch import Tensor


def default_eps_rel(dtype: torch.dtype) -> float:
    return 8.0 * torch.finfo(dtype).eps


def resolve(metric: Tensor, force: Tensor, eps_rel: float | None = None, eps_abs: float = 1e-12, max_accel: float | None = 1e3) -> Tensor:
    """``q̈ [B, n]`` from the root metric ``M [B, n, n]`` and force ``f [B, n]``."""
    n = metric.shape[-1]
    eps_rel = default_eps_rel(metric.dtype) if eps_rel is None else eps_rel
    # |tr| keeps ε positive for an (invalid) metric with a negative trace
    eps = eps_rel * torch.diagonal(metric, dim1=-2, dim2=-1).sum(-1).abs() / n + eps_abs  # [B]
    eye = torch.eye(n, dtype=metric.dtype, device=metric.device)
    regularised = metric + eps[:, None, None] * eye
    chol, info = torch.linalg.cholesky_ex(regularised)
    qdd = torch.cholesky_solve(force[..., None], chol)[..., 0]
    failed = info != 0
    if bool(failed.any()):
        evals, evecs = torch.linalg.eigh(0.5 * (metric + metric.transpose(-1, -2)))
        inv = torch.where(evals > eps[:, None], 1.0 / torch.clamp(evals, min=eps[:, None]), torch.zeros_like(evals))
        fallback = evecs @ (inv * (evecs.transpose(-1, -2) @ force[..., None])[..., 0])[..., None]
        qdd = torch.where(failed[:, None], fallback[..., 0], qdd)
    if max_accel is not None:
        norm = torch.sqrt((qdd * qdd).sum(-1, keepdim=True) + torch.finfo(qdd.dtype).tiny)
        qdd = qdd * (max_accel / torch.clamp(norm, min=max_accel))
    return qdd
