"""Maps and leaves written outside the package: their mistakes raise errors that name them.

Each test builds the small tree a new user would write (a custom ``Leaf`` or a ``DifferentiableMap``
on a 3-joint root) and checks either the named error or, for what is allowed, the tree's answer against
a closed form written here.
"""

from __future__ import annotations

import warnings

import pytest
import torch

from rmp_torch import DifferentiableMap, JointDamping, Leaf, LeafOutput, RMPTree, SelectCoordinates

DT = torch.float64
#: a float64 regulariser at rounding level, so the resolve is M⁺f itself
EXACT_EPS_REL = 8 * torch.finfo(DT).eps
Q = torch.tensor([[0.1, -0.2, 0.3], [0.4, 0.5, -0.6]], dtype=DT)
QD = torch.tensor([[0.5, 0.1, -0.4], [-0.3, 0.2, 0.7]], dtype=DT)


class GainLeaf(Leaf):
    """``a = −gain ⊙ ẋ``, ``M = I`` (diagonal), with ``gain [B, m]`` from the context."""

    def __init__(self, declare: bool = True, optional: bool = False) -> None:
        super().__init__()
        self.declare, self.optional = declare, optional

    def context_spec(self) -> dict[str, tuple[int | str | None, ...]]:
        return {"gain": (None,)} if self.declare else {}

    def optional_context(self) -> set[str]:
        return {"gain"} if self.optional else set()

    def forward(self, state, context):
        accel = -context["gain"][:, None, :] * state.xd
        return LeafOutput(accel, torch.ones_like(accel))


def _xy_tree(leaf: Leaf, name: str = "mine") -> RMPTree:
    tree = RMPTree(3, eps_rel=EXACT_EPS_REL)
    tree.add_map("xy", SelectCoordinates([0, 1])).add_leaf(name, leaf)
    tree.add_leaf("posture", JointDamping(damping=1.0, weight=1.0))  # keeps M full rank
    return tree


# ---- 1. context keys a leaf or map reads but does not declare ---------------------------------------
def test_undeclared_context_key_names_the_key_the_leaf_and_context_spec() -> None:
    gain = torch.full((2, 2), 3.0, dtype=DT)
    tree = _xy_tree(GainLeaf(declare=False))
    with pytest.raises(KeyError, match=r"leaf 'mine' \(GainLeaf\) reads context key 'gain'.*given has it.*context_spec\(\)"):
        tree(Q, QD, {"gain": gain})
    # declared, the same leaf works: M = diag(2, 2, 1), f = (−3 q̇_xy − q̇_xy) ⊕ (−q̇_z)
    result = _xy_tree(GainLeaf())(Q, QD, {"gain": gain})
    torch.testing.assert_close(result.qdd, torch.cat([-4.0 * QD[:, :2] / 2.0, -QD[:, 2:]], -1), rtol=1e-12, atol=1e-12)


def test_optional_key_read_with_brackets_says_to_use_get() -> None:
    tree = _xy_tree(GainLeaf(optional=True))
    with pytest.raises(KeyError, match=r"leaf 'mine'.*'gain'.*optional.*context\.get"):
        tree(Q, QD, {})


def test_undeclared_context_key_in_a_map_names_the_map() -> None:
    class ShiftedXY(SelectCoordinates):
        def forward(self, parent, context):
            child = super().forward(parent, context)
            child.x = child.x + context["offset"][:, None, :]
            return child

    tree = RMPTree(3, eps_rel=EXACT_EPS_REL)
    tree.add_map("shifted", ShiftedXY([0, 1])).add_leaf("damp", JointDamping())
    with pytest.raises(KeyError, match=r"map 'shifted' \(ShiftedXY\) reads context key 'offset'"):
        tree(Q, QD, {"offset": torch.zeros(2, 2, dtype=DT)})


def test_compiled_tree_names_the_undeclared_key_and_stays_compiled() -> None:
    """The checks run eagerly before the graph: a user's error neither reaches torch.compile nor turns it off."""
    tree = _xy_tree(GainLeaf(declare=False)).compile_core()
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # no "torch.compile failed" fallback
        with pytest.raises(KeyError, match=r"leaf 'mine' \(GainLeaf\).*'gain'"):
            tree(Q, QD, {"gain": torch.ones(2, 2, dtype=DT)})
    assert tree.is_compiled


# ---- 2. natural-form leaves: (f, M) without an acceleration ------------------------------------------
class NaturalLeaf(Leaf):
    """``f = −K ẋ + c`` with a constant SPD (full) or diagonal metric ``M``; no acceleration."""

    def __init__(self, full: bool, use_constructor: bool) -> None:
        super().__init__()
        self.full, self.use_constructor = full, use_constructor
        self.metric = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=DT) if full else torch.tensor([2.0, 0.5], dtype=DT)

    def forward(self, state, context):
        force = -1.5 * state.xd + torch.tensor([0.3, -0.2], dtype=DT)
        metric = self.metric.expand(*state.xd.shape, *self.metric.shape[1:]).clone()
        return LeafOutput.natural(force, metric) if self.use_constructor else LeafOutput(None, metric, force)


@pytest.mark.parametrize("full", [False, True])
@pytest.mark.parametrize("use_constructor", [False, True])
def test_natural_form_leaf_without_accel_pulls_back_f_and_m(full: bool, use_constructor: bool) -> None:
    leaf = NaturalLeaf(full, use_constructor)
    result = _xy_tree(leaf)(Q, QD, keep=True)
    # closed form: J = [I₂ 0], J̇q̇ = 0; the posture leaf adds I₃ and −q̇
    m_leaf = leaf.metric if full else torch.diag(leaf.metric)
    metric = torch.eye(3, dtype=DT).expand(2, 3, 3).clone()
    metric[:, :2, :2] += m_leaf
    force = -QD.clone()
    force[:, :2] += -1.5 * QD[:, :2] + torch.tensor([0.3, -0.2], dtype=DT)
    torch.testing.assert_close(result.metric, metric, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(result.force, force, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(result.qdd, torch.linalg.solve(metric, force), rtol=1e-10, atol=1e-12)
    f_i, m_i = result.leaf_terms["mine"]  # the keep=True pullback of the leaf alone
    torch.testing.assert_close(m_i, metric - torch.eye(3, dtype=DT), rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(f_i, force + QD, rtol=1e-14, atol=1e-14)
    assert result.leaf_outputs["mine"].accel is None and result.leaf_outputs["mine"].diagonal is not full


# ---- 3. leaf and map outputs checked against their node --------------------------------------------
class BadLeaf(Leaf):
    """Returns what ``kind`` says: a wrong metric shape, float32 tensors, or neither accel nor force."""

    def __init__(self, kind: str) -> None:
        super().__init__()
        self.kind = kind

    def forward(self, state, context):
        b, k, m = state.xd.shape
        accel = -state.xd
        if self.kind == "metric_without_bank_axis":
            return LeafOutput(accel, torch.eye(m, dtype=DT).expand(b, m, m))
        if self.kind == "rectangular_metric":
            return LeafOutput(accel, torch.ones(b, k, m, m + 1, dtype=DT))
        if self.kind == "float32":
            return LeafOutput(accel.float(), torch.ones(b, k, m))
        if self.kind == "nothing":
            return LeafOutput(None, torch.ones(b, k, m, dtype=DT))
        return (accel, torch.ones_like(accel))  # a plain tuple


@pytest.mark.parametrize(
    ("kind", "error", "pattern"),
    [
        ("metric_without_bank_axis", ValueError, r"leaf 'mine' \(BadLeaf\) returned 'metric' of shape \[2, 2, 2\]; node 'xy'.*\[2, 1, 2\]"),
        ("rectangular_metric", ValueError, r"leaf 'mine' \(BadLeaf\) returned 'metric' of shape \[2, 1, 2, 3\].*\[2, 1, 2, 2\] \(full\)"),
        ("float32", TypeError, r"leaf 'mine' \(BadLeaf\) returned 'accel' as float32.*inputs are float64"),
        ("nothing", ValueError, r"leaf 'mine' \(BadLeaf\) returned neither 'accel' nor 'force'"),
        ("tuple", TypeError, r"leaf 'mine' \(BadLeaf\) must return a LeafOutput"),
    ],
)
def test_bad_leaf_output_names_the_leaf(kind: str, error: type, pattern: str) -> None:
    with pytest.raises(error, match=pattern):
        _xy_tree(BadLeaf(kind))(Q, QD)


def test_leaf_added_after_a_call_is_checked_and_checks_run_once_per_signature(monkeypatch: pytest.MonkeyPatch) -> None:
    from rmp_torch.tree_checks import check_leaf_output

    tree = _xy_tree(GainLeaf())
    ctx = {"gain": torch.ones(2, 2, dtype=DT)}
    calls = []
    monkeypatch.setattr("rmp_torch.tree.check_leaf_output", lambda *args: calls.append(args[0]) or check_leaf_output(*args))
    tree(Q, QD, ctx)
    tree(Q, QD, ctx)
    tree(Q, QD, ctx, keep=True)
    assert calls == ["leaf 'posture' (JointDamping)", "leaf 'mine' (GainLeaf)"]  # the first call only
    tree(Q.float(), QD.float(), {"gain": ctx["gain"].float()})  # a new dtype: checked again
    assert len(calls) == 4
    tree.root.children_nodes[0].add_leaf("bad", BadLeaf("rectangular_metric"))
    with pytest.raises(ValueError, match=r"leaf 'bad' \(BadLeaf\) returned 'metric'"):
        tree(Q, QD, ctx)


def test_bad_map_output_names_the_map() -> None:
    class WrongJacobian(SelectCoordinates):
        def forward(self, parent, context):
            child = super().forward(parent, context)
            child.J = child.J[..., :2]  # [B, 1, 2, 2] for a 3-joint root
            return child

    tree = RMPTree(3, eps_rel=EXACT_EPS_REL)
    tree.add_map("xy", WrongJacobian([0, 1])).add_leaf("damp", JointDamping())
    with pytest.raises(ValueError, match=r"map 'xy' \(WrongJacobian\) returned 'J' of shape \[2, 1, 2, 2\]; expected \[2, 1, 2, 3\]"):
        tree(Q, QD)


# ---- 4. DifferentiableMap closures of another dtype ----------------------------------------------------
W = torch.tensor([[1.0, 2.0, 0.0], [0.0, -1.0, 3.0]], dtype=DT)
C = torch.tensor([0.5, -0.5], dtype=DT)


@pytest.mark.parametrize(
    ("fn", "linear"),
    [(lambda x: W @ x, True), (lambda x: x[:2] * x[2] + C, False)],  # matmul fails inside fn; the sum promotes to float64
    ids=["matmul", "promotion"],
)
def test_differentiable_map_with_float64_constants_names_the_map_on_float32(fn, linear: bool) -> None:
    tree = RMPTree(3)
    tree.add_map("arm", DifferentiableMap(fn, 2)).add_leaf("damp", JointDamping())
    tree.add_leaf("posture", JointDamping())
    with pytest.raises(TypeError, match=r"map 'arm' \(DifferentiableMap\) failed with a dtype mismatch on float32 inputs"):
        tree(Q.float(), QD.float())
    result = tree(Q, QD)  # float64 inputs: the same tree runs
    if linear:  # J = W, J̇q̇ = 0: M = 0.01 (WᵀW + I), f = −0.01 (WᵀW + I) q̇
        metric = 0.01 * (W.T @ W + torch.eye(3, dtype=DT))
        torch.testing.assert_close(result.metric, metric.expand(2, 3, 3), rtol=1e-12, atol=1e-14)
        torch.testing.assert_close(result.force, -QD @ metric, rtol=1e-12, atol=1e-14)
