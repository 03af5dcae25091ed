"""Test helper: the torques an RMP-VICES transform should send, from its tree called directly (the oracle of the
transform tests)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from rmp_torch.transforms import GOAL_KEYS


def tree_torques(transform, inverted: TensorDictBase, state: TensorDictBase) -> torch.Tensor:
    """``[B, 7]`` ``M q̈ + b`` (before the transform's clipping) of ``transform.tree`` on ``state``'s robot and
    obstacles and the goal that ``transform.inv`` wrote into ``inverted``."""
    context = {key[-1]: inverted.get(key) for key in GOAL_KEYS}
    context.update({k: v for k, v in state["obstacles"].items()})
    context["base_position"], context["base_rotation"] = state["robot", "base_position"], state["robot", "base_rotation"]
    qdd = transform.tree(state["robot", "q"], state["robot", "qd"], context).qdd
    return (state["robot", "mass_matrix"] @ qdd[..., None])[..., 0] + state["robot", "bias"]
