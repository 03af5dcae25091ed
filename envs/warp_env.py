"""A batch of N arm simulations on MuJoCo Warp as one TorchRL ``EnvBase``, every tensor on one device.

:class:`WarpJacoEnv` is the MuJoCo Warp twin of :class:`envs.base.JacoBatchedEnv`: the same scene, the same control
tick (``substeps`` MuJoCo steps at a constant torque), the same output TensorDict (keys, shapes, dtypes and specs of
:mod:`envs.layout`, declared in :mod:`rmp_torch.schema`), the same safety events (collisions with their geom pair and
kind, joint-limit events, contact forces, diverged simulations) and rewards.  What differs is where it runs: the
worlds step together in MuJoCo Warp's kernels (:class:`envs.warp_sim.WarpSim`), and the events, rewards, resets and
outputs are torch ops on the simulator's device, so the controller transforms, the policy and the learner can sit on
the same GPU and the state never leaves it.

The scene comes from the C env itself: the constructor builds one C env of :attr:`WarpJacoEnv.host_class` with the
same task arguments (``host``), and takes its compiled model, robot, penalties, margins, allowed contacts and task
constants from it, so both backends simulate one model.

Host synchronisation per control tick: one, the test for diverged worlds (a reset then runs on the host's say, as in
the C env).  Resets (``_reset``) and the action check (``check_actions``: a non-finite torque is an error naming
``'action'``) add one each.  Everything else is queued on the device.

Randomness: one ``torch.Generator`` on the device, seeded by :meth:`set_seed`.  The same seed, actions and reset
pattern give the same rollouts on warp's CPU device; on CUDA, MuJoCo Warp's contact pool is filled by atomics, so
contact order (and, through the solver's float32 sums, the last bits of a contact-rich step) may vary between runs.
Unlike the C env, a world's scenes depend on the whole batch's reset history, not on its own index alone.

CUDA graphs (``cuda_graph=True``, off by default): a tick's simulation is ``substeps`` × (``step2``, the contact
bookkeeping, ``step1``), a few hundred kernel launches with no host sync, so it is captured once with
``torch.cuda.graph`` and replayed; the torques are copied into the simulator's ``ctrl`` before each replay, and the
bookkeeping writes its persistent tensors in place.  What breaks a capture: a host sync inside the tick (there is
none; the divergence test and resets run after it), an allocation outside torch's graph pool (MuJoCo Warp's step
allocates nothing), and partial steps (their save-and-restore is left eager).  It has not yet run on a GPU.

Partial steps (``"_step"``, which the agent-rate transform uses once an episode ends inside an agent step) step every
world and put the others' state back (:meth:`envs.warp_sim.WarpSim.step`).  Not on this backend (a clear error says
so): moving obstacle spheres (``scene.motion``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from envs import scene as mjscene
from envs.base import JacoBatchedEnv
from envs.gather import dense_block_index
from envs.layout import BOOL_KEYS, INT_FIELDS, Layout, build_specs, float_fields, keyed_tensordict, output_keys
from envs.warp_sim import DEFAULT_NCONMAX, DEFAULT_NJMAX, WarpSim
from rmp_torch.schema import COLLISION_KINDS

NO_COLLISION = -1
#: MuJoCo Warp computes in float32; the env's own bookkeeping (rewards, events) is in the same dtype.
SIM_DTYPE = torch.float32


class WarpJacoEnv(EnvBase):
    """N worlds of a task on MuJoCo Warp; see the module docstring.

    Args:
        num_envs: ``N``.
        device: the simulator's device (warp's ``"cpu"``, ``"cuda:0"``, a ``torch.device``; ``None``: warp's default).
            The outputs live there too.
        dtype: dtype of the float outputs (the simulation is float32 either way).
        seed: seed of the device generator (``None``: fresh OS entropy).
        nconmax, njmax: contacts and constraint rows allocated per world (:class:`envs.warp_sim.WarpSim`).
        check_actions: test every action for NaN / inf torques (one host sync per tick) and raise naming ``'action'``;
            off, a non-finite torque makes its world diverge, which the env detects, flags and resets.
        cuda_graph: on a CUDA device, replay a CUDA graph of the tick's simulation (the substeps' MuJoCo Warp kernels
            and the contact bookkeeping between them), captured with ``torch.cuda.graph`` at the second full tick;
            partial steps run eagerly.  Off by default: not yet measured on a GPU (module docstring).
        **task_kwargs: the C env's arguments (:attr:`host_class`: substeps, max_ticks, penalties, robot, scene, task
            options, …); ``device`` and ``dtype`` are this env's.
    """

    #: the C env whose scene, constants and task arguments this env takes.
    host_class: type[JacoBatchedEnv] = JacoBatchedEnv

    def __init__(
        self,
        num_envs: int = 1,
        *,
        device: str | torch.device | None = None,
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
        nconmax: int = DEFAULT_NCONMAX,
        njmax: int = DEFAULT_NJMAX,
        check_actions: bool = True,
        cuda_graph: bool = False,
        **task_kwargs,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating-point dtype, got {dtype}")
        host = self.host_class(1, seed=0, dtype=torch.float64, **task_kwargs)
        if host.scene.moving:
            raise ValueError("env 'scene': moving obstacle spheres (scene.motion) are not on the warp backend; use the MuJoCo C envs")
        home_qpos = host.datas[0].qpos.copy()
        home_qpos[host._q0 : host._q0 + host.robot.dof] = host.robot.home
        sim = WarpSim(host.model, num_envs, device=device, nconmax=nconmax, njmax=njmax, qpos=home_qpos)
        super().__init__(device=sim.device, batch_size=torch.Size([num_envs]))
        # kept out of nn.Module's registry: the host env is a source of constants, not a part of this env's state
        self.__dict__["host"], self.sim = host, sim
        self.num_envs, self.float_dtype, self.check_actions = num_envs, dtype, check_actions
        self.cuda_graph = bool(cuda_graph) and sim.device.type == "cuda"
        self._tick_graph: torch.cuda.CUDAGraph | None = None
        self._eager_ticks = 0
        self.model, self.robot = host.model, host.robot
        for name in ("substeps", "max_ticks", "ticks_per_agent_step", "collision_penalty", "joint_limit_penalty"):
            setattr(self, name, getattr(host, name))
        for name in ("terminate_on_collision", "terminate_on_joint_limit", "joint_limit_margin", "reset_noise", "max_joint_speed"):
            setattr(self, name, getattr(host, name))
        self.n_spheres, self.n_planes, self.observation_size = host.n_spheres, host.n_planes, host.observation_size
        self.torque_limits = host.torque_limits
        self._index()
        self._allocate()
        self._setup_task()
        self.observation_spec, self.action_spec, self.reward_spec, self.done_spec = build_specs(
            num_envs, self.robot.dof, self.n_spheres, self.n_planes, self.observation_size, self.torque_limits, dtype, self.device
        )
        self._set_seed(seed)
        self._reset_worlds(torch.arange(num_envs, device=self.device))
        self._set_seed(seed)  # the first reset() draws the scenes that set_seed(seed); reset() draws

    # ---- subclass hooks (torch, on the device) --------------------------------------------------
    def _setup_task(self) -> None:
        """Task constants and state tensors on :attr:`device` (after the model's index and the shared state)."""

    def _reset_task(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Draw the task of worlds ``ids [k]`` with :attr:`generator`: fill rows of :attr:`sphere_centers` /
        :attr:`sphere_mask` and of the plane tensors, and the task objects' entries of their new state ``qpos [k, nq]``
        / ``qvel [k, nv]`` (edited in place; the arm's entries hold its reset posture, nothing is forwarded yet)."""

    def _task_step(self) -> tuple[torch.Tensor, torch.Tensor]:
        """After a tick: ``(reward [N], success [N] bool)``, updating the task's progress (:attr:`ticks` counts this tick)."""
        zeros = torch.zeros(self.num_envs, dtype=SIM_DTYPE, device=self.device)
        return zeros, zeros.bool()

    def _observation(self) -> torch.Tensor:
        """The agent's observation ``[N, D]`` of the current state."""
        return torch.zeros(self.num_envs, self.observation_size, dtype=SIM_DTYPE, device=self.device)

    def _update_planes(self) -> None:
        """Moving planes (a door panel): rewrite :attr:`plane_points` / :attr:`plane_normals` and their rates from the
        current state; called before every output (the default: static planes)."""

    # ---- model bookkeeping ----------------------------------------------------------------------
    def _index(self) -> None:
        host, dev, model = self.host, self.device, self.model
        dof = self.robot.dof
        self._q = slice(host._q0, host._q0 + dof)
        self._v = slice(host._v0, host._v0 + dof)

        def sensor(name: str) -> slice:
            start = int(model.sensor(name).adr[0])
            return slice(start, start + int(model.sensor(name).dim[0]))

        self._ee_pos, self._ee_quat = sensor(mjscene.SENSOR_EE_POS), sensor(mjscene.SENSOR_EE_QUAT)
        self._ee_state = slice(self._ee_pos.start, sensor(mjscene.SENSOR_EE_ANGVEL).stop)
        if self._ee_state.stop - self._ee_state.start != 13:
            raise AssertionError("EE sensors must be consecutive: position, quaternion, linear and angular velocity")
        x_axis = int(model.sensor(mjscene.SENSOR_EE_XAXIS).adr[0])
        self._ee_axes = slice(x_axis, x_axis + 9)  # x, y, z axes consecutive: the rotation's columns

        def const(array: np.ndarray, dtype: torch.dtype = SIM_DTYPE) -> torch.Tensor:
            return torch.as_tensor(np.asarray(array), dtype=dtype, device=dev)

        safety = host.safety
        # the arm's dense inertia block read straight from MuJoCo's CSR M, as the C env's gather does
        self._mass_index = const(dense_block_index(model, host._v0, dof), torch.int64)
        self._torque_limits = const(self.torque_limits)
        self._home = const(self.robot.home)
        self._pair_table = const(safety._pair_table, torch.bool)
        self._kind_table = const(safety.kind_table, torch.int64)
        self._robot_geoms = const(host._robot_geoms, torch.bool)
        limited = np.flatnonzero(self.robot.limited)
        self._limited = const(limited, torch.int64)
        self._limit_mid, self._limit_half = const(safety._limit_mid), const(safety._limit_half)
        self._sphere_mocap = const(host._sphere_mocap, torch.int64)
        self._parked = const(mjscene.PARKED_POSITION)
        self.base_position, self.base_rotation = const(host.base_position), const(host.base_rotation)
        self._sphere_radius = const(host._sphere_radius).expand(self.n_spheres)

    def _allocate(self) -> None:
        n, dev, s, p, k = self.num_envs, self.device, self.n_spheres, self.n_planes, len(COLLISION_KINDS)
        host = self.host

        def zeros(*shape: int, dtype: torch.dtype = SIM_DTYPE) -> torch.Tensor:
            return torch.zeros(n, *shape, dtype=dtype, device=dev)

        # obstacles (rows rewritten on reset); the planes start as the C env's (the floor of the trajectory task)
        self.sphere_centers = self._parked.expand(n, s, 3).clone()
        self.sphere_mask = zeros(s)
        self.plane_points = torch.as_tensor(host.plane_points[0], dtype=SIM_DTYPE, device=dev).expand(n, p, 3).clone()
        self.plane_normals = torch.as_tensor(host.plane_normals[0], dtype=SIM_DTYPE, device=dev).expand(n, p, 3).clone()
        self.plane_mask = torch.as_tensor(host.plane_mask[0], dtype=SIM_DTYPE, device=dev).expand(n, p).clone()
        self.plane_hand_contact = torch.as_tensor(host.plane_hand_contact[0], dtype=SIM_DTYPE, device=dev).expand(n, p).clone()
        self.plane_velocities, self.plane_angular_velocities = zeros(p, 3), zeros(p, 3)
        # episode and safety bookkeeping (per tick: collision, its force, pair and kind; per episode: the rest)
        self.ticks = zeros(dtype=torch.int64)
        self.collision, self.joint_limit = zeros(dtype=torch.bool), zeros(dtype=torch.bool)
        self.diverged = zeros(dtype=torch.bool)
        self.collision_force, self.max_force = zeros(), zeros()
        self.collision_geoms = torch.full((n, 2), NO_COLLISION, dtype=torch.int64, device=dev)
        self.collision_kind = torch.full((n,), NO_COLLISION, dtype=torch.int64, device=dev)
        self.first_collision_geoms = self.collision_geoms.clone()
        self.collision_kind_counts = zeros(k, dtype=torch.int64)
        self.prev_collision, self.prev_joint_limit = zeros(dtype=torch.bool), zeros(dtype=torch.bool)
        self.collision_count, self.joint_limit_count = zeros(dtype=torch.int64), zeros(dtype=torch.int64)
        self.reward, self.terminated, self.truncated = zeros(), zeros(dtype=torch.bool), zeros(dtype=torch.bool)
        self._float_layout = Layout(float_fields(self.observation_size, self.robot.dof, s, p))
        self._bool_layout = Layout([(key, (1,)) for key in BOOL_KEYS])
        self._int_layout = Layout(INT_FIELDS)
        self._groups, self._leaves = output_keys(self._float_layout, self._bool_layout, self._int_layout)
        self._slots = torch.arange(self.sim.d.naconmax, device=dev)  # the contact pool's slot indices

    # ---- the arm's state (views of the simulator's arrays) --------------------------------------
    @property
    def q(self) -> torch.Tensor:
        """``[N, dof]`` joint positions (rad)."""
        return self.sim.qpos[:, self._q]

    @property
    def qd(self) -> torch.Tensor:
        """``[N, dof]`` joint velocities (rad/s)."""
        return self.sim.qvel[:, self._v]

    @property
    def ee_position(self) -> torch.Tensor:
        """``[N, 3]`` end-effector site position (m, world)."""
        return self.sim.sensordata[:, self._ee_pos]

    @property
    def ee_rotation(self) -> torch.Tensor:
        """``[N, 3, 3]`` end-effector rotation (columns: the site's axes in the world)."""
        return self.sim.sensordata[:, self._ee_axes].reshape(self.num_envs, 3, 3).transpose(1, 2)

    def ee_block(self) -> torch.Tensor:
        """``[N, 13]`` end-effector position, quaternion (w x y z), linear and angular velocity (world)."""
        return self.sim.sensordata[:, self._ee_state]

    # ---- TorchRL API ----------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self.generator = torch.Generator(device=self.device)
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            ids = torch.arange(self.num_envs, device=self.device)
        else:
            ids = torch.nonzero(reset.reshape(self.num_envs, -1).any(-1).to(self.device)).reshape(-1)
        if len(ids):
            self._reset_worlds(ids)
        self.terminated.zero_()
        self.truncated.zero_()
        self.diverged.zero_()
        self.collision.zero_()
        self.joint_limit.zero_()
        return self._outputs(with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach()
        if not action.is_floating_point():
            raise TypeError(f"'action' (joint torques, N·m) must be a floating-point tensor, got dtype {action.dtype}")
        if tuple(action.shape) != (self.num_envs, self.robot.dof):
            raise ValueError(f"'action' (joint torques) must have shape [{self.num_envs}, {self.robot.dof}], got {list(action.shape)}")
        partial = tensordict.get("_step", None)
        stepped = None if partial is None else partial.reshape(self.num_envs).to(self.device, torch.bool)
        torques = action.to(self.device, SIM_DTYPE)
        if self.check_actions and not bool(torch.isfinite(torques).all()):
            raise ValueError("'action' contains NaN or inf joint torques")
        torques = torch.clamp(torques, -self._torque_limits, self._torque_limits)
        self.collision.zero_()
        self.collision_force.zero_()
        self.collision_geoms.fill_(NO_COLLISION)
        self.collision_kind.fill_(NO_COLLISION)
        self._simulate(torques, stepped)
        self.ticks += 1 if stepped is None else stepped.long()
        self._post_tick(stepped)
        return self._outputs(with_reward=True)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # the outputs are written at their spec shapes (as the C env's): only the optional type checks are left
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def current_state(self) -> TensorDictBase:
        """The observation tensordict of the current state (what :meth:`reset` returns, without resetting)."""
        return self._outputs(with_reward=False)

    # ---- state editing (tests, hand-made scenes) ------------------------------------------------
    def set_arm_state(self, env_ids: Sequence[int] | torch.Tensor, q: torch.Tensor, qd: torch.Tensor) -> None:
        """Put the arms of ``env_ids`` at ``q``, ``qd [k, dof]`` (rad, rad/s), clear their solver warm start and
        recompute every world's derived quantities; the episode goes on (no reset)."""
        ids, qpos, qvel = self._editable_state(env_ids)
        qpos[:, self._q] = torch.as_tensor(q, dtype=SIM_DTYPE, device=self.device)
        qvel[:, self._v] = torch.as_tensor(qd, dtype=SIM_DTYPE, device=self.device)
        self.sim.set_state(qpos, qvel, ids)

    def _editable_state(self, env_ids: Sequence[int] | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(ids [k], qpos [k, nq], qvel [k, nv])``: the worlds ``env_ids`` and copies of their state, to edit and put
        back with ``self.sim.set_state(qpos, qvel, ids)``."""
        ids = torch.as_tensor(env_ids, dtype=torch.int64, device=self.device).reshape(-1)
        return ids, self.sim.qpos[ids].clone(), self.sim.qvel[ids].clone()

    def set_spheres(self, env_ids: Sequence[int] | torch.Tensor, centers: torch.Tensor, mask: torch.Tensor) -> None:
        """Place the sphere slots of ``env_ids``: ``centers [k, S, 3]`` (m, world), ``mask [k, S]`` (masked-out spheres
        are parked), then recompute the derived quantities (contacts)."""
        ids, qpos, qvel = self._editable_state(env_ids)
        self.sphere_centers[ids] = torch.as_tensor(centers, dtype=SIM_DTYPE, device=self.device)
        self.sphere_mask[ids] = torch.as_tensor(mask, dtype=SIM_DTYPE, device=self.device)
        self._place_spheres(ids)
        self.sim.set_state(qpos, qvel, ids)

    # ---- simulation and events ------------------------------------------------------------------
    def _simulate(self, torques: torch.Tensor, stepped: torch.Tensor | None) -> None:
        """One control tick of the worlds (``stepped``: only those; ``None``: all) at ``torques [N, dof]``."""
        self.sim.ctrl[:, : torques.shape[-1]].copy_(torques)
        if self.cuda_graph and stepped is None:
            if self._tick_graph is None and self._eager_ticks >= 1:  # the first tick ran eagerly: kernels are loaded
                graph = torch.cuda.CUDAGraph()
                with torch.cuda.graph(graph):  # records the launches; nothing runs until replay
                    self.sim.step(None, self.substeps, after_solve=self._record_contacts)
                self._tick_graph = graph
            if self._tick_graph is not None:
                self._tick_graph.replay()
                return
        self.sim.step(None, self.substeps, after_solve=self._record_contacts, active=stepped)
        self._eager_ticks += 1

    def _record_contacts(self) -> None:
        """After a substep's solve: each world's counted contacts (robot geom on anything but an allowed pair, with
        constraint rows), their largest normal force and its geom pair, merged into the tick's (the C env's rule:
        a collision counts in the tick whose solve saw it; the pair is the tick's largest-force one)."""
        n = self.num_envs
        c = self.sim.contacts()
        raw1, raw2 = c.geom[:, 0].long(), c.geom[:, 1].long()
        # slots past the detected count hold stale entries (and a flex contact has geom −1): clamped for the lookups,
        # masked out by ``counted``
        last = self.model.ngeom - 1
        g1, g2 = raw1.clamp(0, last), raw2.clamp(0, last)
        counted = c.valid & c.included & (raw1 >= 0) & (raw2 >= 0) & self._pair_table[g1, g2]
        force = c.force[:, 0].abs()
        world = torch.where(counted, c.world.long(), n)  # uncounted slots go to the spare row n
        best = torch.full((n + 1,), -1.0, dtype=force.dtype, device=self.device)
        best = best.scatter_reduce(0, world, torch.where(counted, force, -1.0), "amax")
        spare = force.shape[0]
        is_best = counted & (force == best[world])
        first = torch.full((n + 1,), spare, dtype=torch.int64, device=self.device)
        first = first.scatter_reduce(0, world, torch.where(is_best, self._slots, spare), "amin")[:n].clamp(max=spare - 1)
        best = best[:n]
        found = best >= 0.0
        a, b = g1[first], g2[first]
        robot = self._robot_geoms
        swap = robot[b] & (~robot[a] | (b < a))  # the robot's geom first; two robot geoms in increasing order
        a, b = torch.where(swap, b, a), torch.where(swap, a, b)
        update = found & (~self.collision | (best > self.collision_force))
        self.collision_geoms.copy_(torch.where(update[:, None], torch.stack([a, b], dim=1), self.collision_geoms))
        self.collision_kind.copy_(torch.where(update, self._kind_table[a, b], self.collision_kind))
        self.collision_force.copy_(torch.where(update, torch.maximum(self.collision_force, best), self.collision_force))
        self.collision |= found

    def _detect_divergence(self) -> torch.Tensor:
        """``[N]`` bool: a non-finite state, bias or sensor, or a joint faster than ``max_joint_speed``."""
        sim = self.sim
        finite = torch.isfinite(sim.qpos).all(1) & torch.isfinite(sim.qvel).all(1)
        finite &= torch.isfinite(sim.qfrc_bias).all(1) & torch.isfinite(sim.sensordata).all(1)
        return ~finite | ~(self.qd.abs() <= self.max_joint_speed).all(1)

    def _post_tick(self, stepped: torch.Tensor | None) -> None:
        """Events, reward, termination and truncation of the tick; a world left out of a partial step (``stepped``
        False) has none of them and reward 0."""
        diverged = self._detect_divergence()
        any_diverged = bool(diverged.any())  # the tick's one host sync
        if any_diverged:  # the task must not see garbage: its worlds are reset below, with reward 0
            self.collision &= ~diverged
        outside = (self.q[:, self._limited] - self._limit_mid).abs() > self._limit_half
        joint_limit = outside.any(1) & ~diverged
        if stepped is not None:
            self.collision &= stepped
            joint_limit &= stepped
        reward, terminated = self._task_step()
        collision = self.collision
        collision_onset = collision & ~self.prev_collision
        joint_limit_onset = joint_limit & ~self.prev_joint_limit
        self.prev_collision.copy_(collision)
        self.prev_joint_limit.copy_(joint_limit)
        first = collision_onset & (self.collision_count == 0)
        self.first_collision_geoms.copy_(torch.where(first[:, None], self.collision_geoms, self.first_collision_geoms))
        onset_kind = torch.where(collision_onset, self.collision_kind, 0).clamp(min=0)
        self.collision_kind_counts.scatter_add_(1, onset_kind[:, None], collision_onset[:, None].long())
        self.collision_count += collision_onset
        self.joint_limit_count += joint_limit_onset
        torch.maximum(self.max_force, self.collision_force, out=self.max_force)
        reward = reward + self.collision_penalty * collision_onset + self.joint_limit_penalty * joint_limit_onset
        if self.terminate_on_collision:
            terminated = terminated | collision
        if self.terminate_on_joint_limit:
            terminated = terminated | joint_limit
        self.joint_limit.copy_(joint_limit)
        self.diverged.copy_(diverged)
        terminated, truncated = terminated | diverged, self.ticks >= self.max_ticks
        if stepped is not None:
            reward = torch.where(stepped, reward, 0.0)
            terminated, truncated = terminated & stepped, truncated & stepped
        self.reward.copy_(torch.where(diverged, 0.0, reward))
        self.terminated.copy_(terminated)
        self.truncated.copy_(truncated)
        if any_diverged:
            # the step's output keeps the ended episode's safety record; the state outputs are the fresh state's
            ids = torch.nonzero(diverged).reshape(-1)
            kept = {name: getattr(self, name)[ids].clone() for name in _EPISODE_RECORD}
            self._reset_worlds(ids)
            for name, value in kept.items():
                getattr(self, name)[ids] = value

    def _place_spheres(self, ids: torch.Tensor) -> None:
        """Park the masked-out spheres of ``ids`` and move their mocap bodies (effective at the next ``step1``)."""
        live = self.sphere_mask[ids, :, None] > 0
        self.sphere_centers[ids] = torch.where(live, self.sphere_centers[ids], self._parked)
        if self.n_spheres:
            rows = ids[:, None].expand(-1, self.n_spheres)
            self.sim.mocap_pos[rows, self._sphere_mocap[None, :].expand_as(rows)] = self.sphere_centers[ids]

    def _reset_worlds(self, ids: torch.Tensor) -> None:
        """Fresh episodes for worlds ``ids [k]``: home posture + uniform noise in ``±reset_noise``, ``q̇ = 0``, solver warm
        start, time and counters cleared, the task drawn; then one ``step1`` of every world."""
        k, dof = len(ids), self.robot.dof
        sim = self.sim
        noise = torch.rand(k, dof, generator=self.generator, device=self.device, dtype=SIM_DTYPE)
        qpos = sim.qpos[ids].clone()
        qpos[:, self._q] = self._home + (2.0 * noise - 1.0) * self.reset_noise
        qvel = torch.zeros_like(sim.qvel[ids])
        sim.time[ids] = 0.0
        self._reset_task(ids, qpos, qvel)
        self._place_spheres(ids)
        sim.set_state(qpos, qvel, ids)
        self.ticks[ids] = 0
        for name in ("prev_collision", "prev_joint_limit", "collision_count", "joint_limit_count", "max_force", "collision"):
            getattr(self, name)[ids] = 0
        self.collision_force[ids] = 0.0
        self.collision_kind_counts[ids] = 0
        for name in ("collision_geoms", "collision_kind", "first_collision_geoms"):
            getattr(self, name)[ids] = NO_COLLISION

    # ---- outputs --------------------------------------------------------------------------------
    def _outputs(self, with_reward: bool) -> TensorDictBase:
        """The output TensorDict (:mod:`envs.layout`'s keys): one fresh tensor per dtype, split into keyed views."""
        n, sim = self.num_envs, self.sim
        self._update_planes()
        dropped = ~self.collision
        pieces = {
            "observation": self._observation(),
            ("robot", "q"): self.q,
            ("robot", "qd"): self.qd,
            ("robot", "ee_position"): self.ee_position,
            ("robot", "bias"): sim.qfrc_bias[:, self._v],
            ("robot", "mass_matrix"): sim.inertia_csr[:, self._mass_index],
            ("robot", "ee_rotation"): self.ee_rotation,
            ("robot", "base_position"): self.base_position.expand(n, 3),
            ("robot", "base_rotation"): self.base_rotation.expand(n, 3, 3),
            ("obstacles", "sphere_centers"): self.sphere_centers,
            ("obstacles", "sphere_radii"): self._sphere_radius.expand(n, self.n_spheres),
            ("obstacles", "sphere_mask"): self.sphere_mask,
            ("obstacles", "sphere_velocities"): torch.zeros_like(self.sphere_centers),
            ("obstacles", "plane_points"): self.plane_points,
            ("obstacles", "plane_normals"): self.plane_normals,
            ("obstacles", "plane_mask"): self.plane_mask,
            ("obstacles", "plane_hand_contact"): self.plane_hand_contact,
            ("obstacles", "plane_velocities"): self.plane_velocities,
            ("obstacles", "plane_angular_velocities"): self.plane_angular_velocities,
            ("safety", "collision_force"): self.collision_force,
            ("safety", "max_collision_force"): self.max_force,
            "reward": self.reward,
        }
        floats = torch.cat([pieces[key].reshape(n, -1).to(self.float_dtype) for key in self._float_layout.keys], dim=1)
        flags = {
            "done": self.terminated | self.truncated,
            "terminated": self.terminated,
            "truncated": self.truncated,
            ("safety", "collision"): self.collision,
            ("safety", "joint_limit"): self.joint_limit,
            ("safety", "diverged"): self.diverged,
        }
        bools = torch.stack([flags[key] for key in BOOL_KEYS], dim=1)
        counters = {
            ("safety", "collision_count"): self.collision_count,
            ("safety", "joint_limit_count"): self.joint_limit_count,
            ("safety", "collision_geoms"): self.collision_geoms.masked_fill(dropped[:, None], NO_COLLISION),
            ("safety", "collision_kind"): self.collision_kind.masked_fill(dropped, NO_COLLISION),
            ("safety", "first_collision_geoms"): self.first_collision_geoms,
            ("safety", "collision_kind_counts"): self.collision_kind_counts,
        }
        ints = torch.cat([counters[key].reshape(n, -1) for key in self._int_layout.keys], dim=1)
        values = self._float_layout.torch_views(floats) + self._bool_layout.torch_views(bools)
        values += self._int_layout.torch_views(ints)
        return keyed_tensordict(self._groups, self._leaves, values, with_reward, self.batch_size)


#: The per-episode safety record a diverged world's step output keeps over its reset.
_EPISODE_RECORD = (
    "collision_count",
    "joint_limit_count",
    "max_force",
    "first_collision_geoms",
    "collision_kind_counts",
    "collision_force",
)
