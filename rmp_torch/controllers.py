"""Torque controllers on top of the agent's VICES-style action (docs/maths.md §5–6).

* :func:`scale_vices_action` — the 12-dim action in ``[−1, 1]`` → :class:`VICESCommand`;
* :func:`goal_from_command` — the goal pose held for one agent step: ``x_g = x + Δp``,
  ``R_g = Exp(Δr) R`` (world frame, left multiplication); :func:`goal_command` chains both;
* :func:`vices_torques` — VICES / robosuite operational-space impedance control with a
  null-space posture term, clipped to the actuator limits (:func:`vices_terms` gives the parts);
* :func:`vices_from_state` — the same from an env's ``("robot", …)`` state, kinematics computed
  with :mod:`rmp_torch.kinematics`;
* :func:`rmp_vices_torques` — an RMP tree's ``q̈`` turned into torques ``τ = M q̈ + b``
  (:func:`inverse_dynamics_torque`); :func:`uncoupled_hand_correction` the term that executes the hand's share of
  that ``q̈`` with the uncoupled law instead (``RMPVICESController(uncouple_pos_ori=True)``).

What VICES does in task space (the identity ``tests/test_controllers.py`` checks).  With
``A = J M⁻¹ Jᵀ`` (6×6, ``J = [J_p; J_ω]``), the wrench ``w = [F; Mr]`` and ``Λ_d = blockdiag(Λ_pos,
Λ_ori)``, ``Λ_pos = A_pp⁺``, ``Λ_ori = A_ωω⁺``, the torque ``τ = Jᵀ Λ_d w + τ_null + b`` gives
``q̈ = M⁻¹(τ − b)`` and, since ``J M⁻¹ Nᵀ = (I − A Λ) J M⁻¹ = 0`` when ``Λ = A⁻¹`` exactly,

    J q̈ = A Λ_d w = [F + A_pω Λ_ori Mr;  Mr + A_ωp Λ_pos F],    ẍ = J q̈ + J̇q̇.

So robosuite's default (``uncouple_pos_ori=True``) reproduces ``F`` and ``Mr`` only up to the
position–orientation coupling blocks of ``A``, and neither form compensates ``J̇q̇``.  With
``uncouple_pos_ori=False`` (one 6×6 ``Λ = A⁺``, robosuite's other option) ``J q̈ = w`` exactly.
The attractor-only RMP-VICES tree instead gives ``J q̈ + J̇q̇ = w`` (docs/maths.md §4): the two agree in
``J q̈`` up to ``−J̇q̇`` and the coupling terms, and differ in the null space.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch
from torch import Tensor

from rmp_torch.checks import check_tensor, require_key
from rmp_torch.kinematics import SerialKinematics, link_orientation, points_on_links
from rmp_torch.leaves import critical_damping, orientation_error
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.tree import RMPTree
from rmp_torch.vec import axis_angle_to_matrix

#: VICES stiffness range, 1/s² (Martín-Martín et al. 2019; docs/modelling.md, VICES).
STIFFNESS_RANGE = (10.0, 300.0)
#: Action bounds per agent step (VICES; docs/modelling.md, VICES): Δp ±0.05 m, Δr ±0.2 rad.
POSITION_SCALE = 0.05
ROTATION_SCALE = 0.2
#: Eigenvalues (= singular values, the matrices are PSD) of ``J M⁻¹ Jᵀ`` below this are dropped
#: in the pseudo-inverses (VICES code, docs/modelling.md, VICES).  Absolute, in the units of ``J M⁻¹ Jᵀ``.
SINGULAR_CUTOFF = 2.5e-4
#: Null-space posture gain ``k_n`` (1/s²); damping ``2√k_n`` (robosuite, VICES).
NULL_STIFFNESS = 10.0


class VICESCommand(NamedTuple):
    """One agent step's command (batch ``[*B]``).

    Attributes:
        delta_position: ``[*B, 3]`` m, in ``[−0.05, 0.05]``.
        delta_rotation: ``[*B, 3]`` axis-angle, rad, in ``[−0.2, 0.2]`` per component (world frame).
        stiffness_position: ``[*B, 3]`` diagonal ``K_p``, 1/s², in ``[10, 300]``.
        stiffness_rotation: ``[*B, 3]`` diagonal ``K_p^ori``, 1/s², in ``[10, 300]``.
    """

    delta_position: Tensor
    delta_rotation: Tensor
    stiffness_position: Tensor
    stiffness_rotation: Tensor


class VICESTerms(NamedTuple):
    """The parts of the VICES torque before clipping (batch ``[*B]``).

    ``torque = task + null + bias``; ``wrench = [F; Mr]`` ``[*B, 6]``; ``lambda_pos``,
    ``lambda_ori`` ``[*B, 3, 3]``, ``lambda_full`` ``[*B, 6, 6]``; ``nullspace`` ``N [*B, 7, 7]``.
    """

    torque: Tensor
    task: Tensor
    null: Tensor
    bias: Tensor
    wrench: Tensor
    lambda_pos: Tensor
    lambda_ori: Tensor
    lambda_full: Tensor
    nullspace: Tensor


# ---------------------------------------------------------------------------------------------
# action → command → goal
# ---------------------------------------------------------------------------------------------
def scale_vices_action(
    action: Tensor,
    position_scale: float = POSITION_SCALE,
    rotation_scale: float = ROTATION_SCALE,
    stiffness_range: tuple[float, float] = STIFFNESS_RANGE,
) -> VICESCommand:
    """Map the agent's ``action [*B, 12] = [Δp (3), Δr (3), k_p^pos (3), k_p^ori (3)]`` from ``[−1, 1]``.

    Entries are first clipped to ``[−1, 1]`` (so out-of-range actions saturate; their gradient is 0).
    ``Δp = 0.05 a``, ``Δr = 0.2 a`` and the stiffnesses use a **linear** map
    ``k = lo + (a + 1)/2 · (hi − lo)`` onto ``[lo, hi] = [10, 300]`` (a = 0 → 155; VICES' default
    150 is not the midpoint).  Linear, as in the VICES code, rather than logarithmic.

    Raises ``ValueError`` naming ``'action'`` for a wrong trailing size or NaN/inf entries.
    """
    check_tensor("action", action, (12,))
    a = torch.clamp(action, -1.0, 1.0)
    lo, hi = stiffness_range
    stiffness = lo + 0.5 * (a[..., 6:] + 1.0) * (hi - lo)
    return VICESCommand(
        delta_position=position_scale * a[..., 0:3],
        delta_rotation=rotation_scale * a[..., 3:6],
        stiffness_position=stiffness[..., 0:3],
        stiffness_rotation=stiffness[..., 3:6],
    )


def goal_from_command(ee_position: Tensor, ee_rotation: Tensor, command: VICESCommand) -> tuple[Tensor, Tensor]:
    """Goal pose for one agent step: ``x_g = x + Δp``, ``R_g = Exp(Δr) R`` (Δr in the world frame).

    Args:
        ee_position: ``[*B, 3]`` m. ee_rotation: ``[*B, 3, 3]`` (columns = EE axes in world).
        command: from :func:`scale_vices_action`.

    Returns:
        ``goal_position [*B, 3]``, ``goal_rotation [*B, 3, 3]``.
    """
    check_tensor("ee_position", ee_position, (3,))
    check_tensor("ee_rotation", ee_rotation, (3, 3), ee_position.shape[:-1])
    goal_position = ee_position + command.delta_position
    goal_rotation = axis_angle_to_matrix(command.delta_rotation.to(ee_rotation)) @ ee_rotation
    return goal_position, goal_rotation


def goal_command(
    action: Tensor,
    ee_position: Tensor,
    ee_rotation: Tensor,
    position_scale: float = POSITION_SCALE,
    rotation_scale: float = ROTATION_SCALE,
    stiffness_range: tuple[float, float] = STIFFNESS_RANGE,
) -> dict[str, Tensor]:
    """The command one VICES action holds for an agent step (:func:`scale_vices_action`, then :func:`goal_from_command`).

    Returns the attractors' context entries ``goal_position [*B, 3]``, ``goal_rotation [*B, 3, 3]``,
    ``stiffness_position [*B, 3]`` and ``stiffness_rotation [*B, 3]`` (1/s²), in ``ee_position``'s dtype.
    """
    cmd = scale_vices_action(action.to(ee_position.dtype), position_scale, rotation_scale, stiffness_range)
    goal_position, goal_rotation = goal_from_command(ee_position, ee_rotation, cmd)
    return {
        "goal_position": goal_position,
        "goal_rotation": goal_rotation,
        "stiffness_position": cmd.stiffness_position,
        "stiffness_rotation": cmd.stiffness_rotation,
    }


# ---------------------------------------------------------------------------------------------
# VICES (operational-space impedance control)
# ---------------------------------------------------------------------------------------------
def psd_pinv(matrix: Tensor, cutoff: float = SINGULAR_CUTOFF) -> Tensor:
    """Pseudo-inverse of a symmetric PSD ``[..., m, m]`` matrix: eigenvalues ``≤ cutoff`` are dropped.

    ``torch.linalg.eigh`` of the symmetrised matrix (differentiable; the gradient is undefined only
    where two eigenvalues coincide).  For a PSD matrix eigenvalues are its singular values, so this
    is ``numpy.linalg.pinv`` with an absolute singular-value cut-off.
    """
    evals, evecs = torch.linalg.eigh(0.5 * (matrix + matrix.transpose(-1, -2)))
    keep = evals > cutoff
    inv = torch.where(keep, 1.0 / torch.where(keep, evals, torch.ones_like(evals)), torch.zeros_like(evals))
    return (evecs * inv[..., None, :]) @ evecs.transpose(-1, -2)


def clip_torques(torque: Tensor, torque_limits: Tensor | None) -> tuple[Tensor, Tensor]:
    """Clip ``τ [*B, n]`` to ``±torque_limits`` (``[n]`` or ``[*B, n]``, N·m; ``None``: no clipping).

    Returns the clipped torque and ``clipped_fraction [*B]``: the fraction of the ``n`` joints whose
    torque was outside its limit.
    """
    if torque_limits is None:
        return torque, torch.zeros(torque.shape[:-1], dtype=torque.dtype, device=torque.device)
    limits = torch.as_tensor(torque_limits, dtype=torque.dtype, device=torque.device)
    if bool((limits < 0).any()) or bool(torch.isnan(limits).any()):
        raise ValueError("'torque_limits' must be non-negative")
    limits = limits.expand_as(torque)
    clipped = torch.maximum(torch.minimum(torque, limits), -limits)
    fraction = (torque.abs() > limits).to(torque.dtype).mean(-1)
    return clipped, fraction


def _mass_solve(mass_matrix: Tensor, rhs: Tensor) -> Tensor:
    """``M⁻¹ rhs`` by Cholesky; ``ValueError`` naming ``mass_matrix`` if it is not positive definite."""
    chol, info = torch.linalg.cholesky_ex(0.5 * (mass_matrix + mass_matrix.transpose(-1, -2)))
    if bool((info != 0).any()):
        raise ValueError("'mass_matrix' must be symmetric positive definite (Cholesky failed)")
    return torch.cholesky_solve(rhs, chol)


def _task_inertias(mass_matrix: Tensor, jac: Tensor, cutoff: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(M⁻¹ Jᵀ [*B, n, 6], Λ = A⁺ [*B, 6, 6], Λ_pos = A_pp⁺, Λ_ori = A_ωω⁺ [*B, 3, 3])`` with ``A = J M⁻¹ Jᵀ`` for
    ``jac = [J_p; J_ω] [*B, 6, n]`` (pseudo-inverses by :func:`psd_pinv` with ``cutoff``)."""
    minv_jt = _mass_solve(mass_matrix, jac.transpose(-1, -2))
    a_full = jac @ minv_jt
    return minv_jt, psd_pinv(a_full, cutoff), psd_pinv(a_full[..., :3, :3], cutoff), psd_pinv(a_full[..., 3:, 3:], cutoff)


def _split_inertia_times(lambda_pos: Tensor, lambda_ori: Tensor, vector: Tensor) -> Tensor:
    """``blockdiag(Λ_pos, Λ_ori) v`` ``[*B, 6]`` for ``v [*B, 6]`` (position rows first), without forming the 6×6."""
    return torch.cat([(lambda_pos @ vector[..., :3, None])[..., 0], (lambda_ori @ vector[..., 3:, None])[..., 0]], dim=-1)


def vices_terms(
    q: Tensor,
    qd: Tensor,
    mass_matrix: Tensor,
    bias: Tensor,
    jac_pos: Tensor,
    jac_rot: Tensor,
    ee_position: Tensor,
    ee_rotation: Tensor,
    ee_velocity: Tensor,
    ee_angular_velocity: Tensor,
    goal_position: Tensor,
    goal_rotation: Tensor,
    stiffness_position: Tensor,
    stiffness_rotation: Tensor,
    posture: Tensor,
    null_stiffness: float = NULL_STIFFNESS,
    damping_ratio: float = 1.0,
    cutoff: float = SINGULAR_CUTOFF,
    uncouple_pos_ori: bool = True,
) -> VICESTerms:
    """The unclipped VICES torque and its parts (docs/maths.md §5; arguments as :func:`vices_torques`)."""
    n = q.shape[-1]
    batch = tuple(q.shape[:-1])
    check_tensor("q", q, (n,))
    for name, value, trailing in (
        ("qd", qd, (n,)),
        ("mass_matrix", mass_matrix, (n, n)),
        ("bias", bias, (n,)),
        ("jac_pos", jac_pos, (3, n)),
        ("jac_rot", jac_rot, (3, n)),
        ("ee_position", ee_position, (3,)),
        ("ee_rotation", ee_rotation, (3, 3)),
        ("ee_velocity", ee_velocity, (3,)),
        ("ee_angular_velocity", ee_angular_velocity, (3,)),
        ("goal_position", goal_position, (3,)),
        ("goal_rotation", goal_rotation, (3, 3)),
        ("stiffness_position", stiffness_position, (3,)),
        ("stiffness_rotation", stiffness_rotation, (3,)),
    ):
        check_tensor(name, value, trailing, batch)
    check_tensor("posture", posture, (n,))
    kp, kr = stiffness_position, stiffness_rotation
    force = kp * (goal_position - ee_position) - critical_damping(kp, damping_ratio) * ee_velocity
    moment = kr * orientation_error(ee_rotation, goal_rotation) - critical_damping(kr, damping_ratio) * ee_angular_velocity
    jac = torch.cat([jac_pos, jac_rot], dim=-2)  # [*B, 6, n]
    minv_jt, lambda_full, lambda_pos, lambda_ori = _task_inertias(mass_matrix, jac, cutoff)
    wrench = torch.cat([force, moment], dim=-1)
    if uncouple_pos_ori:
        decoupled = _split_inertia_times(lambda_pos, lambda_ori, wrench)
    else:
        decoupled = (lambda_full @ wrench[..., None])[..., 0]
    task = (jac.transpose(-1, -2) @ decoupled[..., None])[..., 0]
    # robosuite: J̄ = M⁻¹ Jᵀ Λ, N = I − J̄ J, τ_null = Nᵀ M (k_n (q₀ − q) − 2√k_n q̇)
    jbar = minv_jt @ lambda_full
    eye = torch.eye(n, dtype=q.dtype, device=q.device)
    nullspace = eye - jbar @ jac
    kn = torch.as_tensor(null_stiffness, dtype=q.dtype, device=q.device)
    posture_accel = kn * (posture - q) - 2.0 * torch.sqrt(kn) * qd
    null = (nullspace.transpose(-1, -2) @ (mass_matrix @ posture_accel[..., None]))[..., 0]
    return VICESTerms(
        torque=task + null + bias,
        task=task,
        null=null,
        bias=bias,
        wrench=wrench,
        lambda_pos=lambda_pos,
        lambda_ori=lambda_ori,
        lambda_full=lambda_full,
        nullspace=nullspace,
    )


def vices_torques(
    q: Tensor,
    qd: Tensor,
    mass_matrix: Tensor,
    bias: Tensor,
    jac_pos: Tensor,
    jac_rot: Tensor,
    ee_position: Tensor,
    ee_rotation: Tensor,
    ee_velocity: Tensor,
    ee_angular_velocity: Tensor,
    goal_position: Tensor,
    goal_rotation: Tensor,
    stiffness_position: Tensor,
    stiffness_rotation: Tensor,
    posture: Tensor,
    torque_limits: Tensor | None,
    null_stiffness: float = NULL_STIFFNESS,
    damping_ratio: float = 1.0,
    cutoff: float = SINGULAR_CUTOFF,
    uncouple_pos_ori: bool = True,
) -> tuple[Tensor, Tensor]:
    """VICES joint torques (docs/maths.md §5), clipped to the actuator limits.

    ``F = K_p (x_g − x) − K_d v``, ``Mr = K_ori e_r(R, R_g) − K_d^ori ω`` (``K_d = 2ζ√K_p``),
    ``Λ_pos = (J_p M⁻¹ J_pᵀ)⁺``, ``Λ_ori = (J_ω M⁻¹ J_ωᵀ)⁺`` (:func:`psd_pinv`, cut-off 2.5e-4),
    ``τ = J_pᵀ Λ_pos F + J_ωᵀ Λ_ori Mr + τ_null + b`` with robosuite's null space
    ``N = I − J̄ J``, ``J̄ = M⁻¹ Jᵀ Λ``, ``Λ = (J M⁻¹ Jᵀ)⁺`` (6×6) and
    ``τ_null = Nᵀ M (k_n (q₀ − q) − 2√k_n q̇)``.  ``uncouple_pos_ori=False`` uses ``Jᵀ Λ [F; Mr]``
    for the task term instead (see the module docstring for what each gives in task space).

    Args (batch ``[*B]``, world frame, SI units):
        q, qd: ``[*B, n]``. mass_matrix: ``[*B, n, n]`` (``mj_fullM``). bias: ``[*B, n]`` (``qfrc_bias``).
        jac_pos, jac_rot: ``[*B, 3, n]`` EE position / angular Jacobians.
        ee_position ``[*B, 3]``, ee_rotation ``[*B, 3, 3]``, ee_velocity, ee_angular_velocity ``[*B, 3]``.
        goal_position ``[*B, 3]``, goal_rotation ``[*B, 3, 3]``, stiffness_position,
        stiffness_rotation ``[*B, 3]`` (1/s²).
        posture: ``q₀`` ``[n]`` or ``[*B, n]``. torque_limits: ``[n]`` or ``[*B, n]`` N·m, or ``None``.

    Returns:
        ``τ [*B, n]`` (clipped) and ``clipped_fraction [*B]`` (share of joints that hit a limit).
    """
    terms = vices_terms(
        q,
        qd,
        mass_matrix,
        bias,
        jac_pos,
        jac_rot,
        ee_position,
        ee_rotation,
        ee_velocity,
        ee_angular_velocity,
        goal_position,
        goal_rotation,
        stiffness_position,
        stiffness_rotation,
        posture,
        null_stiffness=null_stiffness,
        damping_ratio=damping_ratio,
        cutoff=cutoff,
        uncouple_pos_ori=uncouple_pos_ori,
    )
    return clip_torques(terms.torque, torque_limits)


def ee_kinematics(
    robot: SerialRobot, q: Tensor, qd: Tensor, base_position: Tensor, base_rotation: Tensor, kin: SerialKinematics | None = None
) -> dict[str, Tensor]:
    """EE pose, velocities, Jacobians and curvatures (world frame) from :mod:`rmp_torch.kinematics`.

    ``q, qd [*B, n]``, base pose ``[*B, 3]``, ``[*B, 3, 3]``.  Returns ``ee_position``,
    ``ee_rotation``, ``ee_velocity``, ``ee_angular_velocity``, ``jac_pos``, ``jac_rot``,
    ``jdot_qdot_pos``, ``jdot_qdot_rot`` with batch ``[*B]``.
    """
    kin = SerialKinematics(robot) if kin is None else kin
    n = robot.dof
    batch = tuple(q.shape[:-1])
    flat = q.reshape(-1, n)
    b = flat.shape[0]
    frames = kin(flat, qd.reshape(b, n), base_position.reshape(b, 3), base_rotation.reshape(b, 3, 3))
    link = robot.ee_link_index
    pts = points_on_links(frames, torch.tensor([link], device=q.device), torch.as_tensor(robot.ee_offset).to(q)[None])
    rot, omega, jac_rot, jdqd_rot = link_orientation(frames, link, torch.as_tensor(robot.ee_rotation_offset).to(q))
    out = {
        "ee_position": pts.position[:, 0],
        "ee_rotation": rot,
        "ee_velocity": pts.velocity[:, 0],
        "ee_angular_velocity": omega,
        "jac_pos": pts.jacobian[:, 0],
        "jac_rot": jac_rot,
        "jdot_qdot_pos": pts.jdot_qdot[:, 0],
        "jdot_qdot_rot": jdqd_rot,
    }
    return {k: v.reshape(*batch, *v.shape[1:]) for k, v in out.items()}


def vices_terms_from_state(
    robot: SerialRobot,
    state: Mapping[str, Tensor],
    goal_position: Tensor,
    goal_rotation: Tensor,
    stiffness_position: Tensor,
    stiffness_rotation: Tensor,
    posture: Tensor,
    kin: SerialKinematics | None = None,
    **kwargs: object,
) -> VICESTerms:
    """:func:`vices_terms` (unclipped) from an env's ``("robot", …)`` state.

    ``state`` needs ``q``, ``qd``, ``mass_matrix``, ``bias``, ``base_position``, ``base_rotation``;
    the EE kinematics are recomputed with :func:`ee_kinematics` (the env's ``ee_position`` /
    ``ee_rotation`` are not read).  ``kwargs`` go to :func:`vices_terms`.
    """
    q = require_key(state, "q", "vices_from_state")
    keys = ("qd", "mass_matrix", "bias", "base_position", "base_rotation")
    qd, mass, bias, base_pos, base_rot = (require_key(state, k, "vices_from_state") for k in keys)
    ee = ee_kinematics(robot, q, qd, base_pos, base_rot, kin)
    return vices_terms(
        q,
        qd,
        mass,
        bias,
        ee["jac_pos"],
        ee["jac_rot"],
        ee["ee_position"],
        ee["ee_rotation"],
        ee["ee_velocity"],
        ee["ee_angular_velocity"],
        goal_position,
        goal_rotation,
        stiffness_position,
        stiffness_rotation,
        posture,
        **kwargs,
    )


def vices_from_state(
    robot: SerialRobot,
    state: Mapping[str, Tensor],
    goal_position: Tensor,
    goal_rotation: Tensor,
    stiffness_position: Tensor,
    stiffness_rotation: Tensor,
    posture: Tensor,
    torque_limits: Tensor | None = None,
    kin: SerialKinematics | None = None,
    **kwargs: object,
) -> tuple[Tensor, Tensor]:
    """:func:`vices_torques` from an env's ``("robot", …)`` state (:func:`vices_terms_from_state`, then
    clipped to ``torque_limits``, default ``robot.torque_limits``)."""
    terms = vices_terms_from_state(
        robot, state, goal_position, goal_rotation, stiffness_position, stiffness_rotation, posture, kin, **kwargs
    )
    q = state["q"]
    limits = torch.as_tensor(robot.torque_limits).to(q) if torque_limits is None else torque_limits
    return clip_torques(terms.torque, limits)


# ---------------------------------------------------------------------------------------------
# RMP-VICES
# ---------------------------------------------------------------------------------------------
def rmp_vices_torques(
    tree: RMPTree,
    q: Tensor,
    qd: Tensor,
    mass_matrix: Tensor,
    bias: Tensor,
    context: Mapping[str, Tensor],
    torque_limits: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor]:
    """RMP-VICES torques: ``q̈`` from ``tree`` then ``τ = M q̈ + b`` clipped (docs/maths.md §1, "Torque").

    Args:
        tree: e.g. :func:`rmp_torch.build_rmp_vices_tree`. q, qd: ``[*B, n]``.
        mass_matrix: ``[*B, n, n]``. bias: ``[*B, n]``. context: the tree's context keys.
        torque_limits: ``[n]`` or ``[*B, n]`` N·m, or ``None``.

    Returns:
        ``τ [*B, n]`` (clipped), ``clipped_fraction [*B]``, ``q̈ [*B, n]``.
    """
    qdd = tree(q, qd, context).qdd
    n = q.shape[-1]
    check_tensor("mass_matrix", mass_matrix, (n, n), q.shape[:-1])
    check_tensor("bias", bias, (n,), q.shape[:-1])
    clipped, fraction = clip_torques(inverse_dynamics_torque(mass_matrix, qdd, bias), torque_limits)
    return clipped, fraction, qdd


def uncoupled_hand_correction(
    mass_matrix: Tensor, qdd: Tensor, jac_pos: Tensor, jac_rot: Tensor, cutoff: float = SINGULAR_CUTOFF
) -> Tensor:
    """``Jᵀ (Λ_d − Λ) J q̈`` ``[*B, n]`` (N·m): added to ``τ = M q̈ + b``, it executes the hand's share of ``q̈`` with
    robosuite's uncoupled operational-space law instead of the coupled one.

    ``M q̈ = Jᵀ Λ J q̈ + Nᵀ M q̈`` (``Λ = (J M⁻¹ Jᵀ)⁺``, ``N = I − M⁻¹ Jᵀ Λ J``); replacing ``Λ`` in the first term by
    ``Λ_d = blockdiag(Λ_pos, Λ_ori)`` (:func:`vices_terms`) makes the hand's translational acceleration a pure force at
    the end effector, which puts no moment on a hand whose motion a contact at that point stops (the coupled term's
    moment pivots such a hand).  The null-space share ``Nᵀ M q̈`` is unchanged; in free space the hand's acceleration
    then differs from ``J q̈`` by the coupling blocks of ``J M⁻¹ Jᵀ`` (as VICES's does from its command).

    Args:
        mass_matrix: ``[*B, n, n]``. qdd: ``[*B, n]`` rad/s² (e.g. the RMP tree's).
        jac_pos, jac_rot: ``[*B, 3, n]`` the end effector's position / angular Jacobians (world frame).
        cutoff: eigenvalue cut-off of the pseudo-inverses (:func:`psd_pinv`).
    """
    n = qdd.shape[-1]
    check_tensor("qdd", qdd, (n,))
    batch = tuple(qdd.shape[:-1])
    for name, value, trailing in (("mass_matrix", mass_matrix, (n, n)), ("jac_pos", jac_pos, (3, n)), ("jac_rot", jac_rot, (3, n))):
        check_tensor(name, value, trailing, batch)
    jac = torch.cat([jac_pos, jac_rot], dim=-2)  # [*B, 6, n]
    _, lambda_full, lambda_pos, lambda_ori = _task_inertias(mass_matrix, jac, cutoff)
    hand_accel = (jac @ qdd.to(jac.dtype)[..., None])[..., 0]
    wrench_change = _split_inertia_times(lambda_pos, lambda_ori, hand_accel) - (lambda_full @ hand_accel[..., None])[..., 0]
    return (jac.transpose(-1, -2) @ wrench_change[..., None])[..., 0]


def inverse_dynamics_torque(mass_matrix: Tensor, qdd: Tensor, bias: Tensor) -> Tensor:
    """``τ = M_q q̈ + b`` (unclipped, N·m): ``mass_matrix [*B, n, n]``, ``qdd [*B, n]`` (rad/s², cast to ``M``'s
    dtype), ``bias [*B, n]`` (Coriolis, centrifugal and gravity)."""
    return (mass_matrix @ qdd.to(mass_matrix.dtype)[..., None])[..., 0] + bias
