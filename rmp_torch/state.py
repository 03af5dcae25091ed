"""The state of one task space of an RMP tree."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor


@dataclass
class TaskState:
    """A bank of ``K`` identical task spaces of dimension ``m`` over a root of dimension ``n``.

    Jacobians come in one of two forms:

    * **root-referred** (``J``, ``Jdqd`` set): ``J [B, K, m, n]`` and ``J̇q̇ [B, K, m]`` with respect
      to the root ``q`` — composed with the chain rule during pushforward (``J = J₂ J₁``,
      ``J̇q̇ = J₂ J̇₁q̇ + J̇₂ ẋ₁``, docs/maths.md §1).  Kinematic maps produce these.
    * **factored over the parent** (``parent``, ``local_J``, ``local_curvature`` set): each of the
      parent's ``P`` entries has ``G`` children (``K = P·G``, entry ``k = p·G + g``), each depending
      on that parent entry only, with local Jacobian ``local_J [B, P, G, m, m_p]`` and local
      curvature ``J̇_local ẋ_parent [B, P, G, m]``.  Distance maps (control point × obstacle)
      produce these; the tree then pulls their leaves back into the parent's space first
      (``f_p += Σ_g J_lᵀ(f − M J̇_l ẋ)``, ``M_p += Σ_g J_lᵀ M J_l``), as the recursive RMP
      pullback does, which is cheaper than forming ``[B, P·G, m, n]`` root Jacobians.

    Attributes:
        x: ``[B, K, m]`` coordinates (for SO(3) spaces ``[B, K, 3, 3]`` rotation matrices).
        xd: ``[B, K, m]`` velocity coordinates (for SO(3): world angular velocity).
        J, Jdqd: root-referred Jacobian ``[B, K, m, n]`` and curvature ``[B, K, m]``, or ``None``.
        mask: ``[B, K]`` bool, ``False`` for absent entries (padding); ``None`` = all present.
        extras: named per-entry data that child maps/leaves need (e.g. control-point radii).
        parent, local_J, local_curvature: the factored form (see above), or ``None``.
    """

    x: Tensor
    xd: Tensor
    J: Tensor | None = None
    Jdqd: Tensor | None = None
    mask: Tensor | None = None
    extras: dict[str, Tensor] = field(default_factory=dict)
    parent: TaskState | None = None
    local_J: Tensor | None = None
    local_curvature: Tensor | None = None

    @property
    def batch(self) -> int:
        return self.xd.shape[0]

    @property
    def size(self) -> int:
        """``K``, the number of spaces in the bank."""
        return self.xd.shape[1]

    @property
    def dim(self) -> int:
        """``m``, the dimension of each space's velocity coordinates."""
        return self.xd.shape[2]

    @property
    def factored(self) -> bool:
        return self.J is None

    def root_jacobian(self) -> tuple[Tensor, Tensor]:
        """Root-referred ``J [B, K, m, n]`` and ``J̇q̇ [B, K, m]`` (materialised if factored)."""
        if not self.factored:
            return self.J, self.Jdqd
        parent_j, parent_jdqd = self.parent.root_jacobian()
        b, p, g, m, _ = self.local_J.shape
        jac = torch.einsum("bpgmi,bpin->bpgmn", self.local_J, parent_j).reshape(b, p * g, m, -1)
        jdqd = torch.einsum("bpgmi,bpi->bpgm", self.local_J, parent_jdqd).reshape(b, p * g, m) + self.local_curvature.reshape(b, p * g, m)
        return jac, jdqd

    @staticmethod
    def root(q: Tensor, qd: Tensor) -> TaskState:
        """The configuration space itself: ``K = 1``, ``m = n``, ``J = I``, ``J̇q̇ = 0``."""
        n = q.shape[-1]
        eye = torch.eye(n, dtype=q.dtype, device=q.device).expand(q.shape[0], 1, n, n)
        return TaskState(x=q[:, None, :], xd=qd[:, None, :], J=eye, Jdqd=torch.zeros_like(qd)[:, None, :])
