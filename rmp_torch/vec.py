"""Small 3-vector helpers written component-wise.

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
