"""Does a controller hold the hand's orientation while the hand presses on the block?

The VICES action's rotation is a delta from the hand's orientation at the start of each agent step, so an action
that asks for no rotation holds whatever orientation the hand has reached.  Pressed against the block (the goal
position 5 cm beyond the block's centre every agent step, so the hand stays blocked), a torque law whose
translational command produces a moment about the contact pivots the hand, and the pivot accumulates from step to
step.  Three laws, each from the same start and actions:

* VICES with robosuite's uncoupled ``Λ_pos`` / ``Λ_ori`` (the default): the position part is a pure force at the
  end effector; the hand holds its orientation.
* VICES with one coupled 6×6 ``Λ`` (``uncouple_pos_ori=False``): the dynamically consistent law, ``J q̈ = ẍ_des``
  exactly in free space; blocked, it pivots.
* the RMP tree (``τ = M q̈ + b``) with only its attractors and joint damping: the same ``J q̈ = ẍ_des`` in free space,
  and the same pivot as the coupled VICES law (the second implementation here).  With its joint-limit leaf (the
  default tree) the pivot stops at the wrist's soft limit, which is what brakes trained RMP-VICES pushes
  (RESULTS.md §8, "Why RMP-VICES's push stops at the wrist").  Told to return to the start orientation every agent
  step, the tree holds the hand, and so it does with ``hold_rotation_goal=True`` (the transforms' option: the action's
  rotation applies to the last goal).  The strict ``xfail`` turns red when a tree change makes the default tree hold
  the hand under the plain actions with the re-anchored goal.  With ``uncouple_pos_ori=True`` (the hand's share of the
  tree's ``q̈`` executed with the uncoupled law) the default tree holds it under the plain actions too.

Oracles: the hand's orientation (MuJoCo's end-effector quaternion) against its start, the coupled VICES law against the
tree, and the free-space case, where every law holds the hand.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.block_env import BlockEnv
from envs.safety import joint_limit_distances
from rmp_torch.controllers import POSITION_SCALE, ROTATION_SCALE
from rmp_torch.leaves import orientation_error
from rmp_torch.transforms import controlled_env

STEPS = 40  # agent steps of the blocked push
ENVS = 2
#: the tree with only the attractors and the joint damping (no spheres, planes or joint-limit leaf)
ATTRACTORS_ONLY = {"planes": False, "spheres": False, "joint_limits": False}


def pressed_tilt(controller: str, free: bool = False, correct: bool = False, **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """``(tilt [ENVS] rad, wrist's distance to its limit [ENVS] rad)`` after :data:`STEPS` agent steps of actions that ask
    for the hand 5 cm beyond the block's centre and no rotation, at the middle stiffness.  ``free``: the block moved off
    the table and the same actions aim at a point 10 cm ahead of and below the start (no contact).  ``correct``: the
    rotation part asks for the start orientation instead (the error to it, as a held goal would)."""
    base = BlockEnv(ENVS, seed=3, dtype=torch.float64)
    env = controlled_env(base, controller, **kwargs)
    td = env.reset()
    start, start_rotation = base.arm.ee_quat.copy(), td["robot", "ee_rotation"].clone()
    if free:
        base.set_task(range(ENVS), np.tile([0.0, -0.9, 0.85], (ENVS, 1)), np.tile([0.0, -0.8, 0.85], (ENVS, 1)))
        td = base.current_state()
        target = base.arm.ee_position + np.array([0.10, 0.0, -0.10])
    with torch.no_grad():
        for _ in range(STEPS):
            aim = target if free else base.block_position
            action = torch.zeros(ENVS, 12, dtype=torch.float64)
            action[:, :3] = torch.as_tensor((aim - base.arm.ee_position) / POSITION_SCALE).clamp(-1.0, 1.0)
            if correct:
                action[:, 3:6] = (orientation_error(td["robot", "ee_rotation"], start_rotation) / ROTATION_SCALE).clamp(-1.0, 1.0)
            td["action"] = action
            td = env.step(td)["next"]
    tilt = 2.0 * np.arccos(np.clip(np.abs(np.einsum("ni,ni->n", base.arm.ee_quat, start)), 0.0, 1.0))
    wrist = joint_limit_distances(base.arm.q, base.robot)[:, -1]
    env.close()
    return tilt, wrist


def test_uncoupled_vices_holds_the_pressed_hand() -> None:
    tilt, _ = pressed_tilt("vices")
    assert (tilt < 0.1).all(), tilt


def test_coupled_laws_pivot_the_pressed_hand_alike() -> None:
    """The coupled VICES law and the attractor-only tree pivot the hand by the same angle (within 0.05 rad), far more
    than the uncoupled law (≈ 0.6 against 0.04 rad; the two agree to 0.01 rad here); the wrist heads for its limit."""
    coupled, _ = pressed_tilt("vices", uncouple_pos_ori=False)
    tree, wrist = pressed_tilt("rmp_vices", tree_options=ATTRACTORS_ONLY)
    assert (coupled > 0.4).all() and (tree > 0.4).all(), (coupled, tree)
    np.testing.assert_allclose(tree, coupled, rtol=0, atol=0.05)
    assert (wrist < 1.0).all(), wrist  # from ≈ 1.4 rad at the start


def test_every_law_holds_the_free_hand() -> None:
    """Without contact the same kind of actions leave every law's hand within 0.12 rad of its start (the uncoupled law is
    not exact in free space: 0.08 rad here; the coupled laws 0.01)."""
    for controller, kwargs in (("vices", {}), ("vices", {"uncouple_pos_ori": False}), ("rmp_vices", {"tree_options": ATTRACTORS_ONLY})):
        tilt, _ = pressed_tilt(controller, free=True, **kwargs)
        assert (tilt < 0.12).all(), (controller, kwargs, tilt)


def test_the_default_tree_holds_a_pressed_hand_told_to() -> None:
    """With the rotation part asking back for the start orientation every agent step, the default tree holds the pressed
    hand (0.04 rad, the wrist ≈ 1.6 rad from its limit): a policy can hold it through the tree, but must learn to."""
    tilt, wrist = pressed_tilt("rmp_vices", correct=True, tree_options={"collision": {"cutoff": 0.05}})
    assert (tilt < 0.1).all() and (wrist > 1.2).all(), (tilt, wrist)


@pytest.mark.parametrize("controller", ["rmp_vices", "vices"])
def test_a_held_rotation_goal_holds_the_pressed_hand(controller: str) -> None:
    """``hold_rotation_goal=True``: the action's rotation applies to the last goal, so the plain actions' "no rotation"
    holds the start orientation, and the default tree and the coupled VICES law hold the pressed hand (0.04 rad)."""
    kwargs = {"tree_options": {"collision": {"cutoff": 0.05}}} if controller == "rmp_vices" else {"uncouple_pos_ori": False}
    tilt, wrist = pressed_tilt(controller, hold_rotation_goal=True, **kwargs)
    assert (tilt < 0.1).all() and (wrist > 1.2).all(), (tilt, wrist)


def test_the_uncoupled_tree_holds_the_pressed_hand() -> None:
    """``uncouple_pos_ori=True``: the default tree's hand share executed with VICES's uncoupled law holds the pressed hand
    under the plain actions (0.04 rad, the wrist ≈ 1.66 rad from its limit, against 0.36 rad and 1.1 rad with
    ``τ = M q̈ + b``)."""
    tilt, wrist = pressed_tilt("rmp_vices", tree_options={"collision": {"cutoff": 0.05}}, uncouple_pos_ori=True)
    assert (tilt < 0.1).all() and (wrist > 1.2).all(), (tilt, wrist)


@pytest.mark.xfail(strict=True, reason="the RMP tree's τ = M q̈ pivots a pressed hand (the coupled operational-space law)")
def test_the_default_tree_holds_the_pressed_hand() -> None:
    tilt, _ = pressed_tilt("rmp_vices", tree_options={"collision": {"cutoff": 0.05}})
    assert (tilt < 0.1).all(), tilt
