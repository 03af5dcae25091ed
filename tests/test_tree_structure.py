"""The tree caches its node order and context spec: growing it after a call must still count."""

import torch

from rmp_torch import ImpedanceAttractor, JointDamping, JointSpace, RMPTree, SelectCoordinates

#: a float64 regulariser at rounding level: the tree's resolve is M⁺f itself (the default ε is float32's, for every dtype)
EXACT_EPS_REL = 8 * torch.finfo(torch.float64).eps


def _tree() -> RMPTree:
    tree = RMPTree(3, eps_rel=EXACT_EPS_REL)
    tree.add_map("xy", SelectCoordinates([0, 1])).add_leaf("damp", JointDamping(damping=2.0, weight=1.0))
    return tree


def test_leaf_added_after_a_call_is_evaluated() -> None:
    q = torch.tensor([[0.1, -0.2, 0.3]], dtype=torch.float64)
    qd = torch.tensor([[0.5, 0.1, -0.4]], dtype=torch.float64)
    ctx = {
        "goal_position": torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64),
        "stiffness_position": torch.full((1, 3), 4.0, dtype=torch.float64),
    }
    grown = _tree()
    before = grown(q, qd, ctx)
    grown.add_map("joints", JointSpace()).add_leaf("attract", ImpedanceAttractor())
    after = grown(q, qd, ctx)
    fresh = _tree()
    fresh.add_map("joints", JointSpace()).add_leaf("attract", ImpedanceAttractor())
    expected = fresh(q, qd, ctx)
    torch.testing.assert_close(after.qdd, expected.qdd, rtol=0, atol=0)
    # the added joint-space attractor (metric I, a = 4 (g − q) − 4 q̇) changes the answer
    assert not torch.allclose(before.qdd, after.qdd)
    # closed form: M = diag(2, 2, 1), f = [1·(−2 q̇) + a]_{xy} ⊕ a_z
    a = 4.0 * (ctx["goal_position"] - q) - 4.0 * qd
    f = torch.cat([-2.0 * qd[:, :2] + a[:, :2], a[:, 2:]], dim=-1)
    torch.testing.assert_close(after.qdd, f / torch.tensor([2.0, 2.0, 1.0], dtype=torch.float64), rtol=1e-12, atol=1e-12)
