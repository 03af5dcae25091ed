"""A serial-chain robot described by one MJCF file: everything else is derived from it."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np
import pytorch_kinematics as pk
import torch

from rmp_torch.robots.control_points import ControlPoints, control_points_from_geoms
from rmp_torch.robots.pk_compat import build_chain_from_mjcf


@dataclass(frozen=True)
class SerialRobot:
    """A fixed-base serial chain of hinge joints, read from an MJCF file.

    Joint ``i`` sits at the origin of its body ``i`` and turns about that body's ``z`` axis; body
    ``i`` is the parent of body ``i + 1``.  These are checked on construction because the analytic
    Jacobians of :mod:`rmp_torch.kinematics` rely on them.

    Attributes:
        xml_path: the MJCF file.
        base_body: name of the robot's root body (placed in a scene by :meth:`spec`).
        ee_site: name of the end-effector site.
        home: ``[n]`` home posture, rad.
        control_point_density: spheres per metre of capsule axis for :attr:`control_points`.
    """

    xml_path: Path
    base_body: str
    ee_site: str
    home: tuple[float, ...]
    control_point_density: float = 20.0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ---- derived from the MJCF -------------------------------------------------------------
    @cached_property
    def xml(self) -> str:
        return Path(self.xml_path).read_text()

    @cached_property
    def model(self) -> mujoco.MjModel:
        """The robot alone, base at the pose written in the MJCF."""
        model = mujoco.MjModel.from_xml_string(self.xml)
        self._check_serial(model)
        return model

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.model.joint(j).name for j in range(self.model.njnt))

    @cached_property
    def link_names(self) -> tuple[str, ...]:
        """Names of the moving bodies, in joint order (body of joint ``i``)."""
        return tuple(self.model.body(int(self.model.jnt_bodyid[j])).name for j in range(self.model.njnt))

    @property
    def dof(self) -> int:
        return self.model.njnt

    @cached_property
    def limited(self) -> np.ndarray:
        """``[n]`` bool: which joints have a position range (read from the MJCF, not pytorch-kinematics,
        which reports ``(0, 0)`` for unlimited joints)."""
        return self.model.jnt_limited.astype(bool).copy()

    @cached_property
    def joint_lower(self) -> np.ndarray:
        """``[n]`` lower limits, rad (−inf for continuous joints)."""
        return np.where(self.limited, self.model.jnt_range[:, 0], -np.inf)

    @cached_property
    def joint_upper(self) -> np.ndarray:
        """``[n]`` upper limits, rad (+inf for continuous joints)."""
        return np.where(self.limited, self.model.jnt_range[:, 1], np.inf)

    @cached_property
    def torque_limits(self) -> np.ndarray:
        """``[n]`` symmetric joint torque limits, N·m (:func:`rmp_torch.robots.torque_limits.joint_torque_limits`:
        a motor's ``ctrlrange × gear``, else its ``forcerange``, else the joint's ``actuatorfrcrange``)."""
        from rmp_torch.robots.torque_limits import joint_torque_limits

        return joint_torque_limits(self.model, self.dof)

    @cached_property
    def ee_link_index(self) -> int:
        """Index (in :attr:`link_names`) of the link carrying the end-effector site."""
        body = self.model.body(int(self.model.site(self.ee_site).bodyid[0])).name
        return self.link_names.index(body)

    def link_index(self, name: str) -> int:
        """Index in :attr:`link_names` of a moving link, given its body name (or the EE site's name).

        Raises ``KeyError`` naming the frame and listing the valid names.
        """
        if name == self.ee_site:
            return self.ee_link_index
        if name not in self.link_names:
            raise KeyError(f"unknown frame '{name}'; valid frames: {[*self.link_names, self.ee_site]}")
        return self.link_names.index(name)

    @cached_property
    def ee_offset(self) -> np.ndarray:
        """``[3]`` end-effector site position in its link's frame, m."""
        return self.model.site(self.ee_site).pos.copy()

    @cached_property
    def ee_rotation_offset(self) -> np.ndarray:
        """``[3, 3]`` end-effector site orientation in its link's frame."""
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, self.model.site(self.ee_site).quat)
        return rot.reshape(3, 3)

    @cached_property
    def control_points(self) -> ControlPoints:
        body_ids = [self.model.body(name).id for name in self.link_names]
        return control_points_from_geoms(self.model, body_ids, self.control_point_density)

    # ---- consumers ----------------------------------------------------------------------------
    def chain(self, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> pk.Chain:
        """pytorch-kinematics chain of this MJCF (root = the MJCF's world frame), cached per dtype/device."""
        key = (dtype, str(torch.device(device)))
        if key not in self._cache:
            self._cache[key] = build_chain_from_mjcf(self.xml, dtype=dtype, device=device)
        return self._cache[key]

    def spec(self, base_pos: np.ndarray | None = None, base_quat: np.ndarray | None = None) -> mujoco.MjSpec:
        """An editable MuJoCo spec with the base placed at ``base_pos`` (m) / ``base_quat`` (w x y z)."""
        spec = mujoco.MjSpec.from_string(self.xml)
        base = spec.body(self.base_body)
        if base_pos is not None:
            base.pos = np.asarray(base_pos, dtype=np.float64)
        if base_quat is not None:
            quat = np.asarray(base_quat, dtype=np.float64)
            base.quat = quat / np.linalg.norm(quat)
        return spec

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The base pose written in the MJCF: position ``[3]`` and rotation ``[3, 3]``."""
        body = self.model.body(self.base_body)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, body.quat)
        return body.pos.copy(), rot.reshape(3, 3)

    # ---- validation ---------------------------------------------------------------------------
    def _check_serial(self, model: mujoco.MjModel) -> None:
        previous_body = model.body(self.base_body).id
        for j in range(model.njnt):
            name = model.joint(j).name
            if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"joint '{name}': only hinge joints are supported")
            if not np.allclose(model.jnt_pos[j], 0.0) or not np.allclose(model.jnt_axis[j], [0, 0, 1]):
                raise ValueError(f"joint '{name}': must sit at its body origin with axis 0 0 1 (pytorch-kinematics FK)")
            body = int(model.jnt_bodyid[j])
            if model.body_parentid[body] != previous_body or model.body_jntnum[body] != 1:
                raise ValueError(f"joint '{name}': the robot must be a serial chain with one joint per body")
            previous_body = body
