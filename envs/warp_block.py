"""Block pushing on MuJoCo Warp: :class:`WarpBlockEnv`, the batched-torch twin of :class:`envs.block_env.BlockEnv`
(training scenes: the spheres parked).

Same work cell, free-jointed cube, observation ``[N, 13]`` (EE position, quaternion with ``w ≥ 0``, block − EE,
goal − block; ``[N, 16]`` with ``observe_joint_limits``), per-tick reward (paper eq. 7 over ``ticks_per_agent_step``,
the ``h2c_scale``, ``c2g_scale``, ``c2g_progress`` and ``joint_band_penalty`` options), success
(the block within :data:`envs.block.GOAL_TOLERANCE` of the goal; ``terminate_on_success``), allowed contacts (hand on
block) and table plane as the C env; see :mod:`envs.block_env`.  The block's start is uniform in
:data:`envs.block.BLOCK_START_REGION` and the goal at a distance uniform in :data:`envs.block.GOAL_DISTANCE` in a
uniform direction, redrawn until it lies in :data:`envs.block.GOAL_REGION`: the C sampler's law, vectorised over a
batch of :data:`CANDIDATES` candidates per world and draw.

The evaluation scenes (``eval_obstacles=True``) are not on this backend (the evaluation protocol runs on the C env):
asking for them raises naming ``'eval_obstacles'``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from envs import block
from envs.block_env import SENSOR_BLOCK_POS, BlockEnv
from envs.warp_env import SIM_DTYPE, WarpJacoEnv

#: Candidate (start, goal) pairs per world and draw; a draw whose candidates all put the goal outside the goal region
#: is drawn again.
CANDIDATES = 16


class WarpBlockEnv(WarpJacoEnv):
    """Push a 5 cm cube to a goal on the table, on MuJoCo Warp; see the module docstring and :class:`envs.block_env.BlockEnv`.

    Args:
        num_envs: ``N``.
        **kwargs: :class:`envs.warp_env.WarpJacoEnv`'s (device, dtype, seed, …) and :class:`~envs.block_env.BlockEnv`'s
            (reward_config, h2c_scale, c2g_scale, terminate_on_success, substeps, max_ticks, robot, …).
    """

    host_class = BlockEnv
    MAX_DRAWS = 1000

    def __init__(self, num_envs: int = 1, *, eval_obstacles: bool = False, **kwargs) -> None:
        if eval_obstacles:
            raise ValueError("'eval_obstacles': the block task's evaluation scenes are on the MuJoCo C env (envs.BlockEnv) only")
        super().__init__(num_envs, **kwargs)

    def _setup_task(self) -> None:
        host, n, dev, model = self.host, self.num_envs, self.device, self.model
        self.reward_config, self.terminate_on_success = host.reward_config, host.terminate_on_success
        config = self.reward_config
        block.validate_block_weights(config.r_h2c, config.r_c2g, config.scale)
        self._h2c_scale, self._c2g_scale = config.hand_scale, config.goal_scale
        start = int(model.sensor(SENSOR_BLOCK_POS).adr[0])
        self._block_pos = slice(start, start + 3)
        joint = model.joint("block_joint")
        self._block_qpos, self._block_qvel = int(joint.qposadr[0]), int(joint.dofadr[0])
        self._goal_mocap = int(model.body_mocapid[model.body("goal").id])
        self.block_start = torch.zeros(n, 3, dtype=SIM_DTYPE, device=dev)
        self.goal_position = torch.zeros(n, 3, dtype=SIM_DTYPE, device=dev)
        self._last_c2g = torch.zeros(n, dtype=SIM_DTYPE, device=dev)  # the previous tick's d_c2g (progress term), m
        # the limited joints' own limits (the safety monitor's bounds sit a margin inside them)
        lower, upper = (torch.as_tensor(b, dtype=SIM_DTYPE) for b in (self.robot.joint_lower, self.robot.joint_upper))
        limited = self._limited.cpu()
        self._joint_lower, self._joint_upper = lower[limited].to(dev), upper[limited].to(dev)

    @property
    def block_position(self) -> torch.Tensor:
        """``[N, 3]`` the block centre (m, world)."""
        return self.sim.sensordata[:, self._block_pos]

    # ---- scenes ---------------------------------------------------------------------------------
    def _sample_tasks(self, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(start, goal) [k, 3]`` each (world, m, at the block's resting height)."""
        x0, x1, y0, y1 = block.BLOCK_START_REGION
        gx0, gx1, gy0, gy1 = block.GOAL_REGION
        d0, d1 = block.GOAL_DISTANCE
        start = torch.zeros(k, 3, dtype=SIM_DTYPE, device=self.device)
        goal = torch.zeros_like(start)
        todo = torch.arange(k, device=self.device)
        for _ in range(self.MAX_DRAWS):
            u = torch.rand(len(todo), CANDIDATES, 4, generator=self.generator, device=self.device, dtype=SIM_DTYPE)
            s = torch.stack([x0 + (x1 - x0) * u[..., 0], y0 + (y1 - y0) * u[..., 1], torch.full_like(u[..., 0], block.BLOCK_Z)], -1)
            dist, phi = d0 + (d1 - d0) * u[..., 2], -math.pi + 2.0 * math.pi * u[..., 3]
            g = s + torch.stack([dist * torch.cos(phi), dist * torch.sin(phi), torch.zeros_like(phi)], -1)
            inside = (g[..., 0] >= gx0) & (g[..., 0] <= gx1) & (g[..., 1] >= gy0) & (g[..., 1] <= gy1)
            index, ok = inside.to(torch.uint8).argmax(1), inside.any(1)
            rows = torch.arange(len(todo), device=self.device)
            start[todo], goal[todo] = s[rows, index], g[rows, index]
            todo = todo[~ok]
            if len(todo) == 0:
                return start, goal
        raise RuntimeError("WarpBlockEnv: no goal inside GOAL_REGION; check the regions")

    def _reset_task(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        start, goal = self._sample_tasks(len(ids))
        self._place_task(ids, start, goal, qpos, qvel)
        self.sphere_mask[ids] = 0.0

    def _place_task(self, ids: torch.Tensor, start: torch.Tensor, goal: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """The block of ``ids`` at rest at ``start`` (unrotated) in the new state ``qpos`` / ``qvel``, the goal at ``goal``."""
        unrotated = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=SIM_DTYPE, device=self.device)
        qpos[:, self._block_qpos : self._block_qpos + 3] = start
        qpos[:, self._block_qpos + 3 : self._block_qpos + 7] = unrotated
        qvel[:, self._block_qvel : self._block_qvel + 6] = 0.0
        self.sim.mocap_pos[ids, self._goal_mocap] = goal
        self.block_start[ids], self.goal_position[ids] = start, goal
        self._last_c2g[ids] = (goal - start).norm(dim=-1)

    def set_task(self, env_ids: Sequence[int] | torch.Tensor, block_pos: torch.Tensor, goal_pos: torch.Tensor) -> None:
        """Put the block of ``env_ids`` at rest at ``block_pos [k, 3]`` and the goal at ``goal_pos [k, 3]`` (world, m),
        then recompute the derived quantities (the C env's :meth:`~envs.block_env.BlockEnv.set_task`)."""
        ids, qpos, qvel = self._editable_state(env_ids)
        start = torch.as_tensor(block_pos, dtype=SIM_DTYPE, device=self.device).reshape(len(ids), 3)
        goal = torch.as_tensor(goal_pos, dtype=SIM_DTYPE, device=self.device).reshape(len(ids), 3)
        self._place_task(ids, start, goal, qpos, qvel)
        self.sim.set_state(qpos, qvel, ids)

    # ---- reward and observation -----------------------------------------------------------------
    def distances(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``d_h2c [N]`` (EE site → block centre) and ``d_c2g [N]`` (block centre → goal), m."""
        return (self.block_position - self.ee_position).norm(dim=-1), (self.goal_position - self.block_position).norm(dim=-1)

    def _task_step(self) -> tuple[torch.Tensor, torch.Tensor]:
        d_h2c, d_c2g = self.distances()
        c = self.reward_config
        reward = c.r_h2c * (1.0 - torch.tanh(self._h2c_scale * d_h2c)) + c.r_c2g * (1.0 - torch.tanh(self._c2g_scale * d_c2g))
        reward = reward / self.ticks_per_agent_step
        if c.c2g_progress:
            reward = reward + c.c2g_progress * (self._last_c2g - d_c2g)
        if c.joint_band_penalty:  # the C env's joint-band charge, on the device
            depth = block.joint_band_charge(self._joint_distances(), c.joint_band)
            reward = reward - c.joint_band_penalty * depth / self.ticks_per_agent_step
        self._last_c2g.copy_(d_c2g)
        success = d_c2g < block.GOAL_TOLERANCE
        if not self.terminate_on_success:
            success = torch.zeros_like(success)
        return reward, success

    def _observation(self) -> torch.Tensor:
        d = self.sim.sensordata
        quat = d[:, self._ee_quat]
        quat = torch.where(quat[:, :1] < 0, -quat, quat)  # q and −q are one rotation: w ≥ 0, as the C env
        ee, cube = self.ee_position, self.block_position
        parts = [ee, quat, cube - ee, self.goal_position - cube]
        if self.host.observe_joint_limits:  # the limited joints' distances to the nearer limit, as the C env
            parts.append(self._joint_distances())
        return torch.cat(parts, dim=1)

    def _joint_distances(self) -> torch.Tensor:
        """``[N, L]`` the limited joints' distances to their nearer limit, rad (:func:`envs.safety.joint_limit_distances`)."""
        angles = self.q[:, self._limited]
        return torch.minimum(angles - self._joint_lower, self._joint_upper - angles)
