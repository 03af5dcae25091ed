"""Degenerate states give finite, bounded outputs on the Jaco tree; bad inputs raise errors that
name the offending input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rmp_torch import CollisionDamper, DifferentiableMap, ImpedanceAttractor, JointSpace, RMPTree, build_rmp_vices_tree
from rmp_torch.robots import jaco2

DT = torch.float64
B, S, L = 2, 3, 2


@pytest.fixture(scope="module")
def robot():
    return jaco2()


@pytest.fixture(scope="module")
def tree(robot):
    return build_rmp_vices_tree(robot, joint_damping=True)


def _rodrigues(axis: torch.Tensor, theta: float) -> torch.Tensor:
    axis = axis / axis.norm()
    k = torch.tensor([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]], dtype=DT)
    return torch.eye(3, dtype=DT) + math.sin(theta) * k + (1 - math.cos(theta)) * k @ k


def _state(robot, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    q = torch.tensor(robot.home, dtype=DT).expand(B, 7) + 0.3 * torch.randn(B, 7, generator=gen, dtype=DT)
    qd = 0.5 * torch.randn(B, 7, generator=gen, dtype=DT)
    return q, qd


def _context(tree, q: torch.Tensor, qd: torch.Tensor, seed: int = 0) -> dict[str, torch.Tensor]:
    """A valid context around the current end-effector pose (read from the tree itself)."""
    gen = torch.Generator().manual_seed(seed)
    empty = {
        "goal_position": torch.zeros(B, 3, dtype=DT),
        "goal_rotation": torch.eye(3, dtype=DT).expand(B, 3, 3),
        "stiffness_position": torch.ones(B, 3, dtype=DT),
        "stiffness_rotation": torch.ones(B, 3, dtype=DT),
        "sphere_centers": torch.full((B, S, 3), 10.0, dtype=DT),
        "sphere_radii": torch.full((B, S), 0.1, dtype=DT),
        "plane_points": torch.full((B, L, 3), -10.0, dtype=DT),
        "plane_normals": torch.tensor([0.0, 0.0, 1.0], dtype=DT).expand(B, L, 3),
    }
    states = tree(q, qd, empty, keep=True).states
    ee = states["ee_position"].x[:, 0]
    rot = states["ee_rotation"].x[:, 0]
    cps = states["control_points"].x
    ctx = dict(empty)
    ctx["goal_position"] = ee + 0.05 * torch.randn(B, 3, generator=gen, dtype=DT)
    ctx["goal_rotation"] = torch.stack([_rodrigues(torch.randn(3, generator=gen, dtype=DT), 0.3) @ rot[i] for i in range(B)])
    ctx["stiffness_position"] = torch.full((B, 3), 150.0, dtype=DT)
    ctx["stiffness_rotation"] = torch.full((B, 3), 150.0, dtype=DT)
    ctx["sphere_centers"] = cps[:, [3, 12, 25]] + 0.3 * torch.randn(B, S, 3, generator=gen, dtype=DT)
    ctx["sphere_radii"] = torch.full((B, S), 0.05, dtype=DT)
    ctx["sphere_mask"] = torch.ones(B, S, dtype=DT)
    ctx["plane_points"] = torch.tensor([[0.0, 0.0, -0.1], [0.6, 0.0, 0.0]], dtype=DT).expand(B, L, 3)
    ctx["plane_normals"] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]], dtype=DT).expand(B, L, 3)
    ctx["plane_mask"] = torch.ones(B, L, dtype=DT)
    return ctx


def _assert_finite_bounded(res, max_accel: float = 1e3) -> None:
    for name in ("qdd", "force", "metric"):
        value = getattr(res, name)
        assert torch.isfinite(value).all(), name
    assert bool((res.qdd.norm(dim=-1) <= max_accel * (1 + 1e-12)).all())
    # the root metric stays symmetric PSD (up to round-off)
    sym = res.metric - res.metric.transpose(-1, -2)
    assert sym.abs().max() <= 1e-9 * max(1.0, res.metric.abs().max().item())
    assert torch.linalg.eigvalsh(res.metric).min() >= -1e-9 * max(1.0, res.metric.abs().max().item())
    for name, out in res.leaf_outputs.items():
        for t in (out.accel, out.metric) + (() if out.force is None else (out.force,)):
            assert torch.isfinite(t).all(), name


# ---------------------------------------------------------------------------------------------
# degenerate states
# ---------------------------------------------------------------------------------------------
def test_control_point_inside_obstacle(robot, tree) -> None:
    q, qd = _state(robot, 1)
    ctx = _context(tree, q, qd, 1)
    states = tree(q, qd, ctx, keep=True).states
    # sphere 0 centred on the end effector, sphere 1 exactly on a control point centre (‖p − c‖ = 0)
    ctx["sphere_centers"] = ctx["sphere_centers"].clone()
    ctx["sphere_centers"][:, 0] = states["ee_position"].x[:, 0]
    ctx["sphere_centers"][:, 1] = states["control_points"].x[:, 7]
    ctx["sphere_radii"] = torch.tensor([0.15, 0.02, 0.05], dtype=DT).expand(B, S)
    # and a plane through the arm
    ctx["plane_points"] = ctx["plane_points"].clone()
    ctx["plane_points"][:, 0] = states["control_points"].x[:, 10]
    res = tree(q, qd, ctx, keep=True)
    _assert_finite_bounded(res)
    dist = res.states["sphere_distances"].x
    assert bool((dist < 0).any()), "no control point is inside an obstacle"
    damper = tree.node("sphere_distances").leaves["sphere_damper"]
    assert res.leaf_outputs["sphere_damper"].metric.max() <= damper.metric_cap
    # penetrating and approaching entries get the bounded metric at the distance floor
    out = res.leaf_outputs["sphere_damper"]
    xd = res.states["sphere_distances"].xd
    inside = (dist[..., 0] < 0) & (xd[..., 0] < 0)
    assert inside.any()
    raw = xd[inside] ** 2 / damper.distance_floor**4
    torch.testing.assert_close(out.metric[inside], raw / (1 + raw / damper.metric_cap), rtol=1e-12, atol=0)


def test_zero_velocity(robot, tree) -> None:
    q, _ = _state(robot, 2)
    qd = torch.zeros_like(q)
    ctx = _context(tree, q, qd, 2)
    res = tree(q, qd, ctx, keep=True)
    _assert_finite_bounded(res)
    for name in ("sphere_damper", "plane_damper"):
        assert bool((res.leaf_outputs[name].metric == 0).all())
        assert bool((res.leaf_terms[name][0] == 0).all()) and bool((res.leaf_terms[name][1] == 0).all())
    # at rest the obstacles are inactive: the same q̈ as the tree without them
    bare = build_rmp_vices_tree(robot, spheres=False, planes=False, joint_damping=True)
    ref = bare(q, qd, {k: v for k, v in ctx.items() if not k.startswith(("sphere", "plane"))})
    torch.testing.assert_close(res.qdd, ref.qdd, rtol=1e-12, atol=1e-12)
    # at rest the attractor force is K_p (x_g − x) on the position part
    ee = res.states["ee_position"]
    expected = 150.0 * (ctx["goal_position"] - ee.x[:, 0])
    torch.testing.assert_close(res.leaf_outputs["ee_attractor"].accel[:, 0], expected, rtol=1e-12, atol=1e-12)


def test_stretched_singular_arm(robot, tree) -> None:
    q = torch.zeros(B, 7, dtype=DT)
    q[:, [1, 3, 5]] = math.pi  # joints 2, 4, 6 at π: the arm is straight up
    q[1, [0, 2, 4, 6]] = torch.tensor([0.3, -1.0, 2.0, 0.5], dtype=DT)
    gen = torch.Generator().manual_seed(3)
    qd = 0.5 * torch.randn(B, 7, generator=gen, dtype=DT)
    ctx = _context(tree, q, qd, 3)
    res = tree(q, qd, ctx, keep=True)
    # it is singular: with the rolls at 0 the 6×7 end-effector Jacobian has rank 3 (the roll axes
    # are aligned); with other rolls the small link offsets leave it nearly singular
    jp, _ = res.states["ee_position"].root_jacobian()
    jw, _ = res.states["ee_rotation"].root_jacobian()
    sv = torch.linalg.svdvals(torch.cat([jp[:, 0], jw[:, 0]], dim=1))
    assert bool((sv[0, 3:] < 1e-12).all()) and bool((sv[:, 2] > 0.1).all())
    assert sv[1, -1] < 1e-4
    # the control points lie on (nearly) one vertical line through the base
    cps = res.states["control_points"].x
    assert cps[..., :2].abs().max() < 0.02
    _assert_finite_bounded(res)
    # attractors alone (VICES limit) at the singularity: still finite and capped
    only = build_rmp_vices_tree(robot, spheres=False, planes=False, joint_limits=False)
    res = only(q, qd, {k: v for k, v in ctx.items() if not k.startswith(("sphere", "plane"))}, keep=True)
    _assert_finite_bounded(res)


def test_joints_exactly_at_limits(robot, tree) -> None:
    q, qd = _state(robot, 4)
    lower = torch.tensor(robot.joint_lower, dtype=DT)
    upper = torch.tensor(robot.joint_upper, dtype=DT)
    q = q.clone()
    qd = qd.clone()
    q[0, [1, 3, 5]] = lower[[1, 3, 5]]
    qd[0, [1, 3, 5]] = -2.0  # into the limit
    q[1, [1, 3, 5]] = upper[[1, 3, 5]]
    qd[1, [1, 3, 5]] = 2.0
    ctx = _context(tree, q, qd, 4)
    res = tree(q, qd, ctx, keep=True)
    _assert_finite_bounded(res)
    leaf = tree.node("joints").leaves["joint_limits"]
    metric = res.leaf_outputs["joint_limits"].metric[:, 0]
    bound = leaf.lam.item() / leaf.b_min**2
    # at the limit, moving into it: b = 1 − α ≈ 0, so G reaches λ / b_min²
    torch.testing.assert_close(metric[:, [1, 3, 5]], torch.full((B, 3), bound, dtype=DT), rtol=1e-9, atol=0)
    assert bool((metric[:, [0, 2, 4, 6]] == 0).all())


def test_zero_stiffness(robot, tree) -> None:
    q, qd = _state(robot, 5)
    ctx = _context(tree, q, qd, 5)
    ctx["stiffness_position"] = torch.zeros(B, 3, dtype=DT)
    ctx["stiffness_rotation"] = torch.zeros(B, 3, dtype=DT)
    res = tree(q, qd, ctx, keep=True)
    _assert_finite_bounded(res)
    ee = res.states["ee_position"]
    # K_p = 0: no pull to the goal and, with K_d = 2√K_p, no damping either
    assert bool((res.leaf_outputs["ee_attractor"].accel == 0).all())
    assert bool(ee.xd.abs().max() > 0.01)  # the state is moving, so a damping term would show


# ---------------------------------------------------------------------------------------------
# invalid inputs
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(
    "key", ["q", "qd", "goal_position", "stiffness_rotation", "goal_rotation", "sphere_centers", "plane_normals", "sphere_mask"]
)
def test_non_finite_inputs_raise_value_error_naming_key(robot, tree, key: str, bad: float) -> None:
    q, qd = _state(robot, 6)
    ctx = _context(tree, q, qd, 6)
    inputs = {"q": q.clone(), "qd": qd.clone(), **{k: v.clone() for k, v in ctx.items()}}
    inputs[key].view(-1)[1] = bad
    q_in, qd_in = inputs.pop("q"), inputs.pop("qd")
    with pytest.raises(ValueError, match=f"'{key}'.*NaN or inf"):
        tree(q_in, qd_in, inputs)


@pytest.mark.parametrize(
    "key, shape",
    [
        ("q", (B, 6)),
        ("qd", (B, 6)),
        ("qd", (B + 1, 7)),
        ("goal_position", (B, 4)),
        ("goal_position", (B + 1, 3)),
        ("goal_rotation", (B, 3)),
        ("stiffness_position", (3,)),
        ("sphere_centers", (B, S, 2)),
        ("plane_points", (B, 3)),
        ("sphere_mask", (B + 1, S)),
    ],
)
def test_wrong_shapes_raise_value_error_naming_key(robot, tree, key: str, shape: tuple[int, ...]) -> None:
    q, qd = _state(robot, 7)
    ctx = _context(tree, q, qd, 7)
    inputs = {"q": q, "qd": qd, **ctx}
    inputs[key] = torch.zeros(shape, dtype=DT) + 0.5
    q_in, qd_in = inputs.pop("q"), inputs.pop("qd")
    with pytest.raises(ValueError, match=f"'{key}'.*shape"):
        tree(q_in, qd_in, inputs)


@pytest.mark.parametrize(
    "key, count",
    [("sphere_radii", 1), ("sphere_radii", S - 1), ("sphere_mask", 1), ("plane_normals", 1), ("plane_mask", 1)],
)
def test_inconsistent_obstacle_counts_raise_value_error_naming_key(robot, tree, key: str, count: int) -> None:
    """``sphere_centers [B, S, 3]`` fixes S: radii/mask with another count must not broadcast or crash."""
    q, qd = _state(robot, 8)
    ctx = _context(tree, q, qd, 8)
    ctx[key] = ctx[key][:, :count].contiguous()
    with pytest.raises(ValueError, match=f"'{key}'"):
        tree(q, qd, ctx)


def test_missing_context_key_lists_available(robot, tree) -> None:
    q, qd = _state(robot, 9)
    ctx = _context(tree, q, qd, 9)
    del ctx["goal_rotation"]
    with pytest.raises(KeyError) as info:
        tree(q, qd, ctx)
    message = str(info.value)
    assert "'goal_rotation'" in message
    for key in ctx:
        assert key in message
    # optional keys may be left out (masks, base pose)
    del ctx["sphere_mask"], ctx["plane_mask"]
    ctx["goal_rotation"] = torch.eye(3, dtype=DT).expand(B, 3, 3)
    assert torch.isfinite(tree(q, qd, ctx).qdd).all()


def test_dtype_mismatch_raises_type_error(robot, tree) -> None:
    q, qd = _state(robot, 10)
    ctx = _context(tree, q, qd, 10)
    with pytest.raises(TypeError, match="'qd'"):
        tree(q, qd.float(), ctx)
    with pytest.raises(TypeError, match="'goal_position'"):
        tree(q, qd, {**ctx, "goal_position": ctx["goal_position"].float()})
    with pytest.raises(TypeError, match="'q'"):
        tree(q.long(), qd, ctx)
    with pytest.raises(TypeError, match="'sphere_radii'"):
        tree(q, qd, {**ctx, "sphere_radii": ctx["sphere_radii"].long()})
    with pytest.raises(TypeError, match="'goal_position'"):
        tree(q, qd, {**ctx, "goal_position": ctx["goal_position"].tolist()})


def test_unknown_node_lists_valid_names(tree) -> None:
    with pytest.raises(KeyError) as info:
        tree.node("nope")
    message = str(info.value)
    assert "'nope'" in message
    for name in ("fk", "ee_position", "ee_rotation", "control_points", "sphere_distances", "plane_distances", "joints"):
        assert name in message
    assert tree.node("root") is tree.root
    assert isinstance(tree.node("joints").task_map, JointSpace)


def test_duplicate_names_raise_value_error() -> None:
    tree = RMPTree(2)
    node = tree.add_map("a", DifferentiableMap(lambda q: q, 2))
    node.add_leaf("goal", ImpedanceAttractor())
    with pytest.raises(ValueError, match="'a'"):
        tree.add_map("a", JointSpace())
    with pytest.raises(ValueError, match="'a'"):
        node.add_map("a", JointSpace())
    with pytest.raises(ValueError, match="'goal'"):
        tree.add_leaf("goal", CollisionDamper())
    with pytest.raises(ValueError, match="'goal'"):
        node.add_map("goal", JointSpace())  # leaves and nodes share one namespace
    with pytest.raises(ValueError, match="'root'"):
        tree.add_map("root", JointSpace())
    # nothing was added by the failed calls
    assert [n.name for _, n in tree.nodes()] == ["a"]
    assert list(node.leaves) == ["goal"] and len(tree.root.leaves) == 0


def test_invalid_leaf_and_map_construction() -> None:
    from rmp_torch import JointLimit, LinkPoints

    with pytest.raises(ValueError, match="local_points"):
        LinkPoints([0, 1], torch.zeros(3, 3))
    with pytest.raises(ValueError):
        JointLimit(torch.tensor([0.0, 1.0]), torch.tensor([1.0, 0.5]), torch.tensor([True, True]))
    # an unlimited joint may carry any (even inverted or infinite) range
    leaf = JointLimit(torch.tensor([0.0, np.inf]), torch.tensor([1.0, -np.inf]), torch.tensor([True, False]))
    assert torch.isfinite(leaf.lower).all() and torch.isfinite(leaf.upper).all()


def test_link_points_outside_the_chain_raise_naming_link_index(robot) -> None:
    from rmp_torch import ForwardKinematics, LinkPoints

    with pytest.raises(ValueError, match="link_index"):
        LinkPoints([0, -1], torch.zeros(2, 3))
    bad = RMPTree(dof=7)
    bad.add_map("fk", ForwardKinematics(robot)).add_map("points", LinkPoints([2, 7], torch.zeros(2, 3)))
    with pytest.raises(ValueError, match=r"link_index' must lie in \[0, 7\)"):
        bad(torch.zeros(1, 7, dtype=DT), torch.zeros(1, 7, dtype=DT))
