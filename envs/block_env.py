"""Block pushing (paper §IV-A-3) as a batched TorchRL env: :class:`BlockEnv`.

The scene, reward, observation and samplers are those of :mod:`envs.block`; this module wires them
into :class:`~envs.base.JacoBatchedEnv`:

* scene: :func:`envs.block.add_block_task` (pedestal, table, 5 cm cube on a free joint, goal marker)
  on the base env's robot / floor / lights / obstacle slots; the robot base sits at
  :data:`envs.workcell.BASE_POS` on the pedestal (the default ``base_pos``; the samplers assume it);
* per episode (``self.rngs[i]``): block start and goal from :func:`envs.block.sample_block_task`
  (:func:`envs.block.set_block_task` puts them in the env's ``MjData``);
* observation ``[N, 13]``: :func:`envs.block.block_observation` (layout :data:`envs.block.BLOCK_OBS_LAYOUT`):
  EE position, quaternion (w x y z, sign fixed to ``w ≥ 0``: ``q`` and ``−q`` are one rotation),
  block − EE and goal − block (``[N, 16]`` with ``observe_joint_limits``: the limited joints' distances to their
  limits after them);
* reward, per control tick: :func:`envs.block.block_reward` (paper eq. 7, weights ``reward_config``,
  default :class:`envs.block.BlockReward`) of the new state divided by ``ticks_per_agent_step`` (an
  agent step sums to eq. 7's per-step value), the optional progress and joint-band terms, plus the base env's
  safety penalties;
  success (block centre within :data:`envs.block.GOAL_TOLERANCE` of the goal) terminates the episode
  (``terminate_on_success=False``: it runs on to the time limit, as the paper's);
* allowed contacts: the hand (:data:`envs.workcell.HAND_GEOMS`) on the block (:data:`envs.block.BLOCK_TASK_GEOMS`);
  every other robot contact (table, pedestal, obstacles, self) is a collision;
* RMP plane (``P = 1``, masked in): the table top (:func:`envs.block.block_planes`).

Evaluation variant (``eval_obstacles=True``): the scene's spheres (``scene``, :class:`envs.scene_spec.SceneSpec`;
the paper's: 2 of radius 5 cm) per episode from :func:`envs.block.sample_block_obstacles` for that episode's block
and goal (mask 1), in the scene's volume (default :func:`envs.block.block_obstacle_volume`).
Training variant: parked, mask 0.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import mujoco
import numpy as np

from envs import block, scene, workcell
from envs.base import JacoBatchedEnv
from envs.safety import joint_limit_distances

#: Sensor the block task adds (after the robot's): the block centre (``block_site``), world frame.
SENSOR_BLOCK_POS = "block_pos"


class BlockEnv(JacoBatchedEnv):
    """Push a 5 cm cube to a goal on the table; see the module docstring.

    Args:
        num_envs: ``N``.
        eval_obstacles: the scene's random spheres per episode (evaluation scenes) instead of parking them.
        reward_config: the eq. 7 weights (:class:`envs.block.BlockReward`, validated).
        scene: the obstacle spheres (:class:`envs.scene_spec.SceneSpec`, default the paper's 2 static 5 cm spheres).
        h2c_scale: the hand → cube term's scale, 1/m (:attr:`envs.block.BlockReward.h2c_scale`; ``None``: that of
            ``reward_config``).  A scalar, so that ``task.env_kwargs.h2c_scale=5`` sets it from the command line.
        c2g_scale: the cube → goal term's scale, 1/m (:attr:`envs.block.BlockReward.c2g_scale`; ``None``: that of
            ``reward_config``), set as ``task.env_kwargs.c2g_scale=5``.
        c2g_progress: reward per metre of the block's progress towards the goal
            (:attr:`envs.block.BlockReward.c2g_progress`; ``None``: that of ``reward_config``).
        joint_band_penalty: the joint-band charge per agent step (:attr:`envs.block.BlockReward.joint_band_penalty`;
            ``None``: that of ``reward_config``), set as ``task.env_kwargs.joint_band_penalty=4``.
        joint_band: that band's width, rad (:attr:`envs.block.BlockReward.joint_band`; ``None``: that of ``reward_config``).
        terminate_on_success: end the episode when the block reaches the goal (default).  ``False`` keeps it
            running to the time limit, as the paper's episodes (only collisions and joint-limit events end them):
            with no success bonus, ending there forfeits the reward of holding the block at the goal.
        observe_joint_limits: a task option, off by default: the observation gains one entry per limited joint (the
            Jaco's 2, 4 and 6), its distance to the nearer limit (rad), after the 13 of
            :data:`envs.block.BLOCK_OBS_LAYOUT`.  The paper's observation holds no joint angle, so a policy cannot
            see a wrist bent to its stop, where the RMP tree's joint-limit leaf brakes the push.
        **kwargs: :class:`~envs.base.JacoBatchedEnv` options (substeps, max_ticks, seed, …);
            ``base_pos`` defaults to :data:`envs.workcell.BASE_POS`.
    """

    n_spheres = workcell.N_OBSTACLE_SLOTS  # the paper scene's; an instance's is its scene's
    n_planes = 1

    @property
    def observation_size(self) -> int:
        """13, plus the robot's limited joints with ``observe_joint_limits`` (read once the base env has its robot)."""
        extra = int(np.count_nonzero(self.robot.limited)) if self.observe_joint_limits else 0
        return block.BLOCK_OBS_DIM + extra

    def __init__(
        self,
        num_envs: int = 1,
        *,
        eval_obstacles: bool = False,
        reward_config: block.BlockReward | None = None,
        h2c_scale: float | None = None,
        c2g_scale: float | None = None,
        c2g_progress: float | None = None,
        joint_band_penalty: float | None = None,
        joint_band: float | None = None,
        terminate_on_success: bool = True,
        observe_joint_limits: bool = False,
        **kwargs,
    ) -> None:
        if not isinstance(observe_joint_limits, bool):
            raise ValueError(f"BlockEnv 'observe_joint_limits' must be true or false, got {observe_joint_limits!r}")
        self.observe_joint_limits = observe_joint_limits
        self.eval_obstacles = eval_obstacles
        config = reward_config if reward_config is not None else block.BlockReward()
        if h2c_scale is not None:
            config = dataclasses.replace(config, h2c_scale=float(h2c_scale))
        if c2g_scale is not None:
            config = dataclasses.replace(config, c2g_scale=float(c2g_scale))
        for name, value in (("c2g_progress", c2g_progress), ("joint_band_penalty", joint_band_penalty), ("joint_band", joint_band)):
            if value is not None:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError(f"BlockEnv '{name}' must be a number, got {value!r}")
                config = dataclasses.replace(config, **{name: float(value)})
        self.reward_config = config
        self.terminate_on_success = bool(terminate_on_success)
        kwargs.setdefault("base_pos", tuple(workcell.BASE_POS))
        super().__init__(num_envs, **kwargs)

    # ---- scene ----------------------------------------------------------------------------------
    def _build_task_scene(self, spec: mujoco.MjSpec) -> None:
        block.add_block_task(spec)
        spec.add_sensor(
            name=SENSOR_BLOCK_POS, type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="block_site"
        )

    def _allowed_contact_pairs(self) -> list[tuple[str, str]]:
        return [(h, t) for h in sorted(workcell.HAND_GEOMS) for t in sorted(block.BLOCK_TASK_GEOMS)]

    def _setup_task(self) -> None:
        model = self.model
        start = int(model.sensor(scene.SENSOR_EE_POS).adr[0])
        self._ee_block = self._gather[:, start : start + 7]
        if not np.shares_memory(self._ee_block[:, 3:7], self.arm.ee_quat):
            raise AssertionError("EE position and quaternion sensors must be consecutive")
        self.block_position = self.sensor(SENSOR_BLOCK_POS)
        self.block_start = np.zeros((self.num_envs, 3))
        self.goal_position = np.zeros((self.num_envs, 3))
        self._last_c2g = np.zeros(self.num_envs)  # the previous tick's block → goal distance (progress term), m
        points, normals = block.block_planes()
        self.plane_points[:] = points
        self.plane_normals[:] = normals
        self.plane_mask[:] = 1.0
        # the scene's sampling: the compiled geoms' radii, its volume (None: the block's own) and clearance
        volume = None if self.scene.volume is None else self.scene.volume_or(block.BLOCK_OBSTACLE_VOLUME)
        self._sampling = (self._sphere_radius, volume, self.scene.clearance_or(workcell.OBSTACLE_CLEARANCE))

    def set_task(self, env_ids: Sequence[int] | np.ndarray, block_pos: np.ndarray, goal_pos: np.ndarray) -> None:
        """Put the block of ``env_ids`` at rest at ``block_pos [k, 3]`` and the goal at ``goal_pos [k, 3]``
        (world, m; e.g. a hand-made scene), then recompute those envs' state and outputs.  Obstacles stay."""
        ids = np.asarray(env_ids, dtype=int).reshape(-1)
        block_pos = np.asarray(block_pos, dtype=np.float64).reshape(len(ids), 3)
        goal_pos = np.asarray(goal_pos, dtype=np.float64).reshape(len(ids), 3)
        for row, i in enumerate(ids):
            self._place_task(int(i), block_pos[row], goal_pos[row])
        self.refresh(ids)

    def _place_task(self, i: int, start: np.ndarray, goal: np.ndarray) -> None:
        block.set_block_task(self.model, self.datas[i], start, goal)
        self.block_start[i] = start
        self.goal_position[i] = goal
        self._last_c2g[i] = np.linalg.norm(np.asarray(goal, dtype=np.float64) - start)

    # ---- randomisation --------------------------------------------------------------------------
    def _reset_task(self, env_ids: np.ndarray) -> None:
        for i in env_ids:
            rng = self.rngs[i]
            start, goal = block.sample_block_task(rng)
            self._place_task(int(i), start, goal)
            if self.eval_obstacles:
                self.sphere_centers[i] = block.sample_block_obstacles(rng, start, goal, self.n_spheres, *self._sampling, robot=self.robot)
                self.sphere_mask[i] = 1.0
            else:
                self.sphere_mask[i] = 0.0

    # ---- reward and observation -----------------------------------------------------------------
    def distances(self) -> tuple[np.ndarray, np.ndarray]:
        """``d_h2c [N]`` (EE site → block centre) and ``d_c2g [N]`` (block centre → goal), m."""
        h2c = self.block_position - self.arm.ee_position
        c2g = self.goal_position - self.block_position
        return np.sqrt(np.einsum("ni,ni->n", h2c, h2c)), np.sqrt(np.einsum("ni,ni->n", c2g, c2g))

    def _task_step(self) -> tuple[np.ndarray, np.ndarray]:
        d_h2c, d_c2g = self.distances()
        c = self.reward_config
        # per tick = per agent step / T, as the trajectory task: an agent step sums to paper eq. 7
        reward = block.block_reward(d_h2c, d_c2g, c.r_h2c, c.r_c2g, c.scale, c.h2c_scale, c.c2g_scale) / self.ticks_per_agent_step
        if c.c2g_progress:
            reward = reward + c.c2g_progress * (self._last_c2g - d_c2g)
        if c.joint_band_penalty:
            depth = block.joint_band_charge(joint_limit_distances(self.arm.q, self.robot), c.joint_band)
            reward = reward - c.joint_band_penalty * depth / self.ticks_per_agent_step
        self._last_c2g[:] = d_c2g
        success = block.block_success(d_c2g) if self.terminate_on_success else np.zeros(self.num_envs, dtype=bool)
        return reward, success

    def _write_observation(self, out: np.ndarray) -> None:
        out[:, 0:7] = self._ee_block
        # q and −q are one rotation: keep w ≥ 0, so the observation stays continuous near the identity
        out[:, 3:7] *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
        out[:, 7:10] = self.block_position - self.arm.ee_position
        out[:, 10:13] = self.goal_position - self.block_position
        if self.observe_joint_limits:
            out[:, 13:] = joint_limit_distances(self.arm.q, self.robot)
