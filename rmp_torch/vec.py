"""Small 3-vector and rotation helpers; the vector ones written component-wise.

On CPU, ``torch.linalg.cross`` and ``(a * b).sum(-1)`` over a trailing dim of size 3 are several
times slower than the same arithmetic on the three component slices (measured in
``benchmarks/tree.py``'s development: 2.2 ms vs 0.5 ms for a cross product of 135k vectors), and
these run on every control point × obstacle pair at every tick.
"""

from __future__ import annotations

import torch
from torch import Tensor


def dot(a: Tensor, b: Tensor) -> Tensor:
    """``Σ_i a_i b_i`` over the last dim (size 3), broadcasting the rest."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def cross(a: Tensor, b: Tensor) -> Tensor:
    """``a × b`` over the last dim (size 3), broadcasting the rest."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return torch.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], dim=-1)


def axis_angle_to_matrix(rotvec: Tensor) -> Tensor:
    """Rodrigues: ``[..., 3]`` axis-angle (rad) → ``[..., 3, 3]`` rotation matrix (smooth at 0)."""
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2 + 1e-30)
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*rotvec.shape[:-1], 3, 3)
    small = theta < 1e-4
    # Taylor series below 1e-4 rad keeps the coefficients finite and accurate
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / torch.where(small, torch.ones_like(theta2), theta2))
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    return eye + a * k + b * (k @ k)
