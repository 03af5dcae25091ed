"""The per-tick gather of the batched Jaco env (:class:`StateGather`): every env's sensors, bias forces,
sparse inertia and warning counters copied by one ``np.concatenate`` into one ``[N, W]`` float64
buffer, and the arm's state (:class:`ArmState`) as numpy views of it and of the output buffers.

Columns of the buffer: ``sensordata`` (the robot's sensors first, ``envs/scene.py``), ``qfrc_bias`` of
the arm's dofs, MuJoCo's sparse inertia ``d.M``, then the warning counters (from :attr:`StateGather.warn_col`).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from envs import scene
from envs.layout import Outputs
from rmp_torch.robots.serial_robot import SerialRobot


def dense_block_index(model: mujoco.MjModel, v0: int, dof: int) -> np.ndarray:
    """``[dof·dof]`` indices into ``MjData.M`` (MuJoCo's sparse lower-triangular CSR inertia) of the entries
    of the dense ``[dof, dof]`` block of dofs ``v0 … v0 + dof − 1``, row-major.

    Reading ``d.M`` with the per-tick gather replaces one ``mj_fullM`` call per env; for a serial chain
    every pair of its dofs is ancestor-related, so every entry of the block is stored.
    """
    index = np.full((dof, dof), -1, dtype=np.int64)
    for r in range(v0, v0 + dof):
        start = int(model.M_rowadr[r])
        for k in range(start, start + int(model.M_rownnz[r])):
            c = int(model.M_colind[k])
            if v0 <= c < v0 + dof:
                index[r - v0, c - v0] = index[c - v0, r - v0] = k
    if (index < 0).any():
        raise ValueError("the arm's inertia block is not dense in MuJoCo's sparse M: is the robot a serial chain?")
    return index.reshape(-1)


@dataclass
class ArmState:
    """Numpy views (float64, world frame) of the arm's state after the last tick or reset, for subclasses.

    Attributes:
        q, qd: ``[N, 7]`` joint positions (rad) and velocities (rad/s).
        bias: ``[N, 7]`` ``qfrc_bias`` (N·m).
        mass_matrix: ``[N, 7, 7]`` joint-space inertia (kg·m²).
        ee_position: ``[N, 3]`` end-effector site position (m).
        ee_quat: ``[N, 4]`` its orientation, w x y z.
        ee_rotation: ``[N, 3, 3]`` its rotation matrix (columns: the site's axes in the world).
        ee_linvel, ee_angvel: ``[N, 3]`` its linear (m/s) and angular (rad/s) velocity.
    """

    q: np.ndarray
    qd: np.ndarray
    bias: np.ndarray
    mass_matrix: np.ndarray
    ee_position: np.ndarray
    ee_quat: np.ndarray
    ee_rotation: np.ndarray
    ee_linvel: np.ndarray
    ee_angvel: np.ndarray


class StateGather:
    """The gather buffer ``buffer [N, W]`` of ``datas`` and the arm's views; see the module docstring.

    Args:
        model, datas: the scene and the N simulations.
        robot: the robot; its dofs start at velocity address ``v0``.
        outputs: the env's output buffers: the dense mass matrix and the EE rotation are unpacked into them.
    """

    def __init__(self, model: mujoco.MjModel, datas: list[mujoco.MjData], robot: SerialRobot, v0: int, outputs: Outputs) -> None:
        n, dof = len(datas), robot.dof
        self.model = model
        mass_index = dense_block_index(model, v0, dof)
        # Gathered per tick by one np.concatenate over these views (they alias MjData memory).
        self._views = []
        for d in datas:
            self._views += [d.sensordata, d.qfrc_bias[v0 : v0 + dof], d.M, d.warning.number]
        self.bias_col = model.nsensordata
        self.mass_col = self.bias_col + dof
        # d.M is MuJoCo's sparse CSR inertia, model.nC entries: fewer than model.nM in some scenes (a free joint: block task)
        self.warn_col = self.mass_col + datas[0].M.size
        self.buffer = g = np.zeros((n, self.warn_col + mujoco.mjtWarning.mjNWARNING))
        self._flat = g.reshape(-1)
        # absolute indices of the dense inertia entries in the flat gather buffer: one np.take for all envs
        self._mass_take = np.arange(n)[:, None] * g.shape[1] + (self.mass_col + mass_index)[None]
        self._mass_tmp = np.zeros((n, dof * dof))
        self._mass_flat = outputs.floats[:, outputs.float_layout.columns(("robot", "mass_matrix"))]

        sensor = self.sensor
        ee_pos = sensor(scene.SENSOR_EE_POS)
        if ee_pos.base is not g or sensor(f"{scene.SENSOR_QD}_{robot.joint_names[0]}")[0].size != 1:
            raise AssertionError("sensor views must alias the gather buffer")
        self.arm = ArmState(
            q=g[:, 0:dof],
            qd=g[:, dof : 2 * dof],
            bias=g[:, self.bias_col : self.bias_col + dof],
            mass_matrix=outputs.views[("robot", "mass_matrix")],
            ee_position=ee_pos,
            ee_quat=sensor(scene.SENSOR_EE_QUAT),
            ee_rotation=outputs.views[("robot", "ee_rotation")],
            ee_linvel=sensor(scene.SENSOR_EE_LINVEL),
            ee_angvel=sensor(scene.SENSOR_EE_ANGVEL),
        )
        x_axis = int(model.sensor(scene.SENSOR_EE_XAXIS).adr[0])
        self._axes = g[:, x_axis : x_axis + 9].reshape(n, 3, 3)

    def sensor(self, name: str) -> np.ndarray:
        """``[N, dim]`` float64 view of sensor ``name`` in the buffer."""
        sid = self.model.sensor(name).id
        start = int(self.model.sensor_adr[sid])
        return self.buffer[:, start : start + int(self.model.sensor_dim[sid])]

    def gather(self) -> None:
        """Copy sensors, bias forces, sparse inertia and warning counters of all envs into :attr:`buffer`
        (one C loop), then unpack the rotation and the dense mass matrix."""
        np.concatenate(self._views, out=self._flat, casting="unsafe")
        self.arm.ee_rotation[:] = self._axes.transpose(0, 2, 1)
        np.take(self._flat, self._mass_take, out=self._mass_tmp)
        self._mass_flat[:] = self._mass_tmp
