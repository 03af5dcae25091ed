"""``RMPTree.compile_core`` / ``RMPVICESTransform(compile_tree=True)``: the compiled tree against the eager one.

The oracle is the eager tree (itself tested against brute-force assembly and MuJoCo elsewhere).  Two
tests compile (seconds each with a warm inductor cache, ~30 s cold); the rest never reach the graph.
"""

from __future__ import annotations

import math
import warnings

import pytest
import torch

from envs import TrajFollowEnv
from rmp_torch import build_rmp_vices_tree
from rmp_torch.robots import jaco2
from rmp_torch.transforms import DEFAULT_TREE_OPTIONS, controlled_env

DT = torch.float64


def _rotation(axis_angle: torch.Tensor) -> torch.Tensor:
    """``[B, 3]`` axis-angle → ``[B, 3, 3]`` rotation (Rodrigues)."""
    angle = axis_angle.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    k = axis_angle / angle
    zero = torch.zeros_like(k[:, 0])
    skew = torch.stack([zero, -k[:, 2], k[:, 1], k[:, 2], zero, -k[:, 0], -k[:, 1], k[:, 0], zero], -1).reshape(-1, 3, 3)
    s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
    return torch.eye(3, dtype=axis_angle.dtype) + s * skew + (1 - c) * skew @ skew


def _state(b: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """Random joint state, far goals, spheres around the arm (one masked) and a floor, float64."""
    robot = jaco2()
    gen = torch.Generator().manual_seed(seed)
    lower, upper = (torch.as_tensor(x, dtype=DT) for x in (robot.joint_lower, robot.joint_upper))
    lower, upper = torch.where(torch.isfinite(lower), lower, -math.pi), torch.where(torch.isfinite(upper), upper, math.pi)
    q = lower + (upper - lower) * (0.1 + 0.8 * torch.rand(b, 7, generator=gen, dtype=DT))
    qd = torch.randn(b, 7, generator=gen, dtype=DT)
    ctx = {
        "goal_position": torch.tensor([0.4, 0.0, 0.5], dtype=DT) + 0.3 * torch.randn(b, 3, generator=gen, dtype=DT),
        "goal_rotation": _rotation(torch.randn(b, 3, generator=gen, dtype=DT)),
        "stiffness_position": 10.0 + 290.0 * torch.rand(b, 3, generator=gen, dtype=DT),
        "stiffness_rotation": 10.0 + 290.0 * torch.rand(b, 3, generator=gen, dtype=DT),
        "sphere_centers": torch.tensor([0.3, 0.0, 0.6], dtype=DT) + 0.3 * torch.randn(b, 3, 3, generator=gen, dtype=DT),
        "sphere_radii": torch.full((b, 3), 0.08, dtype=DT),
        "sphere_mask": torch.tensor([1.0, 1.0, 0.0], dtype=DT).expand(b, 3).clone(),
        "plane_points": torch.zeros(b, 1, 3, dtype=DT),
        "plane_normals": torch.tensor([0.0, 0.0, 1.0], dtype=DT).expand(b, 1, 3).clone(),
        "plane_mask": torch.ones(b, 1, dtype=DT),
    }
    return q, qd, ctx


def _tree():
    return build_rmp_vices_tree(jaco2(), **DEFAULT_TREE_OPTIONS).to(DT)


def test_compiled_tree_matches_the_eager_tree_float64() -> None:
    q, qd, ctx = _state(8)
    eager = _tree()(q, qd, ctx)
    tree = _tree().compile_core()
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # a silent fallback to eager would make this test vacuous
        compiled = tree(q, qd, ctx)
    assert tree.is_compiled
    assert eager.qdd.abs().max() > 1.0  # a state where the tree does something
    for name in ("qdd", "force", "metric"):
        want, got = getattr(eager, name), getattr(compiled, name)
        scale = want.abs().max().item()
        assert (got - want).abs().max().item() <= 1e-9 * scale, name
    # a second state at the same shapes reuses the graph and still agrees
    q2, qd2, ctx2 = _state(8, seed=1)
    assert torch.allclose(tree(q2, qd2, ctx2).qdd, _tree()(q2, qd2, ctx2).qdd, rtol=1e-9, atol=1e-9)


def test_compiled_tree_still_validates_inputs_and_keeps_terms_eagerly() -> None:
    q, qd, ctx = _state(2)
    tree = _tree().compile_core()
    bad = dict(ctx, goal_position=ctx["goal_position"].clone())
    bad["goal_position"][1, 0] = float("nan")
    with pytest.raises(ValueError, match="goal_position"):
        tree(q, qd, bad)
    with pytest.raises(KeyError, match="goal_rotation"):
        tree(q, qd, {k: v for k, v in ctx.items() if k != "goal_rotation"})
    kept = tree(q, qd, ctx, keep=True)  # keep=True takes the eager path (per-leaf terms are Python objects)
    assert set(kept.leaf_terms) and torch.allclose(kept.qdd, _tree()(q, qd, ctx).qdd, rtol=1e-12, atol=1e-12)


def test_compile_failure_warns_and_falls_back_to_eager() -> None:
    q, qd, ctx = _state(2)
    tree = _tree().compile_core()

    def broken(*args: object) -> None:
        raise RuntimeError("no C++ compiler")

    tree._compiled = broken
    with pytest.warns(UserWarning, match="no C\\+\\+ compiler"):
        result = tree(q, qd, ctx)
    assert not tree.is_compiled
    assert torch.allclose(result.qdd, _tree()(q, qd, ctx).qdd, rtol=1e-12, atol=1e-12)


def test_adding_a_leaf_after_compiling_rebuilds_the_graph() -> None:
    tree = _tree().compile_core()
    old = tree._compiled
    from rmp_torch import JointDamping

    tree.add_leaf("extra_damping", JointDamping(damping=1.0, weight=0.1))
    assert tree.is_compiled and tree._compiled is not old


def test_compiled_transform_steps_like_the_eager_transform() -> None:
    """Same seed and actions through the env: the compiled controller's rollout equals the eager one (float32)."""
    kwargs = dict(num_envs=4, seed=3, terminate_on_collision=False, terminate_on_joint_limit=False)
    envs = [controlled_env(TrajFollowEnv(**kwargs), "rmp_vices", compile_tree=flag) for flag in (False, True)]
    assert envs[1].transform[0].tree.is_compiled and not envs[0].transform[0].tree.is_compiled
    gen = torch.Generator().manual_seed(0)
    actions = [2 * torch.rand(envs[0].action_spec.shape, generator=gen) - 1 for _ in range(3)]
    finals = []
    for env in envs:
        td = env.reset()
        for action in actions:
            td = env.step(td.set("action", action))["next"]
        finals.append(td)
    for key in (("robot", "q"), ("robot", "qd"), ("robot", "ee_position")):
        assert torch.allclose(finals[1][key], finals[0][key], rtol=1e-3, atol=1e-4), key
    assert finals[0]["robot", "qd"].abs().max() > 0.05  # the arm moved
