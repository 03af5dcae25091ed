"""The self-collision leaf: distances between control points of non-adjacent links, their rates and curvature against
time differences, and what the damper does to an approach."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from rmp_torch import DEFAULT_TREE_CONFIG, build_rmp_vices_tree
from rmp_torch.robots.jaco2 import jaco2
from rmp_torch.scenes import random_context

ROBOT = jaco2()
DT = torch.float64


@pytest.fixture(scope="module")
def tree():
    return build_rmp_vices_tree(ROBOT, DEFAULT_TREE_CONFIG.replace(self_collision=True)).to(DT)


def _distances(tree, q, qd, ctx):
    with torch.no_grad():
        return tree(q, qd, ctx, keep=True).states["self_distances"]


def test_the_pairs_skip_neighbours_and_what_touches_at_home(tree):
    """No pair on the same or adjacent links; every pair apart at the home posture, measured with MuJoCo's own
    forward kinematics; and the off switch leaves today's tree."""
    pairs = next(node for _, node in tree.nodes() if node.name == "self_distances").task_map.pairs
    cp = ROBOT.control_points
    link = torch.as_tensor(cp.link_index)
    assert len(pairs) > 100 and bool(((link[pairs[:, 0]] - link[pairs[:, 1]]).abs() >= 2).all())
    model, data = ROBOT.model, mujoco.MjData(ROBOT.model)
    data.qpos[: ROBOT.dof] = ROBOT.home
    mujoco.mj_kinematics(model, data)
    bodies = [model.body(name).id for name in ROBOT.link_names]
    world = np.stack([data.xpos[bodies[k]] + data.xmat[bodies[k]].reshape(3, 3) @ c for k, c in zip(cp.link_index, cp.local_centers)])
    a, b = pairs[:, 0].numpy(), pairs[:, 1].numpy()
    assert (np.linalg.norm(world[a] - world[b], axis=-1) - cp.radii[a] - cp.radii[b]).min() > 0
    plain = build_rmp_vices_tree(ROBOT, DEFAULT_TREE_CONFIG)
    assert "self_distances" not in {node.name for _, node in plain.nodes()}


def test_rate_and_curvature_match_time_differences(tree):
    """Along ``q(t) = q₀ + v t + ½ a t²`` (float64, central differences with h = 1e-4): ``ẋ`` and ``J q̇`` are the
    first difference, ``J a + J̇q̇`` the second."""
    gen = torch.Generator().manual_seed(3)
    q0, v, ctx = random_context(ROBOT, 6, gen, dtype=DT)
    acc = torch.randn(6, ROBOT.dof, generator=gen, dtype=DT)
    h = 1e-4

    def at(t):
        return _distances(tree, q0 + v * t + 0.5 * acc * t**2, v + acc * t, ctx)

    now, ahead, behind = at(0.0), at(h), at(-h)
    first = (ahead.x - behind.x) / (2 * h)
    second = (ahead.x - 2 * now.x + behind.x) / h**2
    torch.testing.assert_close(now.xd, first, rtol=0, atol=1e-6)
    torch.testing.assert_close(torch.einsum("bkmn,bn->bkm", now.J, v), now.xd, rtol=0, atol=1e-12)
    predicted = torch.einsum("bkmn,bn->bkm", now.J, acc) + now.Jdqd
    torch.testing.assert_close(predicted, second, rtol=0, atol=2e-4 * (1 + second.abs().max()))


def test_the_damper_steers_a_closing_pair_to_its_braking_acceleration(tree):
    """For the nearest pair closing in (within 5 cm, faster than 5 cm/s) of each random state, the tree with the leaf
    brings the pair's ``ẍ = J q̈ + J̇q̇`` nearer the damper's own braking acceleration than the tree without it, and
    a pair that accelerates towards contact without the leaf is braked (``ẍ`` raised)."""
    plain = build_rmp_vices_tree(ROBOT, DEFAULT_TREE_CONFIG).to(DT)
    q, qd, ctx = random_context(ROBOT, 512, torch.Generator().manual_seed(11), dtype=DT)
    qd = 3.0 * qd
    with torch.no_grad():
        guarded = tree(q, qd, ctx, keep=True)
        free = plain(q, qd, ctx)
    state = guarded.states["self_distances"]
    x, xd = state.x[..., 0], state.xd[..., 0]
    closing = (x < 0.05) & (xd < -0.05)
    rows = closing.any(-1).nonzero()[:, 0]
    assert len(rows) >= 20, "too few states with a closing pair in the sample"
    nearest = torch.where(closing, x, torch.full_like(x, torch.inf)).argmin(-1)[rows]

    def accel(qdd):
        return torch.einsum("kn,kn->k", state.J[rows, nearest, 0], qdd[rows]) + state.Jdqd[rows, nearest, 0]

    target = guarded.leaf_outputs["self_damper"].accel[rows, nearest, 0]
    with_leaf, without = accel(guarded.qdd), accel(free.qdd)
    assert float(((with_leaf - target).abs() < (without - target).abs()).float().mean()) > 0.85
    towards_contact = without < 0
    assert int(towards_contact.sum()) >= 3 and bool((with_leaf[towards_contact] > without[towards_contact]).all())
