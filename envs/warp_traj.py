"""Trajectory following on MuJoCo Warp: :class:`WarpTrajFollowEnv`, the batched-torch twin of
:class:`envs.traj_env.TrajFollowEnv`.

Same scene, observation (``[N, 29]``, or 32 with ``target_offset``), reward (the dense term per tick, +100 per
reached via point, the completion bonus, the ``progress_reward`` option) and evaluation spheres as the C env; see
:mod:`envs.traj_env` for their definitions.  Here they are torch ops over all worlds on the simulator's device.

Sampling draws fixed batches of candidates per world and takes the first that meets the constraints (the C env's
rule, vectorised): ``CANDIDATES`` per via point, ``tries`` per sphere.  A world whose batch holds no valid candidate
is drawn again, up to ``MAX_SCENE_DRAWS`` times, then the reset raises as the C env's does.  The draws come from the
env's device generator, so the scenes of a seed differ from the C env's (which keeps one numpy stream per env).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from envs.traj import N_VIA
from envs.traj_env import TrajFollowEnv
from envs.warp_env import SIM_DTYPE, WarpJacoEnv

#: Candidates per via point and draw (a candidate is refused only within ``min_via_separation`` of its predecessor: with
#: the default box and 10 cm, a batch of 16 holds no valid one with probability below 1e-18).
CANDIDATES = 16


def segment_distance(points: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``[..., G]`` distances (m) from points ``[..., 3]`` to the segments ``a → b`` (``[G, 3]`` each)."""
    ab = b - a
    t = ((points[..., None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-12)
    closest = a + t.clamp(0.0, 1.0)[..., None] * ab
    return (points[..., None, :] - closest).norm(dim=-1)


def first_valid(valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(index [k], found [k])``: the first True of each row of ``valid [k, K]`` (0 where there is none)."""
    return valid.to(torch.uint8).argmax(dim=1), valid.any(dim=1)


class WarpTrajFollowEnv(WarpJacoEnv):
    """Visit 4 random via points in order, on MuJoCo Warp; see the module docstring and :class:`envs.traj_env.TrajFollowEnv`.

    Args:
        num_envs: ``N``.
        sphere_tries: candidates per evaluation sphere and draw (the C env's 64).
        **kwargs: :class:`envs.warp_env.WarpJacoEnv`'s (device, dtype, seed, …) and :class:`~envs.traj_env.TrajFollowEnv`'s
            (eval_obstacles, via box, reward constants, task options, substeps, max_ticks, scene, robot, …).
    """

    host_class = TrajFollowEnv
    MAX_SCENE_DRAWS = TrajFollowEnv.MAX_SCENE_DRAWS

    def __init__(self, num_envs: int = 1, *, sphere_tries: int = 64, **kwargs) -> None:
        self.sphere_tries = int(sphere_tries)
        super().__init__(num_envs, **kwargs)

    def _setup_task(self) -> None:
        host, n, dev = self.host, self.num_envs, self.device

        def const(array) -> torch.Tensor:
            return torch.as_tensor(array, dtype=SIM_DTYPE, device=dev)

        for name in ("eval_obstacles", "progress_reward", "target_offset", "reach_threshold", "reach_reward"):
            setattr(self, name, getattr(host, name))
        for name in ("dense_scale", "dense_gain", "completion_bonus", "min_via_separation", "obstacle_margin"):
            setattr(self, name, getattr(host, name))
        self._via_low, self._via_high = const(host.via_low), const(host.via_high)
        self._home_ee = const(host._home_ee)
        self._arm_a, self._arm_b, self._arm_radius = const(host._arm_a), const(host._arm_b), const(host._arm_radius)
        self._sphere_box = const(host._sphere_box)
        self._arm_clearance = float(host.scene.clearance_or(host.arm_clearance))
        self._sphere_clearance = float(host.scene.clearance_or(0.0))
        self._via_mocap = torch.as_tensor(host._via_mocap, dtype=torch.int64, device=dev)
        self.via_points = torch.zeros(n, N_VIA, 3, dtype=SIM_DTYPE, device=dev)
        self.visited = torch.zeros(n, N_VIA, dtype=torch.bool, device=dev)
        self.current = torch.zeros(n, dtype=torch.int64, device=dev)
        self.finished = torch.zeros(n, dtype=torch.bool, device=dev)

    # ---- scenes ---------------------------------------------------------------------------------
    def _uniform(self, k: int, m: int, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        """``[k, m, 3]`` points uniform in the box ``low … high`` (base frame), in the world frame."""
        u = torch.rand(k, m, 3, generator=self.generator, device=self.device, dtype=SIM_DTYPE)
        return self.base_position + (low + (high - low) * u) @ self.base_rotation.T

    def _sample_via_points(self, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``([k, 4, 3] via points (world), [k] found)``: each ``min_via_separation`` from its predecessor (the first: from
        the home EE), the first valid of :data:`CANDIDATES` candidates."""
        previous = self._home_ee.expand(k, 3)
        found = torch.ones(k, dtype=torch.bool, device=self.device)
        points = []
        rows = torch.arange(k, device=self.device)
        for _ in range(N_VIA):
            candidates = self._uniform(k, CANDIDATES, self._via_low, self._via_high)
            valid = ((candidates - previous[:, None]) ** 2).sum(-1) >= self.min_via_separation**2
            index, ok = first_valid(valid)
            found &= ok
            previous = candidates[rows, index]
            points.append(previous)
        return torch.stack(points, dim=1), found

    def _sample_spheres(self, via: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``([k, S, 3] centres (world), [k] found)``: the C env's constraints (:func:`envs.traj.sample_spheres`)."""
        k, s = via.shape[0], self.n_spheres
        rows = torch.arange(k, device=self.device)
        found = torch.ones(k, dtype=torch.bool, device=self.device)
        centers: list[torch.Tensor] = []
        radii = self._sphere_radius
        for j in range(s):
            radius = radii[j]
            candidates = self._uniform(k, self.sphere_tries, self._sphere_box[0], self._sphere_box[1])  # [k, T, 3]
            keep_out = radius + self.reach_threshold + self.obstacle_margin
            valid = ((candidates[:, :, None] - via[:, None]).norm(dim=-1) >= keep_out).all(-1)
            arm = segment_distance(candidates, self._arm_a, self._arm_b)
            valid &= (arm >= self._arm_radius + radius + self._arm_clearance).all(-1)
            for i, other in enumerate(centers):
                gap = radii[i] + radius + self._sphere_clearance
                valid &= (candidates - other[:, None]).norm(dim=-1) >= gap
            index, ok = first_valid(valid)
            found &= ok
            centers.append(candidates[rows, index])
        if not centers:
            return torch.zeros(k, 0, 3, dtype=SIM_DTYPE, device=self.device), found
        return torch.stack(centers, dim=1), found

    def _reset_task(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        k = len(ids)
        via = torch.zeros(k, N_VIA, 3, dtype=SIM_DTYPE, device=self.device)
        spheres = torch.zeros(k, self.n_spheres, 3, dtype=SIM_DTYPE, device=self.device)
        todo = torch.arange(k, device=self.device)
        for _ in range(self.MAX_SCENE_DRAWS):
            drawn, ok = self._sample_via_points(len(todo))
            if self.eval_obstacles:
                centers, fits = self._sample_spheres(drawn)
                ok &= fits
                spheres[todo] = centers
            via[todo] = drawn
            todo = todo[~ok]
            if len(todo) == 0:  # one host sync per draw
                break
        else:
            raise RuntimeError(
                f"WarpTrajFollowEnv: no room for the scene's {self.n_spheres} spheres (radii {self._sphere_radius.tolist()} m) "
                f"in {self.MAX_SCENE_DRAWS} draws of via points; check scene.spheres, scene.radius and scene.volume"
            )
        self.sphere_centers[ids] = spheres
        self.sphere_mask[ids] = 1.0 if self.eval_obstacles else 0.0
        self.set_via_points(ids, via)

    def set_via_points(self, env_ids: Sequence[int] | torch.Tensor, points: torch.Tensor, current: int = 0) -> None:
        """Replace the via points of ``env_ids`` (``points [k, 4, 3]``, m, world) with the first ``current`` of them
        counted as visited (the C env's :meth:`~envs.traj_env.TrajFollowEnv.set_via_points`)."""
        ids = torch.as_tensor(env_ids, dtype=torch.int64, device=self.device).reshape(-1)
        points = torch.as_tensor(points, dtype=SIM_DTYPE, device=self.device)
        self.via_points[ids] = points
        self.visited[ids] = torch.arange(N_VIA, device=self.device) < current
        self.current[ids] = current
        self.finished[ids] = current >= N_VIA
        rows = ids[:, None].expand(-1, N_VIA)
        self.sim.mocap_pos[rows, self._via_mocap[None].expand_as(rows)] = points  # the markers (visual only)

    # ---- reward and observation -----------------------------------------------------------------
    def target(self) -> torch.Tensor:
        """``[N, 3]`` the current via point (the last one once all are visited)."""
        rows = torch.arange(self.num_envs, device=self.device)
        return self.via_points[rows, self.current.clamp(max=N_VIA - 1)]

    def distance_to_current(self) -> torch.Tensor:
        """``[N]`` distance (m) from the end effector to the current via point."""
        return (self.ee_position - self.target()).norm(dim=-1)

    def _task_step(self) -> tuple[torch.Tensor, torch.Tensor]:
        dist = self.distance_to_current()
        per_tick = self.dense_scale / self.ticks_per_agent_step
        reward = per_tick * (1.0 - torch.tanh(self.dense_gain * dist))
        if self.progress_reward:
            reward = (reward + per_tick * self.current.clamp(max=N_VIA - 1)) / N_VIA
        reached = (dist < self.reach_threshold) & ~self.finished
        reward = torch.where(self.finished, 0.0, reward)
        reward = torch.where(reached, self.reach_reward, reward)
        rows = torch.arange(self.num_envs, device=self.device)
        index = self.current.clamp(max=N_VIA - 1)
        self.visited[rows, index] |= reached
        self.current += reached
        done = reached & (self.current == N_VIA)
        steps_left = (self.max_ticks - self.ticks).clamp(min=0) // self.ticks_per_agent_step
        reward = reward + torch.where(done, self.completion_bonus * steps_left.to(SIM_DTYPE), 0.0)
        self.finished |= done
        return reward, self.finished.clone()

    def _observation(self) -> torch.Tensor:
        parts = [self.ee_block(), self.via_points.reshape(self.num_envs, -1), self.visited.to(SIM_DTYPE)]
        if self.target_offset:
            parts.append(self.target() - self.ee_position)
        return torch.cat(parts, dim=1)
