"""The tree diagnostics against a second tree: the task leaves' end-effector acceleration is the one a tree built of the
task leaves alone produces, and the leaves' traces add up to the root metric's."""

from __future__ import annotations

import pytest
import torch

from rmp_torch import DEFAULT_TREE_CONFIG, build_rmp_vices_tree
from rmp_torch.robots.jaco2 import jaco2
from rmp_torch.scenes import random_context
from rmp_torch.tree_diagnostics import hand_follow, leaf_traces

ROBOT = jaco2()
DT = torch.float64


@pytest.fixture(scope="module")
def trees():
    full = build_rmp_vices_tree(ROBOT, DEFAULT_TREE_CONFIG.replace(self_collision=True)).to(DT)
    task_only = build_rmp_vices_tree(ROBOT, DEFAULT_TREE_CONFIG.replace(spheres=False, planes=False, joint_limits=False)).to(DT)
    return full, task_only


@pytest.fixture(scope="module")
def states():
    return random_context(ROBOT, 64, torch.Generator().manual_seed(11), dtype=DT)


def test_follow_against_a_tree_of_the_task_leaves_alone(trees, states):
    """``a_task`` is what the task-only tree's own ``q̈`` gives the end effector: the ratio built from it matches, the
    task-only tree follows itself exactly, and the random states include braked ones (so the check is not of 1s)."""
    full, task_only = trees
    q, qd, ctx = states
    with torch.no_grad():
        kept = full(q, qd, ctx, keep=True)
        alone = task_only(q, qd, ctx, keep=True)
    ee = kept.states["ee_position"]
    jac, jdqd = ee.J[:, 0], ee.Jdqd[:, 0]
    a_full = torch.einsum("bin,bn->bi", jac, kept.qdd) + jdqd
    a_task = torch.einsum("bin,bn->bi", jac, alone.qdd) + jdqd
    oracle = (a_full * a_task).sum(-1) / (a_task * a_task).sum(-1)
    follow = hand_follow(full, kept)
    torch.testing.assert_close(follow, oracle, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(hand_follow(task_only, alone), torch.ones(64, dtype=DT), rtol=0, atol=1e-9)
    assert bool(torch.isfinite(follow).all()) and bool((follow < 0.9).any())


def test_follow_without_leaves_against_a_tree_without_them(trees, states):
    """Leaving the sphere dampers out equals a tree built without them; leaving out every safety leaf follows exactly;
    a leaf the tree lacks is refused by name."""
    full, _ = trees
    q, qd, ctx = states
    no_spheres = build_rmp_vices_tree(ROBOT, DEFAULT_TREE_CONFIG.replace(self_collision=True, spheres=False)).to(DT)
    with torch.no_grad():
        kept = full(q, qd, ctx, keep=True)
        other = no_spheres(q, qd, ctx, keep=True)
    torch.testing.assert_close(hand_follow(full, kept, without=["sphere_damper"]), hand_follow(no_spheres, other), rtol=1e-8, atol=1e-8)
    safety = ["sphere_damper", "plane_damper", "self_damper", "joint_limits"]
    torch.testing.assert_close(hand_follow(full, kept, without=safety), torch.ones(64, dtype=DT), rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="door_damper"):
        hand_follow(full, kept, without=["door_damper"])


def test_traces_add_up_to_the_root_metric(trees, states):
    full, _ = trees
    q, qd, ctx = states
    with torch.no_grad():
        kept = full(q, qd, ctx, keep=True)
    traces = leaf_traces(kept)
    assert {"ee_attractor", "sphere_damper", "plane_damper", "self_damper", "joint_limits"} <= set(traces)
    total = sum(traces.values())
    torch.testing.assert_close(total, torch.diagonal(kept.metric, dim1=-2, dim2=-1).sum(-1), rtol=1e-10, atol=1e-10)


def test_a_result_without_its_terms_is_refused(trees, states):
    full, _ = trees
    q, qd, ctx = states
    with torch.no_grad():
        bare = full(q, qd, ctx)
    with pytest.raises(ValueError, match="keep=True"):
        leaf_traces(bare)
    with pytest.raises(ValueError, match="keep=True"):
        hand_follow(full, bare)
