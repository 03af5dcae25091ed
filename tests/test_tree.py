"""The RMP tree against brute-force assembly (docs/maths.md §1): dense autograd Jacobians of the composed
maps, J̇q̇ as the second directional derivative by nested reverse-mode autograd, and for the Jaco an
independent forward kinematics written here from the MuJoCo model's body offsets (itself checked
against MuJoCo).  Also: the attractor-only tree reproduces the task accelerations exactly, batch
invariance, masked obstacles, and the numerics of ``resolve``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import mujoco
import numpy as np
import pytest
import torch
from torch.autograd.functional import jacobian

from rmp_torch import (
    CollisionDamper,
    DifferentiableMap,
    DistanceToPlanes,
    JointSpace,
    Leaf,
    LeafOutput,
    LinkPoints,
    RMPTree,
    SelectCoordinates,
    build_rmp_vices_tree,
    resolve,
)
from rmp_torch.robots import jaco2

#: a float64 regulariser at rounding level: the tree's resolve is M⁺f itself (the default ε is float32's, for every dtype)
EXACT_EPS_REL = 8 * torch.finfo(torch.float64).eps

DT = torch.float64


def assert_scaled_close(actual: torch.Tensor, expected: torch.Tensor, tol: float, what: str = "") -> None:
    """``max |actual − expected| ≤ tol · max(1, max |expected|)``."""
    actual, expected = torch.as_tensor(actual), torch.as_tensor(expected)
    assert actual.shape == expected.shape, (what, actual.shape, expected.shape)
    scale = max(1.0, expected.abs().max().item())
    err = (actual - expected).abs().max().item()
    assert err <= tol * scale, f"{what}: max error {err:.3e} > {tol:.1e} × {scale:.3e}"


def jac_and_curvature(fn: Callable[[torch.Tensor], torch.Tensor], q: torch.Tensor, qd: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """``φ(q)``, dense ``J = ∂φ/∂q`` and ``J̇q̇ = Σ_ij ∂²φ/∂q_i∂q_j q̇_i q̇_j`` (nested reverse mode)."""
    y = fn(q)
    jac = jacobian(fn, q, vectorize=True)

    def j_qd(z: torch.Tensor) -> torch.Tensor:
        return jacobian(fn, z, create_graph=True, vectorize=True) @ qd

    curvature = jacobian(j_qd, q, vectorize=True) @ qd
    return y.detach(), jac.detach(), curvature.detach()


def brute_pullback(jac: torch.Tensor, jdqd: torch.Tensor, out_force: torch.Tensor, metric: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """``Σ_k J_kᵀ (f_k − M_k J̇q̇_k)``, ``Σ_k J_kᵀ M_k J_k`` for one sample.

    jac ``[K, m, n]``, jdqd ``[K, m]``, out_force ``[K, m]``, metric ``[K, m]`` (diagonal) or ``[K, m, m]``.
    """
    full = metric if metric.dim() == 3 else torch.diag_embed(metric)
    residual = out_force - (full @ jdqd[..., None])[..., 0]
    force = torch.einsum("kmn,km->n", jac, residual)
    mat = torch.einsum("kmi,kml,klj->ij", jac, full, jac)
    return force, mat


def leaf_force(out: LeafOutput) -> torch.Tensor:
    if out.force is not None:
        return out.force
    if out.diagonal:
        return out.metric * out.accel
    return (out.metric @ out.accel[..., None])[..., 0]


# ---------------------------------------------------------------------------------------------
# (1a) random trees of DifferentiableMaps
# ---------------------------------------------------------------------------------------------
class StateLeaf(Leaf):
    """A leaf with state-dependent acceleration and a random full or diagonal SPD metric."""

    def __init__(self, dim: int, full: bool, own_force: bool, gen: torch.Generator) -> None:
        super().__init__()
        self.full, self.own_force = full, own_force
        self.target = torch.randn(dim, generator=gen, dtype=DT)
        self.A = torch.randn(dim, dim, generator=gen, dtype=DT)
        self.c = torch.randn(dim, generator=gen, dtype=DT)

    def forward(self, state, context):
        x, xd = state.x, state.xd  # [B, 1, m]
        accel = -3.0 * (x - self.target) - 1.5 * xd + torch.sin(x) * xd
        if self.full:
            lower = self.A + torch.diag_embed(torch.tanh(x))  # [B, 1, m, m]
            metric = lower @ lower.transpose(-1, -2) + 0.1 * torch.eye(x.shape[-1], dtype=DT)
        else:
            metric = torch.nn.functional.softplus(x + self.c) + 0.05 * xd**2
        force = None
        if self.own_force:
            force = (metric * accel if not self.full else (metric @ accel[..., None])[..., 0]) + torch.cos(x) * xd**2
        return LeafOutput(accel, metric, force)


def _smooth_map(d_in: int, d_out: int, gen: torch.Generator) -> Callable[[torch.Tensor], torch.Tensor]:
    w = torch.randn(d_out, d_in, generator=gen, dtype=DT) / math.sqrt(d_in)
    v = torch.randn(d_out, d_in, generator=gen, dtype=DT) / math.sqrt(d_in)
    b = torch.randn(d_out, generator=gen, dtype=DT)

    def fn(x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(w @ x + b) + 0.5 * (v @ x) + 0.1 * (v @ x) ** 2

    return fn


def _random_tree(seed: int) -> tuple[RMPTree, int, list[tuple[str, Callable[[torch.Tensor], torch.Tensor]]]]:
    """A random tree and, per leaf, the composed map ``q → leaf coordinates`` written independently."""
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    tree = RMPTree(dof=n)
    leaves: list[tuple[str, Callable]] = []
    counter = [0]

    def grow(node, dim: int, composed: Callable, depth: int) -> None:
        for _ in range(int(rng.integers(1, 3)) if depth < 3 else 0):
            counter[0] += 1
            kind = rng.choice(["smooth", "smooth", "select", "joint"])
            if kind == "smooth":
                d_out = int(rng.integers(1, 5))
                fn = _smooth_map(dim, d_out, gen)
                child = node.add_map(f"map{counter[0]}", DifferentiableMap(fn, d_out))
                child_fn = (lambda f, g: lambda q: f(g(q)))(fn, composed)
            elif kind == "select":
                idx = sorted(rng.choice(dim, size=int(rng.integers(1, dim + 1)), replace=False).tolist())
                d_out = len(idx)
                child = node.add_map(f"map{counter[0]}", SelectCoordinates(idx))
                child_fn = (lambda ii, g: lambda q: g(q)[ii])(idx, composed)
            else:
                d_out = dim
                child = node.add_map(f"map{counter[0]}", JointSpace())
                child_fn = composed
            for j in range(int(rng.integers(1, 3))):
                name = f"leaf{counter[0]}_{j}"
                child.add_leaf(name, StateLeaf(d_out, full=bool(rng.integers(2)), own_force=bool(rng.integers(2)), gen=gen))
                leaves.append((name, child_fn))
            grow(child, d_out, child_fn, depth + 1)

    grow(tree.root, n, lambda q: q, 0)
    tree.add_leaf("root_leaf", StateLeaf(n, full=True, own_force=False, gen=gen))
    leaves.append(("root_leaf", lambda q: q))
    return tree, n, leaves


@pytest.mark.parametrize("seed", range(6))
def test_random_tree_pullback_equals_brute_force(seed: int) -> None:
    tree, n, leaves = _random_tree(seed)
    gen = torch.Generator().manual_seed(100 + seed)
    b = 3
    q = torch.randn(b, n, generator=gen, dtype=DT)
    qd = torch.randn(b, n, generator=gen, dtype=DT)
    res = tree(q, qd, {}, keep=True)
    assert set(res.leaf_terms) == {name for name, _ in leaves}
    total_f = torch.zeros(b, n, dtype=DT)
    total_m = torch.zeros(b, n, n, dtype=DT)
    for name, fn in leaves:
        out = res.leaf_outputs[name]
        for i in range(b):
            y, jac, jdqd = jac_and_curvature(fn, q[i], qd[i])
            if jac.dim() == 1:  # scalar coordinates
                jac, y, jdqd = jac[None], y[None], jdqd[None]
            f_i, m_i = brute_pullback(jac[None], jdqd[None], leaf_force(out)[i], out.metric[i])
            assert_scaled_close(res.leaf_terms[name][0][i], f_i, 1e-10, f"{name} force")
            assert_scaled_close(res.leaf_terms[name][1][i], m_i, 1e-10, f"{name} metric")
            total_f[i] += f_i
            total_m[i] += m_i
    assert_scaled_close(res.force, total_f, 1e-10, "force")
    assert_scaled_close(res.metric, total_m, 1e-10, "metric")
    # and the tree's own node states are the composed maps (x and ẋ = J q̇)
    for name, fn in leaves:
        node_name = next(node.name for _, node in tree.nodes() if name in node.leaves) if name != "root_leaf" else "root"
        state = res.states[node_name]
        for i in range(b):
            y, jac, _ = jac_and_curvature(fn, q[i], qd[i])
            assert_scaled_close(state.x[i, 0], y.reshape(-1), 1e-12, f"{node_name} x")
            assert_scaled_close(state.xd[i, 0], (jac.reshape(-1, n) @ qd[i]), 1e-12, f"{node_name} xd")


def test_curvature_oracle_matches_finite_differences() -> None:
    """The nested-autograd J̇q̇ used as the oracle agrees with central differences of J along q̇."""
    gen = torch.Generator().manual_seed(5)
    fn = _smooth_map(4, 3, gen)
    q, qd = torch.randn(4, generator=gen, dtype=DT), torch.randn(4, generator=gen, dtype=DT)
    _, _, jdqd = jac_and_curvature(fn, q, qd)
    h = 1e-5
    fd = (jacobian(fn, q + h * qd) - jacobian(fn, q - h * qd)) @ qd / (2 * h)
    assert_scaled_close(jdqd, fd, 1e-8)
    assert jdqd.abs().max() > 1e-2


# ---------------------------------------------------------------------------------------------
# (1b) the Jaco RMP-VICES tree against an independent forward kinematics
# ---------------------------------------------------------------------------------------------
def _quat_mat(quat: np.ndarray) -> torch.Tensor:
    w, x, y, z = quat / np.linalg.norm(quat)
    return torch.tensor(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ],
        dtype=DT,
    )


class ReferenceFK:
    """World poses of the Jaco's links from the MJCF body offsets: ``T_i = T_{i−1} · T(pos_i, quat_i) · Rz(q_i)``."""

    def __init__(self, robot) -> None:
        model = robot.model
        self.robot = robot
        self.link_ids = [model.body(name).id for name in robot.link_names]
        base = model.body(robot.base_body).id
        assert model.body_parentid[base] == 0
        self.base_pos = torch.tensor(model.body_pos[base], dtype=DT)
        self.base_rot = _quat_mat(model.body_quat[base])
        self.pos = [torch.tensor(model.body_pos[i], dtype=DT) for i in self.link_ids]
        self.rot = [_quat_mat(model.body_quat[i]) for i in self.link_ids]
        cp = robot.control_points
        self.cp_link = [int(k) for k in cp.link_index]
        self.cp_local = torch.tensor(cp.local_centers, dtype=DT)
        self.cp_radii = torch.tensor(cp.radii, dtype=DT)
        self.ee_link = robot.ee_link_index
        self.ee_offset = torch.tensor(robot.ee_offset, dtype=DT)
        self.ee_rot = torch.tensor(robot.ee_rotation_offset, dtype=DT)

    def links(self, q: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        rot, pos = self.base_rot, self.base_pos
        rots, poss = [], []
        for i in range(len(self.link_ids)):
            pos = pos + rot @ self.pos[i]
            c, s = torch.cos(q[i]), torch.sin(q[i])
            zero, one = torch.zeros_like(c), torch.ones_like(c)
            rz = torch.stack([torch.stack([c, -s, zero]), torch.stack([s, c, zero]), torch.stack([zero, zero, one])])
            rot = rot @ self.rot[i] @ rz
            rots.append(rot)
            poss.append(pos)
        return rots, poss

    def ee_position(self, q: torch.Tensor) -> torch.Tensor:
        rots, poss = self.links(q)
        return poss[self.ee_link] + rots[self.ee_link] @ self.ee_offset

    def ee_rotation(self, q: torch.Tensor) -> torch.Tensor:
        rots, _ = self.links(q)
        return rots[self.ee_link] @ self.ee_rot

    def control_points(self, q: torch.Tensor) -> torch.Tensor:
        rots, poss = self.links(q)
        return torch.stack([poss[k] + rots[k] @ self.cp_local[i] for i, k in enumerate(self.cp_link)])


@pytest.fixture(scope="module")
def robot():
    return jaco2()


@pytest.fixture(scope="module")
def ref(robot):
    return ReferenceFK(robot)


def test_reference_fk_matches_mujoco(robot, ref) -> None:
    model = robot.model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-np.pi, np.pi, size=7)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        rots, poss = ref.links(torch.tensor(q))
        for i, body in enumerate(ref.link_ids):
            np.testing.assert_allclose(poss[i].numpy(), data.xpos[body], atol=1e-12)
            np.testing.assert_allclose(rots[i].numpy(), data.xmat[body].reshape(3, 3), atol=1e-12)
        site = model.site(robot.ee_site).id
        np.testing.assert_allclose(ref.ee_position(torch.tensor(q)).numpy(), data.site_xpos[site], atol=1e-12)
        np.testing.assert_allclose(ref.ee_rotation(torch.tensor(q)).numpy(), data.site_xmat[site].reshape(3, 3), atol=1e-12)


def _angular(ref: ReferenceFK, q: torch.Tensor, qd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``R``, ``J_ω`` (columns ``vee(∂R/∂q_j Rᵀ)``) and ``J̇_ω q̇`` (derivative of ``J_ω(q) q̇`` along ``q̇``)."""

    def j_omega(z: torch.Tensor, create_graph: bool) -> torch.Tensor:
        rot = ref.ee_rotation(z)
        d_rot = jacobian(ref.ee_rotation, z, create_graph=create_graph, vectorize=True)  # [3, 3, n]
        w = torch.einsum("ikn,jk->nij", d_rot, rot)  # ∂R/∂q_j Rᵀ, skew
        return torch.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]])  # [3, n]

    jac = j_omega(q, False).detach()
    jdqd = (jacobian(lambda z: j_omega(z, True) @ qd, q, vectorize=True) @ qd).detach()
    return ref.ee_rotation(q).detach(), jac, jdqd


def _jaco_context(b: int, s: int, planes: int, seed: int, ref: ReferenceFK, q: torch.Tensor) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    ctx: dict[str, torch.Tensor] = {}
    ee = torch.stack([ref.ee_position(q[i]) for i in range(b)])
    ctx["goal_position"] = ee + 0.1 * torch.randn(b, 3, generator=gen, dtype=DT)
    ctx["stiffness_position"] = 10.0 + 290.0 * torch.rand(b, 3, generator=gen, dtype=DT)
    goals = []
    for i in range(b):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        k = torch.tensor([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]], dtype=DT)
        th = 0.4
        goals.append((torch.eye(3, dtype=DT) + math.sin(th) * k + (1 - math.cos(th)) * k @ k) @ ref.ee_rotation(q[i]))
    ctx["goal_rotation"] = torch.stack(goals)
    ctx["stiffness_rotation"] = 10.0 + 290.0 * torch.rand(b, 3, generator=gen, dtype=DT)
    # spheres near random control points, so the damper metrics are far from zero
    centers = []
    for i in range(b):
        pts = ref.control_points(q[i])
        idx = torch.randint(0, pts.shape[0], (s,), generator=gen)
        centers.append(pts[idx] + 0.25 * torch.nn.functional.normalize(torch.randn(s, 3, generator=gen, dtype=DT), dim=-1))
    ctx["sphere_centers"] = torch.stack(centers)
    ctx["sphere_radii"] = 0.05 + 0.1 * torch.rand(b, s, generator=gen, dtype=DT)
    mask = torch.ones(b, s, dtype=DT)
    mask[:, -1] = 0.0
    ctx["sphere_mask"] = mask
    ctx["plane_points"] = torch.randn(b, planes, 3, generator=gen, dtype=DT) * 0.3
    ctx["plane_normals"] = torch.randn(b, planes, 3, generator=gen, dtype=DT) * 2.0  # not unit: the map normalises
    pmask = torch.ones(b, planes, dtype=DT)
    pmask[0, 0] = 0.0
    ctx["plane_mask"] = pmask
    return ctx


def _jaco_state(b: int, seed: int, robot) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    lo = torch.tensor(np.where(robot.limited, robot.joint_lower, -np.pi), dtype=DT)
    hi = torch.tensor(np.where(robot.limited, robot.joint_upper, np.pi), dtype=DT)
    q = lo + (hi - lo) * (0.1 + 0.8 * torch.rand(b, 7, generator=gen, dtype=DT))
    qd = 0.6 * torch.randn(b, 7, generator=gen, dtype=DT)
    return q, qd


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"collision": {"curvature": True, "cutoff": 0.4, "metric_cap": 100.0}, "joint_limit": {"curvature": True}, "joint_damping": True},
    ],
    ids=["paper", "gds"],
)
def test_jaco_tree_pullback_equals_brute_force(robot, ref, options) -> None:
    b, s, planes = 2, 3, 2
    q, qd = _jaco_state(b, 1, robot)
    ctx = _jaco_context(b, s, planes, 2, ref, q)
    tree = build_rmp_vices_tree(robot, **options)
    res = tree(q, qd, ctx, keep=True)
    radii = ref.cp_radii
    p_count = radii.shape[0]
    total_f = torch.zeros(b, 7, dtype=DT)
    total_m = torch.zeros(b, 7, 7, dtype=DT)
    for i in range(b):
        centers, sph_r = ctx["sphere_centers"][i], ctx["sphere_radii"][i]
        normals = ctx["plane_normals"][i] / ctx["plane_normals"][i].norm(dim=-1, keepdim=True)
        points = ctx["plane_points"][i]

        def spheres(z: torch.Tensor, centers=centers, sph_r=sph_r) -> torch.Tensor:  # entry k = p·S + s: ‖p − c‖ − R − r_cp
            pts = ref.control_points(z)
            return ((pts[:, None] - centers[None]).norm(dim=-1) - sph_r[None] - radii[:, None]).reshape(-1)

        def plane_d(z: torch.Tensor, normals=normals, points=points) -> torch.Tensor:  # nᵀ(p − c) − r_cp
            pts = ref.control_points(z)
            return (torch.einsum("lk,plk->pl", normals, pts[:, None] - points[None]) - radii[:, None]).reshape(-1)

        masks = {
            "sphere_damper": ctx["sphere_mask"][i].bool().repeat(p_count),
            "plane_damper": ctx["plane_mask"][i].bool().repeat(p_count),
        }
        pieces = {
            "ee_attractor": (ref.ee_position, "ee_position"),
            "sphere_damper": (spheres, "sphere_distances"),
            "plane_damper": (plane_d, "plane_distances"),
            "joint_limits": (lambda z: z, "joints"),
        }
        if options.get("joint_damping"):
            pieces["joint_damping"] = (lambda z: z, "joints")
        for name, (fn, node_name) in pieces.items():
            y, jac, jdqd = jac_and_curvature(fn, q[i], qd[i])
            k = y.numel() // (3 if name == "ee_attractor" else (7 if node_name == "joints" else 1))
            m = y.numel() // k
            jac, jdqd, y = jac.reshape(k, m, 7), jdqd.reshape(k, m), y.reshape(k, m)
            state = res.states[node_name]
            assert_scaled_close(state.x[i], y, 1e-12, f"{node_name} x")
            assert_scaled_close(state.xd[i], (jac @ qd[i]), 1e-12, f"{node_name} xd")
            root_j, root_jdqd = state.root_jacobian()
            assert_scaled_close(root_j[i], jac, 1e-11, f"{node_name} J")
            assert_scaled_close(root_jdqd[i], jdqd, 1e-10, f"{node_name} Jdqd")
            out = res.leaf_outputs[name]
            f_leaf, metric = leaf_force(out)[i], out.metric[i]
            if name in masks:
                keep = masks[name][:, None]
                f_leaf, metric = torch.where(keep, f_leaf, 0.0), torch.where(keep, metric, 0.0)
            f_i, m_i = brute_pullback(jac, jdqd, f_leaf, metric)
            if name.endswith("damper"):
                assert m_i.abs().max() > 1.0, f"{name}: test state does not exercise the damper"
            assert_scaled_close(res.leaf_terms[name][0][i], f_i, 1e-10, f"{name} force")
            assert_scaled_close(res.leaf_terms[name][1][i], m_i, 1e-10, f"{name} metric")
            total_f[i] += f_i
            total_m[i] += m_i
        # orientation leaf on SO(3) with angular-velocity coordinates
        rot, jw, jwdqd = _angular(ref, q[i], qd[i])
        state = res.states["ee_rotation"]
        assert_scaled_close(state.x[i, 0], rot, 1e-12, "ee rotation")
        assert_scaled_close(state.xd[i, 0], jw @ qd[i], 1e-12, "omega")
        out = res.leaf_outputs["ee_orientation"]
        f_i, m_i = brute_pullback(jw[None], jwdqd[None], leaf_force(out)[i], out.metric[i])
        assert_scaled_close(res.leaf_terms["ee_orientation"][0][i], f_i, 1e-10, "orientation force")
        assert_scaled_close(res.leaf_terms["ee_orientation"][1][i], m_i, 1e-10, "orientation metric")
        total_f[i] += f_i
        total_m[i] += m_i
    assert_scaled_close(res.force, total_f, 1e-10, "force")
    assert_scaled_close(res.metric, total_m, 1e-10, "metric")


# ---------------------------------------------------------------------------------------------
# (2) attractors only: the task-space behaviour is VICES'
# ---------------------------------------------------------------------------------------------
def test_attractors_only_reproduce_task_accelerations(robot, ref) -> None:
    tree = build_rmp_vices_tree(robot, spheres=False, planes=False, joint_limits=False)
    tree.eps_rel = EXACT_EPS_REL
    gen = torch.Generator().manual_seed(11)
    checked = 0
    for trial in range(12):
        q = (torch.rand(1, 7, generator=gen, dtype=DT) * 2 - 1) * math.pi
        q[0, 1], q[0, 3], q[0, 5] = 1.3 + 3.0 * torch.rand(3, generator=gen, dtype=DT)
        qd = 0.5 * torch.randn(1, 7, generator=gen, dtype=DT)
        ctx = _jaco_context(1, 1, 1, 50 + trial, ref, q)
        _, jp, jpdqd = jac_and_curvature(ref.ee_position, q[0], qd[0])
        rot, jw, jwdqd = _angular(ref, q[0], qd[0])
        jac = torch.cat([jp, jw])
        if torch.linalg.svdvals(jac).min() < 0.05:
            continue
        res = tree(q, qd, ctx)
        assert res.qdd.norm() < 1e3, "acceleration cap reached; pick another state"
        x, xd, w = ref.ee_position(q[0]).detach(), jp @ qd[0], jw @ qd[0]
        kp, kr = ctx["stiffness_position"][0], ctx["stiffness_rotation"][0]
        a_pos = kp * (ctx["goal_position"][0] - x) - 2 * kp.sqrt() * xd
        err = 0.5 * sum(torch.linalg.cross(rot[:, i], ctx["goal_rotation"][0][:, i]) for i in range(3))
        a_ori = kr * err - 2 * kr.sqrt() * w
        achieved = jac @ res.qdd[0] + torch.cat([jpdqd, jwdqd])
        torch.testing.assert_close(achieved, torch.cat([a_pos, a_ori]), rtol=0, atol=1e-8)
        assert torch.cat([a_pos, a_ori]).abs().max() > 1.0
        checked += 1
    assert checked >= 6


# ---------------------------------------------------------------------------------------------
# (3) batch invariance
# ---------------------------------------------------------------------------------------------
def test_batch_invariance_jaco(robot, ref) -> None:
    b = 6
    q, qd = _jaco_state(b, 21, robot)
    ctx = _jaco_context(b, 3, 2, 22, ref, q)
    tree = build_rmp_vices_tree(robot, joint_damping=True, collision={"curvature": True})
    res = tree(q, qd, ctx, keep=True)
    for i in range(b):
        one = tree(q[i : i + 1], qd[i : i + 1], {k: v[i : i + 1] for k, v in ctx.items()})
        for field in ("qdd", "force", "metric"):
            assert_scaled_close(getattr(res, field)[i], getattr(one, field)[0], 1e-10, field)
    # [2, 3] batch dims: same numbers, reshaped
    shaped = tree(q.reshape(2, 3, 7), qd.reshape(2, 3, 7), {k: v.reshape(2, 3, *v.shape[1:]) for k, v in ctx.items()}, keep=True)
    assert shaped.qdd.shape == (2, 3, 7) and shaped.metric.shape == (2, 3, 7, 7)
    for field in ("qdd", "force", "metric"):
        assert_scaled_close(getattr(shaped, field).reshape(getattr(res, field).shape), getattr(res, field), 1e-10, field)
    for name, (f_i, m_i) in shaped.leaf_terms.items():
        assert f_i.shape == (2, 3, 7)
        assert_scaled_close(f_i.reshape(b, 7), res.leaf_terms[name][0], 1e-10, name)
        assert_scaled_close(m_i.reshape(b, 7, 7), res.leaf_terms[name][1], 1e-10, name)
    # the batch is not trivially constant
    assert (res.qdd[0] - res.qdd[1]).abs().max() > 1e-3


def test_batch_invariance_random_tree() -> None:
    tree, n, _ = _random_tree(3)
    gen = torch.Generator().manual_seed(4)
    q, qd = torch.randn(5, n, generator=gen, dtype=DT), torch.randn(5, n, generator=gen, dtype=DT)
    res = tree(q, qd)
    for i in range(5):
        one = tree(q[i], qd[i])  # unbatched [n] input
        assert one.qdd.shape == (n,)
        for field in ("qdd", "force", "metric"):
            assert_scaled_close(getattr(res, field)[i], getattr(one, field), 1e-10, field)


# ---------------------------------------------------------------------------------------------
# (4) masked obstacles change nothing
# ---------------------------------------------------------------------------------------------
def test_masked_obstacles_change_nothing(robot, ref) -> None:
    b = 3
    q, qd = _jaco_state(b, 31, robot)
    ctx = _jaco_context(b, 3, 2, 32, ref, q)
    ctx["sphere_mask"] = torch.ones(b, 3, dtype=DT)
    ctx["plane_mask"] = torch.ones(b, 2, dtype=DT)
    tree = build_rmp_vices_tree(robot, joint_damping=True)
    base = tree(q, qd, ctx, keep=True)
    # padding with arbitrary finite values: a sphere centred on a control point, a huge one that
    # swallows the arm, one far away; a plane through the arm with a zero normal, a huge offset
    cp0 = base.states["control_points"].x[:, 0]
    pad_c = torch.stack([cp0, cp0 + 1e-12, torch.full((b, 3), 1e6, dtype=DT), torch.full((b, 3), -3.0, dtype=DT)], dim=1)
    pad_r = torch.tensor([0.2, 1e3, 5.0, 0.0], dtype=DT).expand(b, 4)
    pad_pp = torch.stack([cp0, torch.full((b, 3), 1e5, dtype=DT)], dim=1)
    pad_pn = torch.stack([torch.zeros(b, 3, dtype=DT), torch.tensor([1e-30, 0.0, -7.0], dtype=DT).expand(b, 3)], dim=1)
    padded = dict(ctx)
    padded["sphere_centers"] = torch.cat([ctx["sphere_centers"][:, :1], pad_c[:, :2], ctx["sphere_centers"][:, 1:], pad_c[:, 2:]], dim=1)
    padded["sphere_radii"] = torch.cat([ctx["sphere_radii"][:, :1], pad_r[:, :2], ctx["sphere_radii"][:, 1:], pad_r[:, 2:]], dim=1)
    padded["sphere_mask"] = torch.tensor([1, 0, 0, 1, 1, 0, 0], dtype=DT).expand(b, 7)
    padded["plane_points"] = torch.cat([pad_pp[:, :1], ctx["plane_points"], pad_pp[:, 1:]], dim=1)
    padded["plane_normals"] = torch.cat([pad_pn[:, :1], ctx["plane_normals"], pad_pn[:, 1:]], dim=1)
    padded["plane_mask"] = torch.tensor([False, True, True, False]).expand(b, 4)  # bool masks are accepted too
    res = tree(q, qd, padded, keep=True)
    for field in ("qdd", "force", "metric"):
        torch.testing.assert_close(getattr(res, field), getattr(base, field), rtol=1e-12, atol=1e-12)
    for name in base.leaf_terms:
        torch.testing.assert_close(res.leaf_terms[name], base.leaf_terms[name], rtol=1e-12, atol=1e-12)
    assert base.leaf_terms["sphere_damper"][1].abs().max() > 1.0  # real obstacles do act

    # all obstacles masked: their leaves contribute exactly zero, and the tree equals one without them
    only_pad = dict(padded)
    only_pad["sphere_mask"] = torch.zeros(b, 7, dtype=DT)
    only_pad["plane_mask"] = torch.zeros(b, 4, dtype=DT)
    res = tree(q, qd, only_pad, keep=True)
    for name in ("sphere_damper", "plane_damper"):
        f_i, m_i = res.leaf_terms[name]
        assert bool((f_i == 0).all()) and bool((m_i == 0).all()), name
    bare = build_rmp_vices_tree(robot, spheres=False, planes=False, joint_damping=True)
    bare_ctx = {k: v for k, v in ctx.items() if not k.startswith(("sphere", "plane"))}
    ref_res = bare(q, qd, bare_ctx)
    for field in ("qdd", "force", "metric"):
        torch.testing.assert_close(getattr(res, field), getattr(ref_res, field), rtol=1e-12, atol=1e-12)


def _planes_by_hand(robot, groups: list[tuple[str, np.ndarray, str, CollisionDamper]]) -> RMPTree:
    """The RMP-VICES tree without its plane maps, plus one point map × plane map × damper per group
    ``(name, control-point rows [P] bool, plane-mask context key, damper)``: an oracle built from the public maps."""
    cp = robot.control_points
    oracle = build_rmp_vices_tree(robot, planes=False)
    fk = oracle.node("fk")
    for name, rows, mask_key, damper in groups:
        local, radii = torch.as_tensor(cp.local_centers[rows]), torch.as_tensor(cp.radii[rows])
        points = fk.add_map(f"{name}_points", LinkPoints(cp.link_index[rows], local, radii))
        points.add_map(f"{name}_planes", DistanceToPlanes(mask_key=mask_key)).add_leaf(f"{name}_damper", damper)
    return oracle


def test_hand_contact_planes_equal_a_tree_without_the_hand_on_them(robot, ref) -> None:
    """``hand_geoms``: the hand's points ignore the planes flagged in ``plane_hand_contact``, nothing else changes.

    Oracle: a second tree built by hand from the public maps, with the arm's and the hand's control points in
    two separate point maps, and the hand's plane mask zeroed on the flagged planes.
    """
    b, planes = 3, 3
    q, qd = _jaco_state(b, 41, robot)
    ctx = _jaco_context(b, 2, planes, 42, ref, q)
    contact = torch.tensor([[0, 1, 0], [1, 1, 0], [0, 0, 0]], dtype=DT)
    tree = build_rmp_vices_tree(robot, hand_geoms=["hand_geom"])
    res = tree(q, qd, {**ctx, "plane_hand_contact": contact}, keep=True)

    is_hand = np.array([name == "hand_geom" for name in robot.control_points.geom_names])
    assert 0 < is_hand.sum() < len(is_hand)
    hand_groups = [("arm", ~is_hand, "plane_mask", CollisionDamper()), ("hand", is_hand, "hand_plane_mask", CollisionDamper())]
    oracle = _planes_by_hand(robot, hand_groups)
    expected = oracle(q, qd, {**ctx, "hand_plane_mask": ctx["plane_mask"] * (1 - contact)})
    for field in ("qdd", "force", "metric"):
        torch.testing.assert_close(getattr(res, field), getattr(expected, field), rtol=1e-10, atol=1e-10)

    # the flag does act (batch rows 0, 1), and without it (or without hand_geoms) the tree is the paper's
    paper = build_rmp_vices_tree(robot)(q, qd, ctx)
    assert (res.qdd[:2] - paper.qdd[:2]).abs().max() > 1e-6
    torch.testing.assert_close(res.qdd[2], paper.qdd[2], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(tree(q, qd, ctx).qdd, paper.qdd, rtol=1e-12, atol=1e-12)
    unflagged = build_rmp_vices_tree(robot)(q, qd, {**ctx, "plane_hand_contact": contact})
    torch.testing.assert_close(unflagged.qdd, paper.qdd, rtol=1e-12, atol=1e-12)


def test_contact_planes_get_their_own_damper(robot, ref) -> None:
    """``contact_plane_collision``: the flagged planes' damper has its own options; the others keep the paper's.

    Oracles: with no option changed the two leaves partition the single plane damper's bank (same tree output);
    with a cutoff, a tree built by hand with explicit per-map masks (all points × unflagged planes, paper's damper;
    the arm's points × flagged planes, the cut-off damper).
    """
    b, planes = 3, 3
    q, qd = _jaco_state(b, 51, robot)
    ctx = {**_jaco_context(b, 2, planes, 52, ref, q), "plane_hand_contact": torch.tensor([[0, 1, 0], [1, 1, 0], [0, 0, 0]], dtype=DT)}
    one = build_rmp_vices_tree(robot, hand_geoms=["hand_geom"])(q, qd, ctx)
    split = build_rmp_vices_tree(robot, hand_geoms=["hand_geom"], contact_plane_collision={})(q, qd, ctx)
    for field in ("qdd", "force", "metric"):
        torch.testing.assert_close(getattr(split, field), getattr(one, field), rtol=1e-10, atol=1e-10)

    tree = build_rmp_vices_tree(robot, hand_geoms=["hand_geom"], contact_plane_collision={"cutoff": 0.1})
    res = tree(q, qd, ctx)
    arm = np.array([name != "hand_geom" for name in robot.control_points.geom_names])
    split_groups = [
        ("all", np.ones_like(arm), "ordinary_mask", CollisionDamper()),
        ("arm", arm, "contact_mask", CollisionDamper(cutoff=0.1)),
    ]
    oracle = _planes_by_hand(robot, split_groups)
    contact = ctx["plane_hand_contact"]
    masks = {"ordinary_mask": ctx["plane_mask"] * (1 - contact), "contact_mask": ctx["plane_mask"] * contact}
    expected = oracle(q, qd, {**ctx, **masks})
    for field in ("qdd", "force", "metric"):
        torch.testing.assert_close(getattr(res, field), getattr(expected, field), rtol=1e-10, atol=1e-10)
    assert (res.qdd[:2] - one.qdd[:2]).abs().max() > 1e-6  # the cutoff acts on the flagged planes
    torch.testing.assert_close(res.qdd[2], one.qdd[2], rtol=1e-12, atol=1e-12)  # nothing flagged in row 2
    with pytest.raises(ValueError, match="select"):
        DistanceToPlanes(select="door")


def test_hand_geoms_must_cover_control_points(robot) -> None:
    with pytest.raises(ValueError, match="hand_geoms.*'gripper'"):
        build_rmp_vices_tree(robot, hand_geoms=["hand_geom", "gripper"])
    tree = build_rmp_vices_tree(robot, hand_geoms="hand_geom")  # one name as a string
    flags = tree.node("plane_distances").task_map.contact_points
    assert flags.tolist() == [name == "hand_geom" for name in robot.control_points.geom_names]


# ---------------------------------------------------------------------------------------------
# (5) resolve
# ---------------------------------------------------------------------------------------------
def _spd(n: int, cond: float, gen: torch.Generator) -> torch.Tensor:
    qmat, _ = torch.linalg.qr(torch.randn(n, n, generator=gen, dtype=DT))
    evals = torch.logspace(0, math.log10(cond), n, dtype=DT)
    return qmat @ torch.diag(evals) @ qmat.T


def test_resolve_equals_pinv_for_spd() -> None:
    gen = torch.Generator().manual_seed(0)
    metric = torch.stack([_spd(7, c, gen) for c in (1.0, 10.0, 1e3, 1e4)])
    force = torch.randn(4, 7, generator=gen, dtype=DT)
    qdd = resolve(metric, force, eps_rel=EXACT_EPS_REL, max_accel=None)
    expected = torch.from_numpy(np.stack([np.linalg.pinv(m.numpy()) @ f.numpy() for m, f in zip(metric, force, strict=True)]))
    torch.testing.assert_close(qdd, expected, rtol=1e-10, atol=1e-12)
    # scale invariance of the relative ε: scaling M and f by 1e8 or 1e-12 gives the same q̈
    for scale in (1e8, 1e-12):
        torch.testing.assert_close(
            resolve(scale * metric, scale * force, eps_rel=EXACT_EPS_REL, max_accel=None), expected, rtol=1e-10, atol=1e-12
        )
    # and with the default ε, too
    default = resolve(metric, force, max_accel=None)
    torch.testing.assert_close(resolve(1e-12 * metric, 1e-12 * force, max_accel=None), default, rtol=1e-10, atol=0)


def test_resolve_rank_deficient_gives_min_norm_solution() -> None:
    gen = torch.Generator().manual_seed(1)
    jac = torch.randn(6, 7, generator=gen, dtype=DT)
    metric = (jac.T @ jac)[None]  # rank 6 on 7 dof, like the two attractors
    force = (jac.T @ torch.randn(6, 1, generator=gen, dtype=DT))[None, :, 0]  # in the range of M
    qdd = resolve(metric, force, max_accel=None)
    expected = torch.linalg.pinv(metric[0], hermitian=True) @ force[0]
    # only approximately: the round-off part of f outside range(M) (~1e-16 relative) is divided by
    # ε ≈ 1e-6 tr(M)/n, and the regulariser damps the range by ~1e-6 relative (without ε the
    # Cholesky solve fails or returns a null-space component ~1e16 times larger)
    assert_scaled_close(qdd[0], expected, 1e-3, "min-norm")
    null = torch.linalg.eigh(metric[0]).eigenvectors[:, 0]
    assert abs(null @ qdd[0]) < 1e-3 * expected.norm()


def test_resolve_acceleration_cap() -> None:
    gen = torch.Generator().manual_seed(2)
    metric = torch.stack([_spd(5, 10.0, gen) for _ in range(3)])
    force = torch.randn(3, 5, generator=gen, dtype=DT) * torch.tensor([1e6, 1.0, 3e3], dtype=DT)[:, None]
    free = resolve(metric, force, max_accel=None)
    capped = resolve(metric, force, max_accel=50.0)
    norms = capped.norm(dim=-1)
    assert bool((norms <= 50.0 * (1 + 1e-12)).all())
    for i in range(3):
        if free[i].norm() > 50.0:
            torch.testing.assert_close(capped[i], free[i] * (50.0 / free[i].norm()), rtol=1e-12, atol=0)
        else:
            torch.testing.assert_close(capped[i], free[i], rtol=0, atol=0)
    assert free[0].norm() > 50.0 and free[1].norm() < 50.0
    # a singular metric with force outside its range cannot produce an unbounded command
    zero = resolve(torch.zeros(1, 5, 5, dtype=DT), torch.ones(1, 5, dtype=DT))
    assert torch.isfinite(zero).all() and zero.norm() <= 1e3 * (1 + 1e-12)


def test_resolve_indefinite_metric_falls_back() -> None:
    gen = torch.Generator().manual_seed(3)
    qmat, _ = torch.linalg.qr(torch.randn(4, 4, generator=gen, dtype=DT))
    evals = torch.tensor([2.0, -1.0, 0.5, -3.0], dtype=DT)
    indefinite = qmat @ torch.diag(evals) @ qmat.T
    spd = _spd(4, 5.0, gen)
    metric = torch.stack([indefinite, spd])
    force = torch.randn(2, 4, generator=gen, dtype=DT)
    qdd = resolve(metric, force, eps_rel=EXACT_EPS_REL, max_accel=None)
    assert torch.isfinite(qdd).all()
    # the documented fallback: eigen pseudo-inverse over the eigenvalues above ε (here the positive ones)
    keep = evals > 0
    inv = torch.where(keep, 1.0 / evals, torch.zeros_like(evals))
    torch.testing.assert_close(qdd[0], qmat @ (inv * (qmat.T @ force[0])), rtol=1e-10, atol=1e-12)
    # the SPD sample in the same batch still gets the Cholesky solve
    torch.testing.assert_close(qdd[1], torch.linalg.solve(spd, force[1]), rtol=1e-10, atol=1e-12)


def test_resolve_indefinite_negative_trace_drops_negative_eigenvalues() -> None:
    """With tr(M) < 0 the relative ε is negative; the fallback must still not invert negative eigenvalues.

    M = diag(−1e4, 1, −1e-12), f = (0, 1, 1): the pseudo-inverse over the positive eigenvalues gives
    q̈ = (0, 1, 0).
    """
    metric = torch.diag(torch.tensor([-1e4, 1.0, -1e-12], dtype=DT))[None]
    force = torch.tensor([[0.0, 1.0, 1.0]], dtype=DT)
    qdd = resolve(metric, force)
    assert torch.isfinite(qdd).all()
    torch.testing.assert_close(qdd, torch.tensor([[0.0, 1.0, 0.0]], dtype=DT), rtol=0, atol=1e-9)


def test_collision_damper_on_differentiable_point_map() -> None:
    """DistanceToSpheres under a 3-D DifferentiableMap point (K = 1) equals the same distance written
    as a scalar DifferentiableMap (two independent paths through the tree)."""
    from rmp_torch import DistanceToSpheres

    c = torch.tensor([0.4, -0.2, 0.1], dtype=DT)

    def point(q: torch.Tensor) -> torch.Tensor:
        return torch.stack([q[0] + 0.3 * torch.sin(q[1]), q[1] * q[0], torch.cos(q[0])])

    t1 = RMPTree(2)
    t1.add_map("p", DifferentiableMap(point, 3)).add_map("d", DistanceToSpheres()).add_leaf("damp", CollisionDamper(eta=2.0))
    t1.add_leaf("reg", StateLeaf(2, True, False, torch.Generator().manual_seed(0)))
    t2 = RMPTree(2)
    t2.add_map("d", DifferentiableMap(lambda q: ((point(q) - c).norm() - 0.25 - 0.0)[None], 1)).add_leaf("damp", CollisionDamper(eta=2.0))
    t2.add_leaf("reg", StateLeaf(2, True, False, torch.Generator().manual_seed(0)))
    gen = torch.Generator().manual_seed(9)
    q, qd = torch.randn(4, 2, generator=gen, dtype=DT), torch.randn(4, 2, generator=gen, dtype=DT)
    ctx = {"sphere_centers": c.expand(4, 1, 3), "sphere_radii": torch.full((4, 1), 0.25, dtype=DT)}
    r1, r2 = t1(q, qd, ctx, keep=True), t2(q, qd, keep=True)
    assert r1.leaf_terms["damp"][1].abs().max() > 1e-2
    for field in ("qdd", "force", "metric"):
        assert_scaled_close(getattr(r1, field), getattr(r2, field), 1e-10, field)
