"""What the leaves of an evaluated RMP-VICES tree do: their weight in the root solve and how much they brake the hand.

Both read an :class:`rmp_torch.tree.RMPResult` evaluated with ``keep=True`` (its pulled-back leaf terms and node
states):

* :func:`leaf_traces`: per leaf, ``tr M_i`` of its metric pulled back to the joints, the leaf's weight in
  ``q̈ = (Σ M_i)⁺ Σ f_i`` (a leaf whose trace dwarfs the attractor's decides the motion in its directions);
* :func:`hand_follow`: how much of the end effector's acceleration under the task leaves alone the full tree keeps,
  ``a_full · a_task / ‖a_task‖²`` with ``a = J_ee q̈ + J̇_ee q̇`` (m/s²; 1: the safety leaves leave the hand's
  command alone, 0: they cancel it, negative: they reverse it), ``a_task`` from the task leaves' terms resolved
  with the tree's own settings.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from .resolve import resolve
from .tree import RMPResult, RMPTree

#: The leaves of :func:`rmp_torch.build_rmp_vices_tree` that carry the agent's command (the VICES attractors) and the
#: weak null-space damping; every other leaf is a safety leaf.
TASK_LEAVES: tuple[str, ...] = ("ee_attractor", "ee_orientation", "joint_damping")
#: The end-effector position node of :func:`rmp_torch.build_rmp_vices_tree`.
EE_NODE = "ee_position"


def _kept(result: RMPResult) -> None:
    if not result.leaf_terms or not result.states:
        raise ValueError("tree diagnostics need an RMPResult evaluated with keep=True (its leaf terms and node states)")


def leaf_traces(result: RMPResult) -> dict[str, Tensor]:
    """Per leaf name, ``tr M_i [*B]`` of its pulled-back metric (module docstring)."""
    _kept(result)
    return {name: torch.diagonal(metric, dim1=-2, dim2=-1).sum(-1) for name, (_, metric) in result.leaf_terms.items()}


def _resolved(tree: RMPTree, result: RMPResult, names: Sequence[str]) -> Tensor:
    """``q̈ [B, n]`` of the named leaves' terms alone, resolved with the tree's settings."""
    n = tree.dof
    force = sum(result.leaf_terms[name][0] for name in names).reshape(-1, n)
    metric = sum(result.leaf_terms[name][1] for name in names).reshape(-1, n, n)
    return resolve(metric, force, tree.eps_rel, tree.eps_abs, tree.max_accel)


def hand_follow(
    tree: RMPTree,
    result: RMPResult,
    task_leaves: Sequence[str] = TASK_LEAVES,
    ee_node: str = EE_NODE,
    without: Sequence[str] = (),
) -> Tensor:
    """``[B]`` share of the task leaves' end-effector acceleration that the full tree keeps (module docstring).

    ``without``: leaves left out of the "full" tree (its other leaves' terms resolved anew), so that
    ``hand_follow(..., without=[leaf])`` against ``hand_follow(...)`` says how much of the braking is that leaf's.
    A state where the task leaves command no end-effector acceleration (``‖a_task‖`` below 1e-9 m/s²) gives 0, not
    a ratio of round-off.
    """
    _kept(result)
    present = [name for name in task_leaves if name in result.leaf_terms]
    if not present:
        raise ValueError(f"hand_follow: none of the task leaves {tuple(task_leaves)} is in the tree ({sorted(result.leaf_terms)})")
    if ee_node not in result.states:
        raise ValueError(f"hand_follow: no node {ee_node!r} among the kept states ({sorted(result.states)})")
    unknown = sorted(set(without) - set(result.leaf_terms))
    if unknown:
        raise ValueError(f"hand_follow: 'without' names leaves the tree does not have: {unknown} (it has {sorted(result.leaf_terms)})")
    n = tree.dof
    qdd_task = _resolved(tree, result, present)
    qdd_full = result.qdd.reshape(-1, n) if not without else _resolved(tree, result, [k for k in result.leaf_terms if k not in without])
    ee = result.states[ee_node]
    jac, jdqd = ee.J[:, 0], ee.Jdqd[:, 0]  # [B, 3, n], [B, 3]: the node's one point
    a_full = torch.einsum("bin,bn->bi", jac, qdd_full) + jdqd
    a_task = torch.einsum("bin,bn->bi", jac, qdd_task) + jdqd
    norm2 = (a_task * a_task).sum(-1)
    follow = (a_full * a_task).sum(-1) / norm2.clamp_min(1e-18)
    return torch.where(norm2 > 1e-18, follow, torch.zeros_like(follow))
