"""Readouts and edits of one ``MjData`` of the door and block scenes (``envs.door.build_door_spec``,
``envs.block.build_block_spec``): the reference the tests hold the batched envs' sensor-based outputs
against, and the set-up of hand-made scenes in raw MuJoCo.
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs import door as D
from envs import workcell as W


def allowed_contact_pairs(
    model: mujoco.MjModel, task_geoms: frozenset[str], hand_geoms: frozenset[str] = W.HAND_GEOMS
) -> list[tuple[int, int]]:
    """Geom-id pairs ``(hand geom, task geom)`` whose contacts are not collisions (the base env's hook)."""
    return [(model.geom(h).id, model.geom(t).id) for h in sorted(hand_geoms) for t in sorted(task_geoms)]


def set_obstacles(model: mujoco.MjModel, data: mujoco.MjData, centres: np.ndarray | None) -> None:
    """Place the obstacle slots of one ``data`` at ``centres`` ``[k, 3]`` (world, m; ``k ≤`` slots); park the rest.

    Mocap positions live in ``MjData``, so every env of a batch sharing one ``MjModel`` has its own
    obstacles. Call ``mj_forward`` afterwards for the geoms' ``xpos`` to follow.
    """
    centres = np.zeros((0, 3)) if centres is None else np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    if len(centres) > W.N_OBSTACLE_SLOTS:
        raise ValueError(f"centres: {len(centres)} obstacles for {W.N_OBSTACLE_SLOTS} slots")
    for k, name in enumerate(W.OBSTACLE_BODIES):
        mocap = int(model.body_mocapid[model.body(name).id])
        data.mocap_pos[mocap] = centres[k] if k < len(centres) else W.OBSTACLE_PARK


def ee_kinematics(model: mujoco.MjModel, data: mujoco.MjData, site: str = "ee_site") -> tuple[np.ndarray, ...]:
    """End-effector pose and velocity of one ``data`` (after ``mj_forward`` / ``mj_step``), world frame.

    Returns:
        ``pos [3]`` (m), ``quat [4]`` (w x y z, unit, sign fixed to ``w ≥ 0``), ``linvel [3]`` (m/s),
        ``angvel [3]`` (rad/s).
    """
    sid = model.site(site).id
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, data.site_xmat[sid])
    quat = quat if quat[0] >= 0 else -quat  # q and -q are one rotation; keep the observation continuous near identity
    vel = np.zeros(6)
    # flg_local=0: world-aligned frame at the site, [angular, linear]
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, sid, vel, 0)
    return data.site_xpos[sid].copy(), quat, vel[3:].copy(), vel[:3].copy()


# ---- door -----------------------------------------------------------------------------------------


def door_hinge_state(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[float, float]:
    """Hinge angle (rad, 0 = closed, positive = open towards the robot) and angular velocity (rad/s)."""
    jid = model.joint("door_hinge").id
    return float(data.qpos[model.jnt_qposadr[jid]]), float(data.qvel[model.jnt_dofadr[jid]])


def door_planes(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """The RMP tree's two half-spaces for the door task (table top, door front face), world frame.

    Computed from the current hinge angle in ``data.qpos`` (no ``mj_forward`` needed: the door body
    hangs from the world, so only the angle moves the panel); see ``envs.door.door_planes_from_angle``.

    Returns:
        ``points [2, 3]`` (m) and unit ``normals [2, 3]``.
    """
    angle, _ = door_hinge_state(model, data)
    points, normals = D.door_planes_from_angle(np.array([angle]))
    return points[0], normals[0]


def door_observation_from_data(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """``[18]`` door observation (``envs.door.DOOR_OBS_LAYOUT``) of one ``data`` (after ``mj_forward`` / ``mj_step``)."""
    pos, quat, linvel, angvel = ee_kinematics(model, data)
    angle, velocity = door_hinge_state(model, data)
    handle = data.site("handle_site").xpos
    obs = D.door_observation(pos[None], quat[None], linvel[None], angvel[None], handle[None], np.array([angle]), np.array([velocity]))
    return obs[0]


# ---- block ----------------------------------------------------------------------------------------


def block_state(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
    """EE pose, block and goal positions of one ``data`` (after ``mj_forward`` / ``mj_step``), world frame.

    Returns a dict with ``ee_pos [3]``, ``ee_quat [4]``, ``block_pos [3]``, ``goal_pos [3]``, ``d_h2c``, ``d_c2g`` (m).
    """
    ee_pos, ee_quat, _, _ = ee_kinematics(model, data)
    block_pos = data.body("block").xpos.copy()
    goal_pos = data.mocap_pos[model.body_mocapid[model.body("goal").id]].copy()
    return {
        "ee_pos": ee_pos,
        "ee_quat": ee_quat,
        "block_pos": block_pos,
        "goal_pos": goal_pos,
        "d_h2c": np.asarray(np.linalg.norm(block_pos - ee_pos)),
        "d_c2g": np.asarray(np.linalg.norm(goal_pos - block_pos)),
    }
