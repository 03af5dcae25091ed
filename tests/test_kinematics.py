"""SerialKinematics / points_on_links / link_orientation against MuJoCo and finite differences (docs/maths.md §2)."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pytest
import torch

from rmp_torch.kinematics import SerialKinematics, link_orientation, points_on_links
from rmp_torch.robots import SerialRobot, jaco2

N = 128  # random configurations
TOL = 1e-8  # float64 vs MuJoCo
FD_H = 1e-6
FD_TOL = 1e-6
F64 = torch.float64


@pytest.fixture(scope="module")
def robot():
    return jaco2(control_point_density=20.0)


@pytest.fixture(scope="module")
def kin(robot):
    return SerialKinematics(robot)


def _quat2mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat / np.linalg.norm(quat))
    return mat.reshape(3, 3)


@dataclass
class Reference:
    """MuJoCo's answers for one batch, all world frame."""

    ee_pos: np.ndarray  # [B, 3]
    ee_rot: np.ndarray  # [B, 3, 3]
    ee_jacp: np.ndarray  # [B, 3, n]
    ee_jacr: np.ndarray  # [B, 3, n]
    ee_jdot_qdot: np.ndarray  # [B, 3]
    ee_jrdot_qdot: np.ndarray  # [B, 3]
    ee_lin_vel: np.ndarray  # [B, 3]  (mj_objectVelocity, world orientation)
    ee_ang_vel: np.ndarray  # [B, 3]
    cp_pos: np.ndarray  # [B, P, 3]
    cp_jac: np.ndarray  # [B, P, 3, n]
    cp_jdot_qdot: np.ndarray  # [B, P, 3]
    link_ang_vel: np.ndarray  # [B, n, 3]
    link_jrdot_qdot: np.ndarray  # [B, n, 3]


def _mujoco_reference(robot, qs, qds, base_pos, base_quat) -> Reference:
    """One compiled model per base pose (robot.spec), mj_forward, then mj_jac* / mj_jacDot / mj_objectVelocity."""
    cp = robot.control_points
    n, b_count, p_count = robot.dof, len(qs), len(cp)
    out = {
        k: np.zeros(s)
        for k, s in [
            ("ee_pos", (b_count, 3)),
            ("ee_rot", (b_count, 3, 3)),
            ("ee_jacp", (b_count, 3, n)),
            ("ee_jacr", (b_count, 3, n)),
            ("ee_jdot_qdot", (b_count, 3)),
            ("ee_jrdot_qdot", (b_count, 3)),
            ("ee_lin_vel", (b_count, 3)),
            ("ee_ang_vel", (b_count, 3)),
            ("cp_pos", (b_count, p_count, 3)),
            ("cp_jac", (b_count, p_count, 3, n)),
            ("cp_jdot_qdot", (b_count, p_count, 3)),
            ("link_ang_vel", (b_count, n, 3)),
            ("link_jrdot_qdot", (b_count, n, 3)),
        ]
    }
    models = {}
    jacp, jacr = np.zeros((3, n)), np.zeros((3, n))
    vel6 = np.zeros(6)
    for i in range(b_count):
        key = (tuple(base_pos[i]), tuple(base_quat[i]))
        if key not in models:
            models[key] = robot.spec(base_pos[i], base_quat[i]).compile()
        model = models[key]
        data = mujoco.MjData(model)
        data.qpos[:] = qs[i]
        data.qvel[:] = qds[i]
        mujoco.mj_forward(model, data)
        site = model.site(robot.ee_site).id
        site_body = int(model.site_bodyid[site])
        out["ee_pos"][i] = data.site_xpos[site]
        out["ee_rot"][i] = data.site_xmat[site].reshape(3, 3)
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        out["ee_jacp"][i], out["ee_jacr"][i] = jacp, jacr
        mujoco.mj_jacDot(model, data, jacp, jacr, data.site_xpos[site], site_body)
        out["ee_jdot_qdot"][i], out["ee_jrdot_qdot"][i] = jacp @ qds[i], jacr @ qds[i]
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, site, vel6, 0)
        out["ee_ang_vel"][i], out["ee_lin_vel"][i] = vel6[:3], vel6[3:]
        body_ids = [model.body(name).id for name in robot.link_names]
        for k, body in enumerate(body_ids):
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, vel6, 0)
            out["link_ang_vel"][i, k] = vel6[:3]
            mujoco.mj_jacDot(model, data, jacp, jacr, data.xpos[body], body)
            out["link_jrdot_qdot"][i, k] = jacr @ qds[i]
        for p in range(p_count):
            body = body_ids[int(cp.link_index[p])]
            point = data.xpos[body] + data.xmat[body].reshape(3, 3) @ cp.local_centers[p]
            out["cp_pos"][i, p] = point
            mujoco.mj_jac(model, data, jacp, jacr, point, body)
            out["cp_jac"][i, p] = jacp
            mujoco.mj_jacDot(model, data, jacp, jacr, point, body)
            out["cp_jdot_qdot"][i, p] = jacp @ qds[i]
    return Reference(**out)


def _random_batch(seed: int, batch: int, per_sample_base: bool):
    rng = np.random.default_rng(seed)
    qs = rng.uniform(-np.pi, 2 * np.pi, size=(batch, 7))
    qds = rng.uniform(-2.0, 2.0, size=(batch, 7))
    count = batch if per_sample_base else 1
    base_pos = rng.uniform(-1.5, 1.5, size=(count, 3))
    base_quat = rng.normal(size=(count, 4))
    base_quat /= np.linalg.norm(base_quat, axis=1, keepdims=True)
    assert np.all(np.linalg.norm(base_pos, axis=1) > 0.1) and np.all(np.abs(base_quat[:, 0]) < 0.99)  # base off the origin, rotated
    if not per_sample_base:
        base_pos, base_quat = np.repeat(base_pos, batch, 0), np.repeat(base_quat, batch, 0)
    return qs, qds, base_pos, base_quat


def _ours(robot, kin, qs, qds, base_pos, base_rot, dtype=F64):
    t = lambda x: torch.as_tensor(x, dtype=dtype)  # noqa: E731
    frames = kin(t(qs), t(qds), t(base_pos), t(base_rot))
    cp = robot.control_points
    points = points_on_links(frames, torch.as_tensor(cp.link_index), t(cp.local_centers))
    k = robot.ee_link_index
    ee = points_on_links(frames, torch.tensor([k]), t(robot.ee_offset)[None])
    rot, omega, jac_w, jdot_w = link_orientation(frames, k, t(robot.ee_rotation_offset))
    return frames, points, ee, (rot, omega, jac_w, jdot_w)


def _close(actual: torch.Tensor, expected: np.ndarray, tol: float, what: str) -> None:
    err = np.abs(actual.detach().numpy() - expected).max()
    assert err < tol, f"{what}: max error {err:.3e} ≥ {tol:.0e}"


@pytest.fixture(scope="module", params=["shared_base", "per_sample_base"])
def case(request, robot, kin):
    per_sample = request.param == "per_sample_base"
    qs, qds, base_pos, base_quat = _random_batch(11 if per_sample else 12, N, per_sample)
    ref = _mujoco_reference(robot, qs, qds, base_pos, base_quat)
    base_rot = np.stack([_quat2mat(qq) for qq in base_quat])
    if per_sample:
        ours = _ours(robot, kin, qs, qds, base_pos, base_rot)  # [B, 3] / [B, 3, 3]
    else:
        ours = _ours(robot, kin, qs, qds, base_pos[0], base_rot[0])  # [3] / [3, 3]
    return dict(qs=qs, qds=qds, base_pos=base_pos, base_rot=base_rot, ref=ref, ours=ours, per_sample=per_sample)


def test_positions_and_orientation_match_mujoco(case):
    ref, (_, points, ee, (rot, _, _, _)) = case["ref"], case["ours"]
    assert points.position.dtype == F64
    _close(ee.position[:, 0], ref.ee_pos, TOL, "EE position")
    _close(rot, ref.ee_rot, TOL, "EE orientation")
    _close(points.position, ref.cp_pos, TOL, "control point positions")


def test_jacobians_match_mujoco(case):
    ref, (_, points, ee, (_, _, jac_w, _)) = case["ref"], case["ours"]
    _close(ee.jacobian[:, 0], ref.ee_jacp, TOL, "EE position Jacobian (mj_jacSite)")
    _close(jac_w, ref.ee_jacr, TOL, "EE angular Jacobian (mj_jacSite)")
    _close(points.jacobian, ref.cp_jac, TOL, "control point Jacobians (mj_jac)")


def test_jdot_qdot_matches_mujoco(case):
    ref, (frames, points, ee, (_, _, _, jdot_w)) = case["ref"], case["ours"]
    assert np.abs(ref.cp_jdot_qdot).max() > 1.0  # non-trivial curvature
    _close(ee.jdot_qdot[:, 0], ref.ee_jdot_qdot, TOL, "EE J̇q̇ (mj_jacDot)")
    _close(jdot_w, ref.ee_jrdot_qdot, TOL, "EE J̇_ω q̇ (mj_jacDot)")
    _close(points.jdot_qdot, ref.cp_jdot_qdot, TOL, "control point J̇q̇ (mj_jacDot)")
    _close(frames.sum_u, ref.link_jrdot_qdot, TOL, "link J̇_ω q̇ (mj_jacDot)")


def test_velocities_match_mujoco(case):
    ref, (frames, points, ee, (_, omega, jac_w, _)) = case["ref"], case["ours"]
    qd = torch.as_tensor(case["qds"])
    # ṗ = J q̇
    torch.testing.assert_close(points.velocity, (points.jacobian @ qd[:, None, :, None])[..., 0], rtol=0, atol=1e-12)
    _close(ee.velocity[:, 0], ref.ee_lin_vel, TOL, "EE linear velocity (mj_objectVelocity)")
    _close(omega, ref.ee_ang_vel, TOL, "EE angular velocity (mj_objectVelocity)")
    _close((jac_w @ qd[..., None])[..., 0], ref.ee_ang_vel, TOL, "J_ω q̇")
    _close(frames.omega, ref.link_ang_vel, TOL, "link angular velocities (mj_objectVelocity)")


def test_jdot_qdot_matches_central_differences(case, robot, kin):
    qs, qds, base_pos, base_rot = case["qs"], case["qds"], case["base_pos"], case["base_rot"]
    if not case["per_sample"]:
        base_pos, base_rot = base_pos[0], base_rot[0]
    _, points, ee, (_, _, _, jdot_w) = case["ours"]
    plus = _ours(robot, kin, qs + FD_H * qds, qds, base_pos, base_rot)
    minus = _ours(robot, kin, qs - FD_H * qds, qds, base_pos, base_rot)
    qd = torch.as_tensor(qds)

    def fd(jp: torch.Tensor, jm: torch.Tensor) -> torch.Tensor:
        return ((jp - jm) / (2 * FD_H) @ qd.reshape(len(qs), *([1] * (jp.dim() - 3)), -1, 1))[..., 0]

    _close(points.jdot_qdot, fd(plus[1].jacobian, minus[1].jacobian).numpy(), FD_TOL, "control point J̇q̇ vs FD")
    _close(ee.jdot_qdot, fd(plus[2].jacobian, minus[2].jacobian).numpy(), FD_TOL, "EE J̇q̇ vs FD")
    _close(jdot_w, fd(plus[3][2], minus[3][2]).numpy(), FD_TOL, "EE J̇_ω q̇ vs FD")
    # the position's second directional derivative too: (p(q+hq̇) − 2p(q) + p(q−hq̇)) / h² = J̇q̇ (needs a larger h)
    h = 1e-4
    p2 = _ours(robot, kin, qs + h * qds, qds, base_pos, base_rot)[1].position
    m2 = _ours(robot, kin, qs - h * qds, qds, base_pos, base_rot)[1].position
    _close(points.jdot_qdot, ((p2 - 2 * points.position + m2) / h**2).numpy(), 1e-5, "control point J̇q̇ vs 2nd difference")


def test_float32_close_to_float64_and_batch_of_one(robot, kin):
    qs, qds, base_pos, base_quat = _random_batch(21, 16, per_sample_base=True)
    base_rot = np.stack([_quat2mat(qq) for qq in base_quat])
    f64 = _ours(robot, kin, qs, qds, base_pos, base_rot, dtype=F64)
    f32 = _ours(robot, kin, qs, qds, base_pos, base_rot, dtype=torch.float32)
    for a, b, what in [
        (f32[1].position, f64[1].position, "position"),
        (f32[1].velocity, f64[1].velocity, "velocity"),
        (f32[1].jacobian, f64[1].jacobian, "jacobian"),
        (f32[2].jacobian, f64[2].jacobian, "EE jacobian"),
        (f32[3][0], f64[3][0], "EE rotation"),
        (f32[3][3], f64[3][3], "EE J̇_ω q̇"),
    ]:
        assert a.dtype == torch.float32, what
        _close(a.double(), b.numpy(), 1e-4, f"float32 {what}")
    # J̇q̇ scales like |q̇|² (~tens here): relative 1e-4
    scale = f64[1].jdot_qdot.abs().max().item()
    assert f32[1].jdot_qdot.dtype == torch.float32
    _close(f32[1].jdot_qdot.double(), f64[1].jdot_qdot.numpy(), 1e-4 * max(1.0, scale), "float32 J̇q̇")

    # B = 1, unbatched base pose, against MuJoCo
    ref = _mujoco_reference(robot, qs[:1], qds[:1], base_pos[:1], base_quat[:1])
    _, points, ee, (rot, _, jac_w, _) = _ours(robot, kin, qs[:1], qds[:1], base_pos[0], base_rot[0])
    assert points.position.shape == (1, len(robot.control_points), 3)
    _close(points.position, ref.cp_pos, TOL, "B=1 control point positions")
    _close(points.jacobian, ref.cp_jac, TOL, "B=1 control point Jacobians")
    _close(points.jdot_qdot, ref.cp_jdot_qdot, TOL, "B=1 control point J̇q̇")
    _close(rot, ref.ee_rot, TOL, "B=1 EE orientation")
    _close(jac_w, ref.ee_jacr, TOL, "B=1 EE angular Jacobian")
    # float32, B = 1
    _, points32, _, _ = _ours(robot, kin, qs[:1], qds[:1], base_pos[0], base_rot[0], dtype=torch.float32)
    assert points32.position.dtype == torch.float32
    _close(points32.position.double(), ref.cp_pos, 1e-4, "B=1 float32 control point positions")


def test_default_base_is_the_mjcf_world(robot, kin):
    """No base pose given: frames are the robot model's own MuJoCo world frames."""
    rng = np.random.default_rng(31)
    qs, qds = rng.uniform(-np.pi, 2 * np.pi, (8, 7)), rng.uniform(-2, 2, (8, 7))
    frames = kin(torch.as_tensor(qs), torch.as_tensor(qds))
    model, data = robot.model, mujoco.MjData(robot.model)
    for i in range(len(qs)):
        data.qpos[:] = qs[i]
        mujoco.mj_kinematics(model, data)
        for k, name in enumerate(robot.link_names):
            body = model.body(name).id
            _close(frames.position[i, k], data.xpos[body], TOL, f"{name} origin")
            _close(frames.rotation[i, k], data.xmat[body].reshape(3, 3), TOL, f"{name} rotation")


def test_base_pose_written_in_mjcf_is_replaced_by_the_call_time_pose(robot, tmp_path):
    """An MJCF whose base is not at the origin: the call-time base pose is the only one (MuJoCo via spec())."""
    xml = robot.xml.replace('<body name="base" pos="0 0 0" quat="1 0 0 0"', '<body name="base" pos="0.3 -0.2 0.5" quat="0.9 0.1 0.3 -0.2"')
    assert xml != robot.xml
    path = tmp_path / "offset_base.xml"
    path.write_text(xml)
    shifted = SerialRobot(xml_path=path, base_body="base", ee_site="ee_site", home=robot.home)
    shifted_kin = SerialKinematics(shifted)
    qs, qds, base_pos, base_quat = _random_batch(41, 6, per_sample_base=True)
    base_rot = np.stack([_quat2mat(qq) for qq in base_quat])
    ref = _mujoco_reference(shifted, qs, qds, base_pos, base_quat)
    _, points, ee, (rot, _, jac_w, jdot_w) = _ours(shifted, shifted_kin, qs, qds, base_pos, base_rot)
    _close(points.position, ref.cp_pos, TOL, "control point positions")
    _close(points.jacobian, ref.cp_jac, TOL, "control point Jacobians")
    _close(points.jdot_qdot, ref.cp_jdot_qdot, TOL, "control point J̇q̇")
    _close(ee.position[:, 0], ref.ee_pos, TOL, "EE position")
    _close(rot, ref.ee_rot, TOL, "EE orientation")
    _close(jdot_w, ref.ee_jrdot_qdot, TOL, "EE J̇_ω q̇")
    _close(jac_w, ref.ee_jacr, TOL, "EE angular Jacobian")
