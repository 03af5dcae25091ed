"""Door opening on MuJoCo Warp: :class:`WarpDoorEnv`, the batched-torch twin of :class:`envs.door_env.DoorEnv`
(training scenes: the spheres parked).

Same work cell and hinged door, observation ``[N, 18]`` (EE position, quaternion with ``w ≥ 0``, linear and angular
velocity, handle position, hinge angle and velocity), per-tick reward (the dense terms of :func:`envs.door.door_reward`
over ``ticks_per_agent_step``, the success bonus once), success (open and still) that terminates, allowed contacts
(the hand on panel, stem and grip) and the two RMP planes (table top; the panel's front face, turned with the hinge
every tick, its angular velocity the hinge's) as the C env; see :mod:`envs.door_env`.

The evaluation scenes (``eval_obstacles=True``) are not on this backend (the evaluation protocol runs on the C env):
asking for them raises naming ``'eval_obstacles'``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from envs.door_env import SENSOR_HANDLE_POS, SENSOR_HINGE_POS, SENSOR_HINGE_VEL, DoorEnv
from envs.warp_env import SIM_DTYPE, WarpJacoEnv


class WarpDoorEnv(WarpJacoEnv):
    """Open the door towards the robot, on MuJoCo Warp; see the module docstring and :class:`envs.door_env.DoorEnv`.

    Args:
        num_envs: ``N``.
        **kwargs: :class:`envs.warp_env.WarpJacoEnv`'s (device, dtype, seed, …) and :class:`~envs.door_env.DoorEnv`'s
            (reward_config, substeps, max_ticks, robot, …).
    """

    host_class = DoorEnv

    def __init__(self, num_envs: int = 1, *, eval_obstacles: bool = False, **kwargs) -> None:
        if eval_obstacles:
            raise ValueError("'eval_obstacles': the door task's evaluation scenes are on the MuJoCo C env (envs.DoorEnv) only")
        super().__init__(num_envs, **kwargs)

    def _setup_task(self) -> None:
        model = self.model
        self.reward_config = self.host.reward_config
        handle = int(model.sensor(SENSOR_HANDLE_POS).adr[0])
        self._handle_pos = slice(handle, handle + 3)
        self._hinge_pos = int(model.sensor(SENSOR_HINGE_POS).adr[0])
        self._hinge_vel = int(model.sensor(SENSOR_HINGE_VEL).adr[0])
        joint = model.joint("door_hinge")
        self._hinge_qpos, self._hinge_dof = int(joint.qposadr[0]), int(joint.dofadr[0])

    @property
    def handle_position(self) -> torch.Tensor:
        """``[N, 3]`` the handle site (m, world)."""
        return self.sim.sensordata[:, self._handle_pos]

    @property
    def hinge_angle(self) -> torch.Tensor:
        """``[N]`` the hinge angle θ (rad, 0 closed)."""
        return self.sim.sensordata[:, self._hinge_pos]

    @property
    def hinge_velocity(self) -> torch.Tensor:
        """``[N]`` the hinge velocity θ̇ (rad/s)."""
        return self.sim.sensordata[:, self._hinge_vel]

    def _reset_task(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        qpos[:, self._hinge_qpos] = 0.0  # closed, at rest
        qvel[:, self._hinge_dof] = 0.0
        self.sphere_mask[ids] = 0.0

    def set_hinge(self, env_ids: Sequence[int] | torch.Tensor, angle: torch.Tensor, velocity: torch.Tensor) -> None:
        """Put the doors of ``env_ids`` at hinge angle ``angle [k]`` (rad) and velocity ``velocity [k]`` (rad/s), then
        recompute the derived quantities; the episode goes on."""
        ids, qpos, qvel = self._editable_state(env_ids)
        qpos[:, self._hinge_qpos] = torch.as_tensor(angle, dtype=SIM_DTYPE, device=self.device)
        qvel[:, self._hinge_dof] = torch.as_tensor(velocity, dtype=SIM_DTYPE, device=self.device)
        self.sim.set_state(qpos, qvel, ids)

    # ---- reward, observation, planes ------------------------------------------------------------
    def _task_step(self) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.reward_config
        angle, velocity = self.hinge_angle, self.hinge_velocity
        success = (angle >= c.open_angle) & (velocity.abs() < c.still_speed)
        target = self.handle_position
        if c.reach_depth:  # the grip's centre moved towards the panel along its turning normal (envs.door.reach_target)
            normal = torch.stack([torch.cos(angle), torch.sin(angle), torch.zeros_like(angle)], dim=-1)
            target = target + c.reach_depth * normal
        distance = (self.ee_position - target).norm(dim=-1)
        dense = c.reach * (1.0 - torch.tanh(c.reach_scale * distance)) + c.progress * (angle / c.open_angle).clamp(0.0, 1.0)
        dense = dense - c.speed * velocity.abs()
        # dense terms per tick = per agent step / T (as the C env); the success bonus once
        return dense / self.ticks_per_agent_step + c.success * success.to(SIM_DTYPE), success

    def _observation(self) -> torch.Tensor:
        d = self.sim.sensordata
        ee = self.ee_block()
        quat = torch.where(ee[:, 3:4] < 0, -ee[:, 3:7], ee[:, 3:7])  # q and −q are one rotation: w ≥ 0
        return torch.cat([ee[:, 0:3], quat, ee[:, 7:13], self.handle_position, d[:, self._hinge_pos, None], d[:, self._hinge_vel, None]], 1)

    def _update_planes(self) -> None:
        angle = self.hinge_angle
        self.plane_normals[:, 1, 0] = -torch.cos(angle)
        self.plane_normals[:, 1, 1] = -torch.sin(angle)
        # the panel turns about the vertical hinge line, on which its plane point lies (door.door_planes_from_angle)
        self.plane_angular_velocities[:, 1, 2] = self.hinge_velocity
