"""Trajectory following (VICES path-following task; RMP-VICES paper §IV-A-1) as a batched TorchRL env:
:class:`TrajFollowEnv`, visit 4 via points in order.  The via-point box, observation layout, samplers
and dense reward term are those of :mod:`envs.traj`.

Scene: the arm (the Jaco by default, any ``robot``) on the floor, 4 via points drawn uniformly in a box in front of the arm
(:data:`envs.traj.VIA_LOW` … :data:`envs.traj.VIA_HIGH`, base frame), shown as visual-only mocap markers.  The box is
within reach: IK reaches its corners and centre with every limited joint clear of the joint-limit
margin, and a scripted task-space controller visits all 4 via points of seeded scenes in under 2 s
of simulated time without safety events (``tests/test_env_traj.py``).

Observation ``[N, 29]`` (world frame): end-effector position (3, m), orientation quaternion (4,
w x y z), linear velocity (3, m/s), angular velocity (3, rad/s), the via points (4 × 3, m) and
their visited flags (4, 0/1); with the ``target_offset`` option 3 more entries, the current via point minus the
end-effector position (m).

Reward, **per control tick** (VICES values, docs/modelling.md, Tasks), with ``T = ticks_per_agent_step``
(25 at 500 Hz control and a 20 Hz policy):

* ``+100`` in the tick where the end effector comes within 5 cm of the current via point, which
  then counts as visited and the next one becomes current;
* otherwise the dense term ``30 · (1 − tanh(5 d)) / T``, ``d`` = distance to the current via point (m).
  VICES pays ``30 · (1 − tanh(5 d))`` per *agent* step; divided by ``T`` per tick, the ``T`` ticks
  that the agent-rate wrapper sums give the paper's per-agent-step scale;
* on reaching the last via point, the episode succeeds (terminates) with a bonus
  ``25 · ⌊(max_ticks − t) / T⌋``: 25 per agent step left, ``t`` the ticks elapsed.

Consecutive via points (and the first one and the home end-effector position) are at least
``min_via_separation`` (10 cm) apart, so reaching one never reaches the next in the same tick and no
episode starts reached.

Evaluation variant (``eval_obstacles=True``): as in the paper, 2 spheres of radius 5 cm drawn in the
same box (the arm's way between via points passes through it), at least
``0.05 (sphere) + 0.05 (reach radius) + obstacle_margin`` from every via point so the task stays
solvable, not overlapping each other and clear of the arm at its home posture (so no episode starts
in collision).  ``scene`` (:class:`envs.scene_spec.SceneSpec`) changes the count, radii (each sphere's
keep-out uses its own), the box (``scene.volume``, base frame) and the clearance from the arm and between
spheres (``scene.clearance``; default ``arm_clearance`` and 0).  Training variant: the spheres are parked
and masked out.  The floor is plane slot 0 (point 0, normal +z, mask 1) for the RMP tree.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from envs import scene, traj
from envs.base import JacoBatchedEnv
from envs.traj import N_VIA, VIA_HIGH, VIA_LOW


class TrajFollowEnv(JacoBatchedEnv):
    """Visit 4 random via points in order; see the module docstring for observation and reward.

    Args:
        num_envs: ``N``.
        eval_obstacles: place 2 random spheres (evaluation scenes) instead of parking them.
        via_low, via_high: the via-point (and obstacle) box, base frame, m.
        reach_threshold: distance (m) that counts as reaching a via point (VICES: 0.05).
        reach_reward, dense_scale, dense_gain, completion_bonus: VICES's 100, 30, 5, 25.
        min_via_separation: minimal distance between consecutive via points (and the home EE), m.
        obstacle_margin: extra clearance (m) between a sphere's surface and a via point's reach radius.
        arm_clearance: clearance (m) between a sphere and the arm's capsules at the home posture.
        progress_reward: a task option, off by default (the paper's reward): the dense term also counts the via
            points visited, ``dense_scale · (v + 1 − tanh(gain · d)) / (4 T)`` per tick with ``v`` visited, so that
            reaching a via point never lowers it, and the completion bonus per agent step left is at least
            ``dense_scale`` (the dense term's largest value), so that finishing beats hovering.  Under the paper's
            reward reaching a via point swaps a dense term of ≈ 22.6 per agent step (5 cm from it) for ≈ 16.1–2.8
            (10–30 cm from the next), and hovering just outside the reach radius pays about what finishing does.
        target_offset: a task option, off by default: the observation gains 3 entries (``[N, 32]``), the current via
            point minus the end-effector position (m, world; the last via point's once all are visited).  The paper's
            observation holds the 4 via points and their visited flags, so a policy must pick the current one out
            of them through the flags before it can steer at it.
        scene: (a :class:`~envs.base.JacoBatchedEnv` option) the obstacle spheres, :class:`envs.scene_spec.SceneSpec`.
        **kwargs: :class:`~envs.base.JacoBatchedEnv` options (substeps, max_ticks, seed, …).
    """

    observation_size = traj.TRAJ_OBS_DIM

    def __init__(
        self,
        num_envs: int = 1,
        *,
        eval_obstacles: bool = False,
        via_low: Sequence[float] = VIA_LOW,
        via_high: Sequence[float] = VIA_HIGH,
        reach_threshold: float = 0.05,
        reach_reward: float = 100.0,
        dense_scale: float = 30.0,
        dense_gain: float = 5.0,
        completion_bonus: float = 25.0,
        min_via_separation: float = 0.1,
        obstacle_margin: float = 0.05,
        arm_clearance: float = 0.05,
        progress_reward: bool = False,
        target_offset: bool = False,
        **kwargs,
    ) -> None:
        if not isinstance(progress_reward, bool):
            raise ValueError(f"TrajFollowEnv 'progress_reward' must be true or false, got {progress_reward!r}")
        if not isinstance(target_offset, bool):
            raise ValueError(f"TrajFollowEnv 'target_offset' must be true or false, got {target_offset!r}")
        self.progress_reward, self.target_offset = progress_reward, target_offset
        self.observation_size = traj.TRAJ_OBS_DIM + (3 if target_offset else 0)
        if progress_reward:
            completion_bonus = max(completion_bonus, dense_scale)
        self.eval_obstacles = eval_obstacles
        self.via_low, self.via_high = np.asarray(via_low, dtype=np.float64), np.asarray(via_high, dtype=np.float64)
        self.reach_threshold, self.reach_reward = reach_threshold, reach_reward
        self.dense_scale, self.dense_gain, self.completion_bonus = dense_scale, dense_gain, completion_bonus
        self.min_via_separation, self.obstacle_margin, self.arm_clearance = min_via_separation, obstacle_margin, arm_clearance
        super().__init__(num_envs, **kwargs)

    # ---- scene ----------------------------------------------------------------------------------
    def _build_task_scene(self, spec: mujoco.MjSpec) -> None:
        scene.add_marker_slots(spec, N_VIA, prefix="via")

    def _setup_task(self) -> None:
        n, model = self.num_envs, self.model
        self._via_mocap = np.array([model.body_mocapid[model.body(scene.marker_body_name("via", k)).id] for k in range(N_VIA)])
        self.via_points = np.zeros((n, N_VIA, 3))
        self.visited = np.zeros((n, N_VIA), dtype=bool)
        self.current = np.zeros(n, dtype=np.int64)
        self._finished = np.zeros(n, dtype=bool)
        self._any_finished = False
        self._target = np.zeros((n, 3))
        start = int(model.sensor(scene.SENSOR_EE_POS).adr[0])
        self._ee_block = self._gather[:, start : start + 13]
        if not np.shares_memory(self._ee_block[:, 3:7], self.arm.ee_quat) or not np.shares_memory(
            self._ee_block[:, 10:13], self.arm.ee_angvel
        ):
            raise AssertionError("EE sensors must be consecutive: position, quaternion, linear and angular velocity")
        self.plane_points[:, 0] = 0.0
        self.plane_normals[:, 0] = (0.0, 0.0, 1.0)
        self.plane_mask[:, 0] = 1.0
        # home-posture geometry for the sampling constraints
        data = mujoco.MjData(model)
        data.qpos[self._q0 : self._q0 + self.robot.dof] = self.robot.home
        mujoco.mj_kinematics(model, data)
        self._home_ee = data.site(self.robot.ee_site).xpos.copy()
        capsules = np.flatnonzero(self._robot_geoms & (model.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE))
        axis = data.geom_xmat[capsules].reshape(-1, 3, 3)[:, :, 2] * model.geom_size[capsules, 1:2]
        self._arm_a, self._arm_b = data.geom_xpos[capsules] - axis, data.geom_xpos[capsules] + axis
        self._arm_radius = model.geom_size[capsules, 0]
        # the spheres' box (base frame): the scene's volume, or the via-point box
        self._sphere_box = self.scene.volume_or(np.stack([self.via_low, self.via_high]))

    def set_via_points(self, env_ids: Sequence[int] | np.ndarray, points: np.ndarray, current: int = 0) -> None:
        """Replace the via points of ``env_ids`` (``points [k, 4, 3]``, m, world; e.g. a hand-made scene), with
        the first ``current`` of them counted as visited.  Rewards from the next tick on use them."""
        ids = np.asarray(env_ids, dtype=int).reshape(-1)
        self.via_points[ids] = points
        self.visited[ids] = np.arange(N_VIA) < current
        self.current[ids] = current
        self._finished[ids] = current >= N_VIA
        self._any_finished = bool(self._finished.any())
        for i in ids:
            for k, mocap in enumerate(self._via_mocap):
                self.datas[i].mocap_pos[mocap] = self.via_points[i, k]
        self.observation_buffer[ids, 13 : 13 + 3 * N_VIA] = self.via_points[ids].reshape(len(ids), -1)
        self._update_targets(ids)

    def _to_world(self, local: np.ndarray) -> np.ndarray:
        return traj.to_world(local, self.base_position, self.base_rotation)

    # ---- randomisation --------------------------------------------------------------------------
    #: Via-point draws per episode before a scene is declared infeasible (its spheres never fit).
    MAX_SCENE_DRAWS = 1000

    def _reset_task(self, env_ids: np.ndarray) -> None:
        via = np.zeros((len(env_ids), N_VIA, 3))
        for row, i in enumerate(env_ids):
            rng = self.rngs[i]
            for _ in range(self.MAX_SCENE_DRAWS):
                via[row] = self._sample_via_points(rng)
                spheres = self._sample_spheres(rng, via[row]) if self.eval_obstacles else np.zeros((self.n_spheres, 3))
                if spheres is not None:
                    break
            else:
                raise RuntimeError(
                    f"TrajFollowEnv: no room for the scene's {self.n_spheres} spheres (radius {self.scene.radius} m, volume "
                    f"{self._sphere_box[0].tolist()} … {self._sphere_box[1].tolist()}) in {self.MAX_SCENE_DRAWS} draws of via "
                    "points; check scene.spheres, scene.radius and scene.volume"
                )
            self.sphere_centers[i] = spheres
            self.sphere_mask[i] = 1.0 if self.eval_obstacles else 0.0
        self.set_via_points(env_ids, via)

    def _sample_via_points(self, rng: np.random.Generator) -> np.ndarray:
        """``[4, 3]`` via points (world), each ``min_via_separation`` from its predecessor (the first: from the home EE)."""
        frame = self.base_position, self.base_rotation
        return traj.sample_via_points(rng, self._home_ee, self.via_low, self.via_high, *frame, self.min_via_separation)

    def _sample_spheres(self, rng: np.random.Generator, via: np.ndarray, tries: int = 64) -> np.ndarray | None:
        """``[S, 3]`` sphere centres (world) meeting the evaluation constraints, or ``None`` if these via points
        leave no room (the caller then draws new via points)."""
        return traj.sample_spheres(
            rng,
            via,
            self._sphere_box[0],
            self._sphere_box[1],
            self.base_position,
            self.base_rotation,
            (self._arm_a, self._arm_b, self._arm_radius),
            self.n_spheres,
            self.reach_threshold,
            self.obstacle_margin,
            self.scene.clearance_or(self.arm_clearance),
            tries,
            radii=self._sphere_radius,
            sphere_clearance=self.scene.clearance_or(0.0),
        )

    # ---- reward and observation -----------------------------------------------------------------
    def distance_to_current(self) -> np.ndarray:
        """``[N]`` distance (m) from the end effector to the current via point (the last one once all are visited)."""
        diff = self.arm.ee_position - self._target
        return np.sqrt(np.einsum("ni,ni->n", diff, diff))

    def _task_step(self) -> tuple[np.ndarray, np.ndarray]:
        dist = self.distance_to_current()
        # dense term per tick: VICES's per-agent-step value spread over the agent step's ticks
        reward = traj.dense_reward(dist, self.dense_scale, self.dense_gain, self.ticks_per_agent_step)
        if self.progress_reward:  # the visited via points count in full (the class docstring)
            reward = (reward + (self.dense_scale / self.ticks_per_agent_step) * np.minimum(self.current, N_VIA - 1)) / N_VIA
        reached = dist < self.reach_threshold
        finished = self._finished
        if self._any_finished:  # all via points visited, episode over but not reset yet: nothing more to earn
            reward[finished] = 0.0
            reached &= ~finished
        if reached.any():
            rows = np.flatnonzero(reached)
            reward[rows] = self.reach_reward
            self.visited[rows, self.current[rows]] = True
            self.current[rows] += 1
            done = rows[self.current[rows] == N_VIA]
            steps_left = np.maximum(self.max_ticks - self.ticks[done], 0) // self.ticks_per_agent_step
            reward[done] += self.completion_bonus * steps_left
            finished[done] = True
            self._any_finished = bool(finished.any())
            self._update_targets(rows)
        return reward, finished.copy()

    def _update_targets(self, rows: np.ndarray) -> None:
        """After a reset or a reach: current target and the observation's visited flags of ``rows``."""
        self._target[rows] = self.via_points[rows, np.minimum(self.current[rows], N_VIA - 1)]
        self.observation_buffer[rows, traj.TRAJ_OBS_LAYOUT["visited"]] = self.visited[rows]

    def _write_observation(self, out: np.ndarray) -> None:
        # EE position, quaternion, linear and angular velocity are consecutive sensors: one block copy;
        # the via points and flags are written when they change (_reset_task, _update_targets)
        out[:, 0:13] = self._ee_block
        if self.target_offset:
            np.subtract(self._target, self.arm.ee_position, out=out[:, traj.TRAJ_OBS_DIM :])
