"""Test helpers: an RMP tree's context built straight from an env state, and the torques an RMP-VICES transform
should send from its tree called directly (the oracles of the transform and structured-policy tests)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from rmp_torch.schema import tensordict_tree_context
from rmp_torch.transforms import GOAL_KEYS


def tree_context(state: TensorDictBase, command: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``command`` (goal, metric keys) plus every ``("obstacles", …)`` entry of ``state`` and its base pose."""
    return tensordict_tree_context(state, command)


def tree_torques(transform, inverted: TensorDictBase, state: TensorDictBase) -> torch.Tensor:
    """``[B, 7]`` ``M q̈ + b`` (before the transform's clipping) of ``transform.tree`` on ``state``'s robot and
    obstacles and the goal that ``transform.inv`` wrote into ``inverted``."""
    context = tree_context(state, {key[-1]: inverted.get(key) for key in GOAL_KEYS})
    qdd = transform.tree(state["robot", "q"], state["robot", "qd"], context).qdd
    return (state["robot", "mass_matrix"] @ qdd[..., None])[..., 0] + state["robot", "bias"]
