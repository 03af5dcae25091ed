"""Door opening (paper §IV-A-2, VICES door task) as a batched TorchRL env: :class:`DoorEnv`.

The scene, reward, observation and obstacle sampler are those of :mod:`envs.door`; this module wires
them into :class:`~envs.base.JacoBatchedEnv`:

* scene: :func:`envs.door.add_door_task` (pedestal, table, hinged door with a T handle) on the base
  env's robot / floor / lights / obstacle slots; the robot base sits at :data:`envs.workcell.BASE_POS`
  on the pedestal (the default ``base_pos``; the sampler's geometry assumes it);
* observation ``[N, 18]``: :func:`envs.door.door_observation` (layout :data:`envs.door.DOOR_OBS_LAYOUT`):
  EE position, quaternion (w x y z, sign fixed to ``w ≥ 0``: ``q`` and ``−q`` are one rotation),
  linear and angular velocity, handle position, hinge angle and velocity — read from sensors, so
  they are part of the per-tick gather;
* reward, per control tick: the dense terms of :func:`envs.door.door_reward` of the new state
  (``reward_config``, default :class:`envs.door.DoorReward`) divided by ``ticks_per_agent_step`` (so an
  agent step's summed reward has VICES's per-step scale at any control rate), the success bonus
  once, plus the base env's safety penalties; success (the door open and still,
  :func:`envs.door.door_success`) terminates the episode;
* allowed contacts: the hand (:data:`envs.workcell.HAND_GEOMS`) on the door panel, stem and grip
  (:data:`envs.door.DOOR_TASK_GEOMS`); every other robot contact (table, pedestal, door post,
  obstacles, self) is a collision;
* RMP planes (``P = 2``, both masked in): slot 0 the table top, slot 1 the panel's front face,
  rewritten after every tick from the hinge angle (:func:`envs.door.door_planes_from_angle`).

Evaluation variant (``eval_obstacles=True``): the scene's spheres (``scene``, :class:`envs.scene_spec.SceneSpec`;
the paper's: 2 of radius 5 cm) per episode from :func:`envs.door.sample_door_obstacles` (``self.rngs[i]``; mask 1),
in the scene's volume (default :data:`envs.door.DOOR_OBSTACLE_VOLUME`).  Training variant: parked, mask 0.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from envs import door, scene, workcell
from envs.base import JacoBatchedEnv

#: Sensors the door task adds (after the robot's), consecutive: handle position, hinge angle, hinge velocity.
SENSOR_HANDLE_POS = "door_handle_pos"
SENSOR_HINGE_POS = "door_hinge_pos"
SENSOR_HINGE_VEL = "door_hinge_vel"


class DoorEnv(JacoBatchedEnv):
    """Open the door towards the robot to ``open_angle``; see the module docstring.

    Args:
        num_envs: ``N``.
        eval_obstacles: the scene's random spheres per episode (evaluation scenes) instead of parking them.
        reward_config: the reward weights (:class:`envs.door.DoorReward`).
        reach_depth: the reach target's depth behind the grip, m (:attr:`envs.door.DoorReward.reach_depth`; ``None``:
            that of ``reward_config``).  A scalar, so that ``task.env_kwargs.reach_depth=0.05`` sets it from the
            command line.
        scene: the obstacle spheres (:class:`envs.scene_spec.SceneSpec`, default the paper's 2 static 5 cm spheres).
        **kwargs: :class:`~envs.base.JacoBatchedEnv` options (substeps, max_ticks, seed, …);
            ``base_pos`` defaults to :data:`envs.workcell.BASE_POS`.
    """

    n_spheres = workcell.N_OBSTACLE_SLOTS  # the paper scene's; an instance's is its scene's
    n_planes = 2
    observation_size = door.DOOR_OBS_DIM

    def __init__(
        self,
        num_envs: int = 1,
        *,
        eval_obstacles: bool = False,
        reward_config: door.DoorReward | None = None,
        reach_depth: float | None = None,
        **kwargs,
    ) -> None:
        self.eval_obstacles = eval_obstacles
        config = reward_config if reward_config is not None else door.DoorReward()
        if reach_depth is not None:
            config = dataclasses.replace(config, reach_depth=float(reach_depth))
        self.reward_config = config
        kwargs.setdefault("base_pos", tuple(workcell.BASE_POS))
        super().__init__(num_envs, **kwargs)

    # ---- scene ----------------------------------------------------------------------------------
    def _build_task_scene(self, spec: mujoco.MjSpec) -> None:
        door.add_door_task(spec)
        site, joint = mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_JOINT
        spec.add_sensor(name=SENSOR_HANDLE_POS, type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=site, objname="handle_site")
        spec.add_sensor(name=SENSOR_HINGE_POS, type=mujoco.mjtSensor.mjSENS_JOINTPOS, objtype=joint, objname="door_hinge")
        spec.add_sensor(name=SENSOR_HINGE_VEL, type=mujoco.mjtSensor.mjSENS_JOINTVEL, objtype=joint, objname="door_hinge")

    def _allowed_contact_pairs(self) -> list[tuple[str, str]]:
        return [(h, t) for h in sorted(workcell.HAND_GEOMS) for t in sorted(door.DOOR_TASK_GEOMS)]

    def _setup_task(self) -> None:
        model = self.model
        start = int(model.sensor(scene.SENSOR_EE_POS).adr[0])
        self._ee_block = self._gather[:, start : start + 13]
        task = int(model.sensor(SENSOR_HANDLE_POS).adr[0])
        self._task_block = self._gather[:, task : task + 5]
        if not np.shares_memory(self._ee_block[:, 10:13], self.arm.ee_angvel) or int(model.sensor(SENSOR_HINGE_VEL).adr[0]) != task + 4:
            raise AssertionError("EE and door sensors must be consecutive blocks")
        self.handle_position = self._task_block[:, 0:3]
        self.hinge_angle = self._task_block[:, 3]
        self.hinge_velocity = self._task_block[:, 4]
        self._hinge_qpos = int(model.jnt_qposadr[model.joint("door_hinge").id])
        self._hinge_dof = int(model.jnt_dofadr[model.joint("door_hinge").id])
        points, normals = door.door_planes_from_angle(np.zeros(self.num_envs))
        self.plane_points[:] = points
        self.plane_normals[:] = normals
        self.plane_mask[:] = 1.0
        self.plane_hand_contact[:, 1] = 1.0  # the hand may touch the panel (its door contacts are allowed pairs)
        # the scene's sampling: the compiled geoms' radii, its volume and clearance (or the door's own)
        volume = self.scene.volume_or(door.DOOR_OBSTACLE_VOLUME)
        self._sampling = (self._sphere_radius, volume, self.scene.clearance_or(workcell.OBSTACLE_CLEARANCE))

    # ---- randomisation --------------------------------------------------------------------------
    def _reset_task(self, env_ids: np.ndarray) -> None:
        for i in env_ids:
            d = self.datas[i]
            d.qpos[self._hinge_qpos] = 0.0  # closed, at rest (mj_resetData did it; explicit for clarity)
            d.qvel[self._hinge_dof] = 0.0
            if self.eval_obstacles:
                self.sphere_centers[i] = door.sample_door_obstacles(self.rngs[i], self.n_spheres, *self._sampling, robot=self.robot)
                self.sphere_mask[i] = 1.0
            else:
                self.sphere_mask[i] = 0.0

    # ---- reward, observation, planes --------------------------------------------------------------
    def handle_distance(self) -> np.ndarray:
        """``[N]`` distance (m) end-effector site → the reach target (``handle_site``, the grip's centre, moved
        ``reward_config.reach_depth`` towards the panel: :func:`envs.door.reach_target`)."""
        target = door.reach_target(self.handle_position, self.hinge_angle, self.reward_config.reach_depth)
        diff = self.arm.ee_position - target
        return np.sqrt(np.einsum("ni,ni->n", diff, diff))

    def _task_step(self) -> tuple[np.ndarray, np.ndarray]:
        angle, velocity = self.hinge_angle, self.hinge_velocity
        success = door.door_success(angle, velocity, self.reward_config)
        reward = door.door_reward(angle, velocity, self.handle_distance(), self.reward_config)
        # dense terms per tick = per agent step / T (as the trajectory task); the success bonus once
        bonus = self.reward_config.success * success
        return (reward - bonus) / self.ticks_per_agent_step + bonus, success

    def _write_observation(self, out: np.ndarray) -> None:
        out[:, 0:13] = self._ee_block
        # q and −q are one rotation: keep w ≥ 0, so the observation stays continuous near the identity
        out[:, 3:7] *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
        out[:, 13:18] = self._task_block

    def _update_planes(self) -> bool:
        angle = self.hinge_angle
        self.plane_normals[:, 1, 0] = -np.cos(angle)
        self.plane_normals[:, 1, 1] = -np.sin(angle)
        # the panel turns about the vertical hinge line, on which its plane point lies (door.door_planes_from_angle)
        self.plane_angular_velocities[:, 1, 2] = self.hinge_velocity
        return True
