"""VICES action scaling, goals, VICES torques and RMP-VICES torques (rmp_torch.controllers).

Oracles are float64: MuJoCo's mass matrix, bias and site Jacobians, an independent Rodrigues
formula, and the task-space identities derived in the module docstring of rmp_torch.controllers.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from rmp_torch import build_rmp_vices_tree
from rmp_torch.controllers import (
    VICESCommand,
    clip_torques,
    ee_kinematics,
    goal_from_command,
    psd_pinv,
    rmp_vices_torques,
    scale_vices_action,
    uncoupled_hand_correction,
    vices_from_state,
    vices_terms,
    vices_torques,
)
from rmp_torch.robots import jaco2
from rmp_torch.scenes import random_context, random_rotation

#: a float64 regulariser at rounding level: the tree's resolve is M⁺f itself (the default ε is float32's, for every dtype)
EXACT_EPS_REL = 8 * torch.finfo(torch.float64).eps

DT = torch.float64
ROBOT = jaco2()
N = ROBOT.dof


def mujoco_state(q: torch.Tensor, qd: torch.Tensor) -> dict[str, np.ndarray]:
    """MuJoCo's ``M``, ``qfrc_bias`` and EE site pose / Jacobians at one state (robot alone)."""
    model = ROBOT.model
    data = mujoco.MjData(model)
    data.qpos[:N] = q.numpy()
    data.qvel[:N] = qd.numpy()
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    site = model.site(ROBOT.ee_site).id
    mujoco.mj_jacSite(model, data, jp, jr, site)
    return {
        "mass": mass[:N, :N],
        "bias": data.qfrc_bias[:N].copy(),
        "jp": jp[:, :N],
        "jr": jr[:, :N],
        "pos": data.site_xpos[site].copy(),
        "rot": data.site_xmat[site].reshape(3, 3).copy(),
    }


def batch_state(batch: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Random states and contexts with MuJoCo dynamics and our EE kinematics (checked against MuJoCo)."""
    q, qd, ctx = random_context(ROBOT, batch, torch.Generator().manual_seed(seed), DT, n_spheres=1, n_planes=1)
    ee = ee_kinematics(ROBOT, q, qd, ctx["base_position"], ctx["base_rotation"])
    mj = [mujoco_state(q[i], qd[i]) for i in range(batch)]
    dyn = {k: torch.as_tensor(np.stack([m[k] for m in mj])) for k in mj[0]}
    # our kinematics agree with MuJoCo's site (the base sits at the MJCF pose, identity)
    torch.testing.assert_close(ee["ee_position"], dyn["pos"], rtol=0, atol=1e-10)
    torch.testing.assert_close(ee["ee_rotation"], dyn["rot"], rtol=0, atol=1e-10)
    torch.testing.assert_close(ee["jac_pos"], dyn["jp"], rtol=0, atol=1e-10)
    torch.testing.assert_close(ee["jac_rot"], dyn["jr"], rtol=0, atol=1e-10)
    return q, qd, ctx, {**ee, "mass_matrix": dyn["mass"], "bias": dyn["bias"]}


def vices_args(q, qd, ctx, ee, posture):
    return dict(
        q=q,
        qd=qd,
        mass_matrix=ee["mass_matrix"],
        bias=ee["bias"],
        jac_pos=ee["jac_pos"],
        jac_rot=ee["jac_rot"],
        ee_position=ee["ee_position"],
        ee_rotation=ee["ee_rotation"],
        ee_velocity=ee["ee_velocity"],
        ee_angular_velocity=ee["ee_angular_velocity"],
        goal_position=ctx["goal_position"],
        goal_rotation=ctx["goal_rotation"],
        stiffness_position=ctx["stiffness_position"],
        stiffness_rotation=ctx["stiffness_rotation"],
        posture=posture,
    )


def close(actual: torch.Tensor, expected: torch.Tensor, tol: float, what: str) -> None:
    scale = max(1.0, float(expected.abs().max()))
    err = float((actual - expected).abs().max())
    assert err <= tol * scale, f"{what}: max error {err:.3e} > {tol:.1e} × scale {scale:.3g}"


# ---------------------------------------------------------------------------------------------
# action scaling
# ---------------------------------------------------------------------------------------------
def test_action_scaling_endpoints_and_clipping() -> None:
    ones = torch.ones(12, dtype=DT)
    lo, hi, mid = scale_vices_action(-ones), scale_vices_action(ones), scale_vices_action(0 * ones)
    for cmd, dp, dr, k in ((lo, -0.05, -0.2, 10.0), (hi, 0.05, 0.2, 300.0), (mid, 0.0, 0.0, 155.0)):
        assert isinstance(cmd, VICESCommand)
        torch.testing.assert_close(cmd.delta_position, torch.full((3,), dp, dtype=DT), rtol=0, atol=1e-15)
        torch.testing.assert_close(cmd.delta_rotation, torch.full((3,), dr, dtype=DT), rtol=0, atol=1e-15)
        torch.testing.assert_close(cmd.stiffness_position, torch.full((3,), k, dtype=DT), rtol=0, atol=1e-12)
        torch.testing.assert_close(cmd.stiffness_rotation, torch.full((3,), k, dtype=DT), rtol=0, atol=1e-12)
    # linear map, per-dimension, batched
    a = torch.linspace(-1, 1, 12, dtype=DT).expand(2, 3, 12)
    cmd = scale_vices_action(a)
    assert cmd.delta_position.shape == (2, 3, 3) and cmd.stiffness_rotation.shape == (2, 3, 3)
    torch.testing.assert_close(cmd.delta_rotation, 0.2 * a[..., 3:6])
    torch.testing.assert_close(cmd.stiffness_position, 10 + (a[..., 6:9] + 1) / 2 * 290)
    # out of range saturates at the bounds
    wild = torch.tensor([5.0, -3.0, 1.5, 0.5, -7.0, 2.0, 9.0, -9.0, 0.0, 1.01, -1.01, 0.25], dtype=DT)
    clipped = scale_vices_action(wild)
    same = scale_vices_action(wild.clamp(-1, 1))
    for x, y in zip(clipped, same):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    torch.testing.assert_close(clipped.delta_position, torch.tensor([0.05, -0.05, 0.05], dtype=DT))
    torch.testing.assert_close(clipped.stiffness_position, torch.tensor([300.0, 10.0, 155.0], dtype=DT))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_action_nonfinite_raises(bad: float) -> None:
    action = torch.zeros(4, 12, dtype=DT)
    action[2, 7] = bad
    with pytest.raises(ValueError, match="'action'"):
        scale_vices_action(action)


def test_action_wrong_size_raises() -> None:
    with pytest.raises(ValueError, match="'action'"):
        scale_vices_action(torch.zeros(3, 11))


# ---------------------------------------------------------------------------------------------
# goal from command
# ---------------------------------------------------------------------------------------------
def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(rotvec))
    if theta == 0.0:
        return np.eye(3)
    k = rotvec / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * kx @ kx


def test_goal_from_command_matches_rodrigues() -> None:
    gen = torch.Generator().manual_seed(3)
    b = 16
    rot = random_rotation(b, gen, DT)
    pos = torch.randn(b, 3, generator=gen, dtype=DT)
    action = 2 * torch.rand(b, 12, generator=gen, dtype=DT) - 1
    action[0, 3:6] = 0.0  # zero rotation: R_g = R
    action[1, 3:6] = 1e-7  # tiny rotation (series branch)
    cmd = scale_vices_action(action)
    goal_pos, goal_rot = goal_from_command(pos, rot, cmd)
    torch.testing.assert_close(goal_pos, pos + 0.05 * action[:, :3], rtol=0, atol=1e-15)
    eye = torch.eye(3, dtype=DT)
    for i in range(b):
        expected = rodrigues(cmd.delta_rotation[i].numpy()) @ rot[i].numpy()
        np.testing.assert_allclose(goal_rot[i].numpy(), expected, rtol=0, atol=1e-12)
        # world-frame (left) multiplication, not body frame
        if i > 1:
            assert np.abs(goal_rot[i].numpy() - rot[i].numpy() @ rodrigues(cmd.delta_rotation[i].numpy())).max() > 1e-4
    torch.testing.assert_close(goal_rot @ goal_rot.transpose(-1, -2), eye.expand(b, 3, 3), rtol=0, atol=1e-12)
    torch.testing.assert_close(torch.linalg.det(goal_rot), torch.ones(b, dtype=DT), rtol=0, atol=1e-12)
    torch.testing.assert_close(goal_rot[0], rot[0], rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# pseudo-inverse and clipping helpers
# ---------------------------------------------------------------------------------------------
def test_psd_pinv_drops_small_eigenvalues() -> None:
    v = random_rotation(1, torch.Generator().manual_seed(0), DT)[0]
    a = v @ torch.diag(torch.tensor([1.0, 1e-5, 2.0], dtype=DT)) @ v.T
    expected = v @ torch.diag(torch.tensor([1.0, 0.0, 0.5], dtype=DT)) @ v.T
    torch.testing.assert_close(psd_pinv(a), expected, rtol=0, atol=1e-12)
    full = v @ torch.diag(torch.tensor([1.0, 3e-4, 2.0], dtype=DT)) @ v.T  # just above the cut-off: kept
    torch.testing.assert_close(psd_pinv(full) @ full, torch.eye(3, dtype=DT), rtol=0, atol=1e-9)


def test_clip_torques_fraction() -> None:
    tau = torch.tensor([[1.0, -5.0, 3.0, 0.0], [0.5, 0.5, 0.5, 0.5]], dtype=DT)
    clipped, frac = clip_torques(tau, torch.tensor([2.0, 2.0, 2.0, 2.0], dtype=DT))
    torch.testing.assert_close(clipped, torch.tensor([[1.0, -2.0, 2.0, 0.0], [0.5, 0.5, 0.5, 0.5]], dtype=DT))
    torch.testing.assert_close(frac, torch.tensor([0.5, 0.0], dtype=DT))
    same, none = clip_torques(tau, None)
    assert same is tau and bool((none == 0).all())


# ---------------------------------------------------------------------------------------------
# VICES vs attractor-only RMP-VICES in task space (docs/maths.md §4 end)
# ---------------------------------------------------------------------------------------------
def test_vices_and_rmp_task_space_identities() -> None:
    b = 12
    q, qd, ctx, ee = batch_state(b, seed=5)
    posture = q + 0.3 * torch.randn(b, N, generator=torch.Generator().manual_seed(6), dtype=DT)
    jac = torch.cat([ee["jac_pos"], ee["jac_rot"]], dim=-2)
    jdqd = torch.cat([ee["jdot_qdot_pos"], ee["jdot_qdot_rot"]], dim=-1)
    mass, bias = ee["mass_matrix"], ee["bias"]
    minv_jt = torch.linalg.solve(mass, jac.transpose(-1, -2))
    a_full = jac @ minv_jt
    # full-rank, well-conditioned states: J and every block of J M⁻¹ Jᵀ far above the 2.5e-4 cut-off
    ok = (torch.linalg.svdvals(jac).min(-1).values > 0.05) & (torch.linalg.eigvalsh(a_full).min(-1).values > 1e-2)
    assert int(ok.sum()) >= 6, "too few well-conditioned random states"

    # the attractor accelerations, computed here from the raw quantities
    kp, kr = ctx["stiffness_position"], ctx["stiffness_rotation"]
    rot, goal_rot = ee["ee_rotation"], ctx["goal_rotation"]
    e_r = 0.5 * sum(torch.linalg.cross(rot[..., :, i], goal_rot[..., :, i], dim=-1) for i in range(3))
    a_pos = kp * (ctx["goal_position"] - ee["ee_position"]) - 2 * kp.sqrt() * ee["ee_velocity"]
    a_ori = kr * e_r - 2 * kr.sqrt() * ee["ee_angular_velocity"]
    a = torch.cat([a_pos, a_ori], dim=-1)

    args = vices_args(q, qd, ctx, ee, posture)
    terms = vices_terms(**args)
    coupled = vices_terms(**args, uncouple_pos_ori=False)
    huge = torch.full((N,), 1e12, dtype=DT)
    tau, frac = vices_torques(**args, torque_limits=huge)
    assert bool((frac == 0).all())
    torch.testing.assert_close(tau, terms.torque, rtol=0, atol=0)
    torch.testing.assert_close(terms.wrench, a, rtol=0, atol=1e-10)

    qdd_v = torch.linalg.solve(mass, (tau - bias)[..., None])[..., 0]
    qdd_c = torch.linalg.solve(mass, (coupled.torque - bias)[..., None])[..., 0]

    tree = build_rmp_vices_tree(ROBOT, spheres=False, planes=False, joint_limits=False)
    tree.eps_rel = EXACT_EPS_REL
    tree_ctx = {
        k: ctx[k] for k in ("goal_position", "goal_rotation", "stiffness_position", "stiffness_rotation", "base_position", "base_rotation")
    }
    tau_r, frac_r, qdd_r = rmp_vices_torques(tree, q, qd, mass, bias, tree_ctx, huge)
    assert bool((frac_r == 0).all())
    torch.testing.assert_close(tau_r, (mass @ qdd_r[..., None])[..., 0] + bias, rtol=0, atol=1e-10)

    coupling_seen = 0.0
    for i in torch.nonzero(ok)[:, 0].tolist():
        assert float(qdd_r[i].norm()) < 1e3, "RMP acceleration cap reached"
        # null-space torque is dynamically consistent: no task-space acceleration
        close(jac[i] @ torch.linalg.solve(mass[i], terms.null[i]), torch.zeros(6, dtype=DT), 1e-8, "J M⁻¹ τ_null")
        close(jac[i] @ torch.linalg.solve(mass[i], coupled.null[i]), torch.zeros(6, dtype=DT), 1e-8, "J M⁻¹ τ_null (coupled)")
        # robosuite default (uncoupled Λ_pos, Λ_ori): J q̈ = A Λ_d w = [F + A_pω Λ_ori Mr; Mr + A_ωp Λ_pos F]
        ai = a_full[i]
        lam_p, lam_o = torch.linalg.inv(ai[:3, :3]), torch.linalg.inv(ai[3:, 3:])
        expected = torch.cat([a_pos[i] + ai[:3, 3:] @ lam_o @ a_ori[i], a_ori[i] + ai[3:, :3] @ lam_p @ a_pos[i]])
        close(jac[i] @ qdd_v[i], expected, 1e-8, "VICES J q̈ (uncoupled)")
        coupling_seen = max(coupling_seen, float((expected - a[i]).abs().max()))
        # one 6×6 Λ: J q̈ = [F; Mr] exactly; ẍ = [F; Mr] + J̇q̇ (no curvature compensation)
        close(jac[i] @ qdd_c[i], a[i], 1e-8, "VICES J q̈ (coupled)")
        # attractor-only RMP-VICES: J q̈ + J̇q̇ = a
        close(jac[i] @ qdd_r[i] + jdqd[i], a[i], 1e-8, "RMP J q̈ + J̇q̇")
        # hence the two differ in task space by exactly the curvature term
        close(jac[i] @ (qdd_c[i] - qdd_r[i]), jdqd[i], 1e-8, "VICES − RMP task acceleration")
    # the identities are not vacuous: the coupling terms and J̇q̇ are far from zero
    assert coupling_seen > 1e-2
    assert float(jdqd[ok].abs().max()) > 1e-2
    assert float(a[ok].abs().max()) > 1.0


def test_uncoupled_hand_correction_is_vices_uncoupling() -> None:
    """For any ``q̈`` with ``J q̈ = [F; Mr]``, ``Jᵀ (Λ_d − Λ) J q̈`` is VICES's uncoupled task torque minus its coupled one
    (the oracle: :func:`vices_terms` with both laws); a null-space share of ``q̈`` (``J z = 0``) changes nothing, and
    where ``J M⁻¹ Jᵀ`` has no coupling blocks the correction vanishes."""
    b = 6
    q, qd, ctx, ee = batch_state(b, seed=15)
    args = vices_args(q, qd, ctx, ee, torch.zeros(N, dtype=DT))
    uncoupled, coupled = vices_terms(**args), vices_terms(**args, uncouple_pos_ori=False)
    jac = torch.cat([ee["jac_pos"], ee["jac_rot"]], dim=-2)
    qdd = (torch.linalg.pinv(jac) @ uncoupled.wrench[..., None])[..., 0]
    null_basis = torch.linalg.svd(jac).Vh[..., 6:, :].transpose(-1, -2)  # [b, 7, 1], J z = 0
    qdd = qdd + 5.0 * null_basis[..., 0]
    correction = uncoupled_hand_correction(ee["mass_matrix"], qdd, ee["jac_pos"], ee["jac_rot"])
    expected = uncoupled.task - coupled.task
    torch.testing.assert_close(correction, expected, rtol=1e-8, atol=1e-8)
    assert float(expected.abs().max()) > 1.0  # the coupling is not negligible at these states

    # no coupling: M = I and the position rows orthogonal to the rotation rows (J Jᵀ block-diagonal)
    basis = torch.linalg.qr(torch.randn(N, N, dtype=DT, generator=torch.Generator().manual_seed(16))).Q
    jp, jr = 2.0 * basis[:3], 0.5 * basis[3:6]
    zero = uncoupled_hand_correction(torch.eye(N, dtype=DT), torch.randn(N, dtype=DT), jp, jr)
    torch.testing.assert_close(zero, torch.zeros(N, dtype=DT), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="'jac_rot'"):
        uncoupled_hand_correction(ee["mass_matrix"], qdd, ee["jac_pos"], ee["jac_rot"][:, :2])
    with pytest.raises(ValueError, match="'qdd'"):
        uncoupled_hand_correction(ee["mass_matrix"], torch.full_like(qdd, math.nan), ee["jac_pos"], ee["jac_rot"])


def test_vices_from_state_matches_explicit_call() -> None:
    q, qd, ctx, ee = batch_state(3, seed=8)
    posture = torch.zeros(N, dtype=DT)
    state = {k: ctx[k] for k in ("base_position", "base_rotation")}
    state.update(q=q, qd=qd, mass_matrix=ee["mass_matrix"], bias=ee["bias"])
    goal = {k: ctx[k] for k in ("goal_position", "goal_rotation", "stiffness_position", "stiffness_rotation")}
    tau, frac = vices_from_state(ROBOT, state, **goal, posture=posture)
    limits = torch.as_tensor(ROBOT.torque_limits)
    expected, frac_e = vices_torques(**vices_args(q, qd, ctx, ee, posture), torque_limits=limits)
    torch.testing.assert_close(tau, expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(frac, frac_e)
    with pytest.raises(KeyError, match="bias"):
        vices_from_state(ROBOT, {k: v for k, v in state.items() if k != "bias"}, **goal, posture=posture)


# ---------------------------------------------------------------------------------------------
# gradients and clipping
# ---------------------------------------------------------------------------------------------
def test_vices_gradcheck() -> None:
    q, qd, ctx, ee = batch_state(2, seed=9)
    args = vices_args(q, qd, ctx, ee, torch.zeros(N, dtype=DT))

    def fn(goal, kp, kr, mass):
        kw = {**args, "goal_position": goal, "stiffness_position": kp, "stiffness_rotation": kr, "mass_matrix": mass}
        return vices_torques(**kw, torque_limits=None)[0]

    inputs = tuple(
        args[k].clone().requires_grad_(True) for k in ("goal_position", "stiffness_position", "stiffness_rotation", "mass_matrix")
    )
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5, rtol=1e-5)


def test_vices_clipping() -> None:
    b = 4
    q, qd, ctx, ee = batch_state(b, seed=10)
    args = vices_args(q, qd, ctx, ee, q.clone())
    args["goal_position"] = args["ee_position"] + 0.3
    args["stiffness_position"] = torch.full((b, 3), 1e6, dtype=DT)
    limits = torch.as_tensor(ROBOT.torque_limits)
    tau, frac = vices_torques(**args, torque_limits=limits)
    raw = vices_terms(**args).torque
    assert bool((frac > 0).all())
    assert bool((tau.abs() <= limits + 1e-12).all())
    torch.testing.assert_close(frac, (raw.abs() > limits).to(DT).mean(-1), rtol=0, atol=0)
    torch.testing.assert_close(tau, torch.maximum(torch.minimum(raw, limits), -limits), rtol=0, atol=0)
    # within-limit joints are untouched
    inside = raw.abs() <= limits
    torch.testing.assert_close(tau[inside], raw[inside], rtol=0, atol=0)
    # the RMP path clips the same way
    tree = build_rmp_vices_tree(ROBOT, spheres=False, planes=False, joint_limits=False)
    tree_ctx = {k: ctx[k] for k in ("goal_rotation", "stiffness_rotation", "base_position", "base_rotation")}
    tree_ctx.update(goal_position=args["goal_position"], stiffness_position=args["stiffness_position"])
    tau_r, frac_r, _ = rmp_vices_torques(tree, q, qd, ee["mass_matrix"], ee["bias"], tree_ctx, limits)
    assert bool((frac_r > 0).any()) and bool((tau_r.abs() <= limits + 1e-12).all())


def test_vices_rejects_bad_inputs() -> None:
    q, qd, ctx, ee = batch_state(2, seed=12)
    args = vices_args(q, qd, ctx, ee, torch.zeros(N, dtype=DT))
    bad = {**args, "goal_position": args["goal_position"].clone()}
    bad["goal_position"][1, 0] = math.nan
    with pytest.raises(ValueError, match="'goal_position'"):
        vices_torques(**bad, torque_limits=None)
    with pytest.raises(ValueError, match="'jac_rot'"):
        vices_torques(**{**args, "jac_rot": args["jac_rot"][:, :2]}, torque_limits=None)
    with pytest.raises(ValueError, match="'mass_matrix'"):
        vices_torques(**{**args, "mass_matrix": -args["mass_matrix"]}, torque_limits=None)
