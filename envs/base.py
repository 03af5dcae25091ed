"""A batch of N Jaco-2 MuJoCo simulations as one TorchRL ``EnvBase`` (``batch_size=[N]``).

One env step is one **control tick**: ``substeps`` MuJoCo steps (dt 2 ms) at a constant joint torque
(default 5: a 10 ms control period, :data:`DEFAULT_SUBSTEPS`).
The action is ``"action" [N, 7]`` joint torques (N·m), clipped to the actuator limits of the MJCF.

Observation keys (float32 by default, all world frame, metres / radians / N·m):

* ``"observation" [N, D]`` — the agent's task vector (the subclass defines it);
* ``("robot", …)`` — the controller's state: ``q``, ``qd`` ``[N, 7]``, ``mass_matrix [N, 7, 7]``
  (MuJoCo's joint-space inertia incl. armature, as ``mj_fullM`` gives it), ``bias [N, 7]``
  (``qfrc_bias``: Coriolis, centrifugal and gravity torques; the MJCF's joint damping is passive force,
  not bias), ``ee_position [N, 3]``, ``ee_rotation [N, 3, 3]``, ``base_position [N, 3]``,
  ``base_rotation [N, 3, 3]``;
* ``("obstacles", …)`` — ``sphere_centers [N, S, 3]``, ``sphere_radii [N, S]``, ``sphere_mask [N, S]``,
  ``plane_points [N, P, 3]``, ``plane_normals [N, P, 3]``, ``plane_mask [N, P]``, ``plane_hand_contact [N, P]``
  (1 where the hand may touch the plane without a collision, e.g. the door panel; masks are 0/1 floats),
  ``plane_velocities [N, P, 3]`` (m/s, of each plane's point) and ``plane_angular_velocities [N, P, 3]``
  (rad/s), world frame, zero for static planes (the door panel rotates about its hinge);
  the leaf names are exactly the context keys of :func:`rmp_torch.build_rmp_vices_tree`;
* ``("safety", …)`` — ``collision``, ``joint_limit``, ``diverged`` (bool ``[N, 1]``, this tick),
  ``collision_force [N, 1]`` (largest contact normal force of a counted contact this tick, N),
  and the episode's running ``collision_count``, ``joint_limit_count`` (int64 ``[N, 1]``, event onsets)
  and ``max_collision_force [N, 1]``.  They are part of every step's output, so an auto-reset
  (``step_and_maybe_reset``, collectors) never loses them: the ``"next"`` entry of the last step of an
  episode holds its totals.

Safety events (every tick):

* **collision** — a contact between a robot geom (base, links, hand) and any other geom, robot
  self-contacts included (MuJoCo already skips parent–child pairs), except pairs the task allows
  (:meth:`JacoBatchedEnv._allowed_contact_pairs`, e.g. hand–door handle).  A contact counts during
  the tick whose constraint solve gave it a force (``mj_contactForce``).
* **joint-limit event** — a limited joint within ``joint_limit_margin`` (default 0.1 rad, the VICES
  door task's value) of either end of its range.

Each event's *onset* (first tick of a run of ticks in the event) adds its penalty (default −50, VICES)
and increments its counter; with the default flags an event also terminates the episode, as in the
paper (the ablation switches termination off).

A diverging simulation (non-finite state, a joint faster than ``max_joint_speed``, or a MuJoCo
bad-state / arena-full warning, after which MuJoCo silently resets the data itself) is reset by
the env, flagged in ``("safety", "diverged")`` and terminated, with reward 0; its outputs are
those of the fresh state, never NaN.

Subclasses provide the task: the scene (:meth:`_build_task_scene`), per-env randomisation
(:meth:`_reset_task`), the observation vector (:meth:`_write_observation`), the reward and success
(:meth:`_task_step`), the allowed contacts and, for moving planes (a door panel), their per-tick
update (:meth:`_update_planes`).  Per-env randomness comes from ``self.rngs[i]``, numpy
generators seeded by :meth:`set_seed`, so the same seed and actions give identical rollouts.

Stepping is a Python loop over N ``MjData`` sharing one ``MjModel`` (MuJoCo's Python calls hold the
GIL, so threads do not help).  ``mujoco.rollout`` (a C loop over states, multi-threaded) is the
alternative to measure; it returns states and sensors but not the mass matrix and bias forces the
controller needs, so it would need a second Python pass over the data.  Per-tick Python work is kept
to: one torque copy, ``mj_step2``/``mj_step1`` and an ``ncon`` test per env, then one
``np.concatenate`` that gathers every env's sensors, bias forces, sparse inertia and warning counters,
vectorised numpy for events and rewards, and one tensor conversion per dtype
(``benchmarks/env.py`` measures it against a bare ``mj_step`` loop).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from envs import scene
from rmp_torch.robots import jaco2
from rmp_torch.robots.serial_robot import SerialRobot


def _forward_mujoco_warning(message: str) -> None:
    """MuJoCo's warnings as Python warnings: its default handler also appends them to ``MUJOCO_LOG.TXT`` in the working
    directory of whoever runs the env.  Divergence is detected from the warning counters, which count either way."""
    import warnings

    warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


if mujoco.get_mju_user_warning() is None:  # a handler the user set stays theirs
    mujoco.set_mju_user_warning(_forward_mujoco_warning)

#: MuJoCo warnings that mean the simulation state is unusable (on the bad-state ones MuJoCo resets the
#: data by itself; a full contact / constraint arena silently drops physics).
DIVERGENCE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_CONTACTFULL,
    mujoco.mjtWarning.mjWARN_CNSTRFULL,
)

#: Default control period: 5 MuJoCo steps of 2 ms = 10 ms per control tick, 5 ticks per 20 Hz agent
#: step.  Chosen by measurement (BENCHMARKS.md, "control rate"): at the top stiffness both controllers
#: track as well at 10 ms as at 2 ms, stay stable, and the safety benchmark's counts are unchanged,
#: while the controller costs 5× less per agent step.
DEFAULT_SUBSTEPS = 5
DEFAULT_TICKS_PER_AGENT_STEP = 5

BOOL_KEYS = ("done", "terminated", "truncated", ("safety", "collision"), ("safety", "joint_limit"), ("safety", "diverged"))
INT_KEYS = (("safety", "collision_count"), ("safety", "joint_limit_count"))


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


class _Layout:
    """Columns of a ``[N, width]`` buffer holding one row of named fields per env.

    All float outputs live in one float64 numpy buffer that the env updates in place; one
    ``torch.from_numpy(...).to(dtype, copy=True)`` and one ``torch.split`` per step turn it into every
    output tensor (views of one fresh storage), instead of one conversion per key.
    """

    def __init__(self, fields: Sequence[tuple[object, tuple[int, ...]]]) -> None:
        self.keys = [key for key, _ in fields]
        self.shapes = [shape for _, shape in fields]
        self.sizes = [int(np.prod(shape)) for shape in self.shapes]
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(int)
        self.width = int(self.offsets[-1])
        self._reshape = [i for i, shape in enumerate(self.shapes) if len(shape) > 1]

    def columns(self, key: object) -> slice:
        i = self.keys.index(key)
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    def numpy_views(self, buffer: np.ndarray) -> dict:
        """``key → [N, *shape]`` numpy views of ``buffer``."""
        n = buffer.shape[0]
        return {key: buffer[:, self.columns(key)].reshape(n, *shape) for key, shape in zip(self.keys, self.shapes)}

    def torch_views(self, tensor: torch.Tensor) -> list[torch.Tensor]:
        """``[N, *shape]`` views of ``tensor [N, width]``, in key order."""
        parts = list(tensor.split_with_sizes(self.sizes, dim=1))  # torch.split's Python wrapper costs ~4 µs more
        n = tensor.shape[0]
        for i in self._reshape:
            parts[i] = parts[i].view(n, *self.shapes[i])
        return parts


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


class JacoBatchedEnv(EnvBase):
    """N Jaco-2 simulations stepped in lock-step under joint torques; see the module docstring.

    Args:
        num_envs: ``N``.
        substeps: MuJoCo steps (2 ms each) per control tick; default 5 ⇒ a 10 ms control period
            (:data:`DEFAULT_SUBSTEPS`, chosen by ``benchmarks/control_rate.py``); 1 ⇒ 500 Hz as in VICES.
        max_ticks: episode length in control ticks (truncation); default 1024 agent steps.
        ticks_per_agent_step: control ticks per agent step of the agent-rate wrapper (default 5 ⇒ a 20 Hz
            policy at the 10 ms period; use 25 with ``substeps=1``); tasks divide their dense rewards by
            it so that an agent step's summed reward keeps VICES's per-step scale at any control rate.
        collision_penalty, joint_limit_penalty: reward added at each event's onset (VICES door: −50).
        terminate_on_collision, terminate_on_joint_limit: end the episode on an event (the paper's default).
        joint_limit_margin: distance to a limit (rad) that counts as a joint-limit event (VICES door: 0.1).
        reset_noise: reset posture = ``robot.home`` + uniform noise in ``±reset_noise`` rad, ``q̇ = 0``.
        max_joint_speed: a joint faster than this (rad/s) is treated as a diverged simulation.
        base_pos, base_quat: robot base pose in the world (m; w x y z); the floor is at ``z = 0``.
        dtype: dtype of the float outputs; the action may be any float dtype.
        device: device of the outputs.
        seed: seed for :meth:`set_seed` (``None``: fresh OS entropy).
        robot: the robot (default :func:`rmp_torch.robots.jaco2`).
    """

    #: sphere obstacle slots ``S`` (mocap spheres, parked when unused) and plane slots ``P``.
    n_spheres: int = 2
    n_planes: int = 1
    #: length ``D`` of the agent's observation vector.
    observation_size: int = 0

    def __init__(
        self,
        num_envs: int = 1,
        *,
        substeps: int = DEFAULT_SUBSTEPS,
        max_ticks: int = 1024 * DEFAULT_TICKS_PER_AGENT_STEP,
        ticks_per_agent_step: int = DEFAULT_TICKS_PER_AGENT_STEP,
        collision_penalty: float = -50.0,
        joint_limit_penalty: float = -50.0,
        terminate_on_collision: bool = True,
        terminate_on_joint_limit: bool = True,
        joint_limit_margin: float = 0.1,
        reset_noise: float = 0.02,
        max_joint_speed: float = 1e3,
        base_pos: Sequence[float] = (0.0, 0.0, 0.0),
        base_quat: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        robot: SerialRobot | None = None,
    ) -> None:
        if num_envs < 1 or substeps < 1 or max_ticks < 1 or ticks_per_agent_step < 1:
            raise ValueError("num_envs, substeps, max_ticks and ticks_per_agent_step must be >= 1")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating-point dtype, got {dtype}")
        for name, value, low in (("joint_limit_margin", joint_limit_margin, 0.0), ("reset_noise", reset_noise, 0.0)):
            if not (math.isfinite(value) and value >= low):
                raise ValueError(f"'{name}' must be a finite number >= {low}, got {value!r}")
        for name, value in (("max_joint_speed", max_joint_speed),):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"'{name}' must be a finite positive number, got {value!r}")
        for name, value in (("collision_penalty", collision_penalty), ("joint_limit_penalty", joint_limit_penalty)):
            if not math.isfinite(value):
                raise ValueError(f"'{name}' must be finite, got {value!r}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_envs, self.substeps, self.max_ticks = num_envs, substeps, max_ticks
        self.ticks_per_agent_step = ticks_per_agent_step
        self.collision_penalty, self.joint_limit_penalty = float(collision_penalty), float(joint_limit_penalty)
        self.terminate_on_collision, self.terminate_on_joint_limit = terminate_on_collision, terminate_on_joint_limit
        self.joint_limit_margin, self.reset_noise, self.max_joint_speed = joint_limit_margin, reset_noise, max_joint_speed
        self.float_dtype = dtype
        self._np_dtype = torch.empty((), dtype=dtype).numpy().dtype
        self.robot = robot if robot is not None else jaco2()

        spec = scene.robot_scene_spec(self.robot, base_pos, base_quat)
        scene.add_obstacle_slots(spec, self.n_spheres)
        self._build_task_scene(spec)
        self._allowed_pairs = list(self._allowed_contact_pairs())
        for k, (a, b) in enumerate(self._allowed_pairs):
            scene.add_pair_contact_sensor(spec, f"rmp_allowed_contact_{k}", a, b)
        self.model = spec.compile()
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self._index_model()
        self._allocate()
        self._setup_task()
        self._make_specs()
        self._set_seed(seed)
        self._reset_envs(np.arange(num_envs))
        # the construction's reset drew each env's first scene: seed again, so that the first reset() starts from the
        # same scenes as ``set_seed(seed); reset()`` does
        self._set_seed(seed)

    # ---- subclass hooks -------------------------------------------------------------------------
    def _build_task_scene(self, spec: mujoco.MjSpec) -> None:
        """Add the task's bodies, markers and sensors to ``spec`` (robot, floor, lights and obstacle slots are there)."""

    def _allowed_contact_pairs(self) -> list[tuple[str, str]]:
        """Geom-name pairs (robot geom, task-object geom) whose contacts are not collisions (hand on a handle)."""
        return []

    def _setup_task(self) -> None:
        """Look up task ids in the compiled ``self.model`` and allocate task state (before the first reset)."""

    def _reset_task(self, env_ids: np.ndarray) -> None:
        """Randomise the task of ``env_ids`` with ``self.rngs[i]``: fill rows of ``self.sphere_centers``,
        ``self.sphere_mask`` and the plane arrays, move markers, set task-object states in ``self.datas[i]``
        (the arm is at its reset posture, ``mj_forward`` follows)."""

    def _task_step(self) -> tuple[np.ndarray, np.ndarray]:
        """After a tick: ``(reward [N] float64, success [N] bool)`` of every env, updating task progress.
        ``self.arm`` holds the new state and ``self.ticks`` the ticks elapsed, this tick included."""
        return np.zeros(self.num_envs), np.zeros(self.num_envs, dtype=bool)

    def _write_observation(self, out: np.ndarray) -> None:
        """Write the agent's observation ``[N, D]`` (float64) of the current state into ``out``
        (``self.observation_buffer``), after every tick and reset.  Parts that change only on resets or
        task events may instead be written into ``self.observation_buffer`` when they change."""

    def _update_planes(self) -> bool:
        """Per-tick hook for moving planes (a door panel): after every tick, reset and :meth:`refresh`
        (after :meth:`_write_observation`), rewrite rows of ``self.plane_points`` / ``self.plane_normals``
        (and their rates ``self.plane_velocities`` / ``self.plane_angular_velocities``)
        from the current state and return ``True`` so the outputs are updated; the default (static planes,
        written only on resets) returns ``False``."""
        return False

    # ---- public helpers -------------------------------------------------------------------------
    def sensor(self, name: str) -> np.ndarray:
        """``[N, dim]`` float64 view of sensor ``name`` in the last gathered state."""
        sid = self.model.sensor(name).id
        start = int(self.model.sensor_adr[sid])
        return self._gather[:, start : start + int(self.model.sensor_dim[sid])]

    def set_spheres(self, env_ids: Sequence[int] | np.ndarray, centers: np.ndarray, mask: np.ndarray) -> None:
        """Place the sphere slots of ``env_ids``: ``centers [k, S, 3]`` (m, world), ``mask [k, S]`` (masked-out
        spheres are parked), then recompute those envs' contacts and outputs (``mj_forward``)."""
        ids = np.asarray(env_ids, dtype=int).reshape(-1)
        self.sphere_centers[ids] = centers
        self.sphere_mask[ids] = mask
        for i in ids:
            self._place_spheres(int(i))
        self._write_static_outputs(ids)
        self.refresh(ids)

    def refresh(self, env_ids: Sequence[int] | np.ndarray | None = None) -> None:
        """``mj_forward`` after editing ``self.datas[i]`` by hand, then re-gather the state and outputs."""
        ids = range(self.num_envs) if env_ids is None else np.asarray(env_ids, dtype=int).reshape(-1)
        for i in ids:
            mujoco.mj_forward(self.model, self.datas[int(i)])
        self._gather_state()
        self._write_dynamic_outputs()

    def current_state(self) -> TensorDictBase:
        """The observation tensordict of the current state (what :meth:`reset` returns, without resetting)."""
        return self._make_tensordict(with_reward=False)

    # ---- model bookkeeping ----------------------------------------------------------------------
    def _index_model(self) -> None:
        model, robot = self.model, self.robot
        dof = robot.dof
        joint_ids = np.array([model.joint(name).id for name in robot.joint_names])
        vadr = model.jnt_dofadr[joint_ids]
        # The arm's velocities must be one contiguous block so per-env views are plain slices.
        if not np.all(np.diff(vadr) == 1):
            raise ValueError("the robot's joints must have contiguous dof addresses in the scene")
        self._q0, self._v0 = int(model.jnt_qposadr[joint_ids[0]]), int(vadr[0])
        if model.nu < dof or not np.array_equal(model.actuator_trnid[:dof, 0], joint_ids):
            raise ValueError("the scene's first actuators must be the robot's motors, in joint order")
        if model.sensor(f"{scene.SENSOR_Q}_{robot.joint_names[0]}").adr[0] != 0:
            raise ValueError("the robot's sensors must come first in the scene (scene.robot_scene_spec adds them)")
        self.torque_limits = np.asarray(robot.torque_limits, dtype=np.float64)
        self._torque_low = -self.torque_limits
        self._robot_geoms = scene.robot_geom_mask(model, robot)
        self._pair_table = scene.collision_pair_table(model, self._robot_geoms, self._allowed_pairs)
        self._sphere_mocap = [int(model.body_mocapid[model.body(scene.obstacle_body_name(s)).id]) for s in range(self.n_spheres)]
        self._sphere_radius = np.array([model.geom(scene.obstacle_geom_name(s)).size[0] for s in range(self.n_spheres)])
        base = model.body(robot.base_body).id
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        self.base_position = data.xpos[base].copy()
        self.base_rotation = data.xmat[base].reshape(3, 3).copy()
        self._mass_index = dense_block_index(model, self._v0, dof)

    def _allocate(self) -> None:
        """Per-env numpy views into MuJoCo's memory and the preallocated step buffers."""
        n, dof, model = self.num_envs, self.robot.dof, self.model
        s, p = self.n_spheres, self.n_planes
        v0 = self._v0
        # Gathered per tick by one np.concatenate over these views (they alias MjData memory).
        self._views = []
        for d in self.datas:
            self._views += [d.sensordata, d.qfrc_bias[v0 : v0 + dof], d.M, d.warning.number]
        self._bias_col = model.nsensordata
        self._mass_col = self._bias_col + dof
        # d.M is MuJoCo's sparse CSR inertia, model.nC entries: fewer than model.nM in some scenes (a free joint: block task)
        self._warn_col = self._mass_col + self.datas[0].M.size
        self._gather = np.zeros((n, self._warn_col + mujoco.mjtWarning.mjNWARNING))
        self._gather_flat = self._gather.reshape(-1)
        # absolute indices of the dense inertia entries in the flat gather buffer: one np.take for all envs
        self._mass_take = np.arange(n)[:, None] * self._gather.shape[1] + (self._mass_col + self._mass_index)[None]
        self._mass_tmp = np.zeros((n, dof * dof))
        self._data_ids = {id(d): i for i, d in enumerate(self.datas)}
        self._ctrl_views = [d.ctrl[:dof] for d in self.datas]
        self._ctrl = np.zeros((n, dof))
        self._ctrl_rows = list(self._ctrl)
        contact = self.model.sensor(scene.SENSOR_ROBOT_CONTACT).adr[0]
        self._contact_found = [row[contact : contact + 1] for row in (d.sensordata for d in self.datas)]
        self._allowed_found = [int(model.sensor(f"rmp_allowed_contact_{k}").adr[0]) for k in range(len(self._allowed_pairs))]

        self._float_layout = layout = _Layout(
            [
                ("observation", (self.observation_size,)),
                # q, qd, ee_position in sensordata order: one block copy per tick
                (("robot", "q"), (dof,)),
                (("robot", "qd"), (dof,)),
                (("robot", "ee_position"), (3,)),
                (("robot", "bias"), (dof,)),
                (("robot", "mass_matrix"), (dof, dof)),
                (("robot", "ee_rotation"), (3, 3)),
                (("robot", "base_position"), (3,)),
                (("robot", "base_rotation"), (3, 3)),
                (("obstacles", "sphere_centers"), (s, 3)),
                (("obstacles", "sphere_radii"), (s,)),
                (("obstacles", "sphere_mask"), (s,)),
                (("obstacles", "plane_points"), (p, 3)),
                (("obstacles", "plane_normals"), (p, 3)),
                (("obstacles", "plane_mask"), (p,)),
                (("obstacles", "plane_hand_contact"), (p,)),
                (("obstacles", "plane_velocities"), (p, 3)),
                (("obstacles", "plane_angular_velocities"), (p, 3)),
                (("safety", "collision_force"), (1,)),
                (("safety", "max_collision_force"), (1,)),
                ("reward", (1,)),
            ]
        )
        self._out = np.zeros((n, layout.width))
        self._outv = layout.numpy_views(self._out)
        self.observation_buffer = self._outv["observation"]
        q_cols = layout.columns(("robot", "q"))
        self._state_block = self._out[:, q_cols.start : q_cols.start + 2 * dof + 3]
        self._safety_cols = np.r_[layout.columns(("safety", "collision_force")), layout.columns(("safety", "max_collision_force"))]
        self._mass_flat = self._out[:, layout.columns(("robot", "mass_matrix"))]
        self._bool_layout = _Layout([(key, (1,)) for key in BOOL_KEYS])
        self._bools = np.zeros((n, self._bool_layout.width), dtype=bool)
        self._int_layout = _Layout([(key, (1,)) for key in INT_KEYS])
        self._ints = np.zeros((n, self._int_layout.width), dtype=np.int64)
        self._groups = [key[0] if isinstance(key, tuple) else None for key in layout.keys + self._bool_layout.keys + self._int_layout.keys]
        self._leaves = [key[1] if isinstance(key, tuple) else key for key in layout.keys + self._bool_layout.keys + self._int_layout.keys]

        sensor = self.sensor
        g = self._gather
        ee_pos = sensor(scene.SENSOR_EE_POS)
        if ee_pos.base is not g or sensor(f"{scene.SENSOR_QD}_{self.robot.joint_names[0]}")[0].size != 1:
            raise AssertionError("sensor views must alias the gather buffer")
        self.arm = ArmState(
            q=g[:, 0:dof],
            qd=g[:, dof : 2 * dof],
            bias=g[:, self._bias_col : self._bias_col + dof],
            mass_matrix=self._outv[("robot", "mass_matrix")],
            ee_position=ee_pos,
            ee_quat=sensor(scene.SENSOR_EE_QUAT),
            ee_rotation=self._outv[("robot", "ee_rotation")],
            ee_linvel=sensor(scene.SENSOR_EE_LINVEL),
            ee_angvel=sensor(scene.SENSOR_EE_ANGVEL),
        )
        x_axis = int(model.sensor(scene.SENSOR_EE_XAXIS).adr[0])
        self._axes = g[:, x_axis : x_axis + 9].reshape(n, 3, 3)

        # task-owned obstacle geometry (rows rewritten on reset)
        self.sphere_centers = np.tile(np.asarray(scene.PARKED_POSITION), (n, s, 1))
        self.sphere_mask = np.zeros((n, s))
        self.plane_points = np.zeros((n, p, 3))
        self.plane_normals = np.tile([0.0, 0.0, 1.0], (n, p, 1))
        self.plane_mask = np.zeros((n, p))
        self.plane_hand_contact = np.zeros((n, p))  # set by a task whose hand may touch a plane (the door)
        self.plane_velocities = np.zeros((n, p, 3))  # set by a task whose planes move (:meth:`_update_planes`)
        self.plane_angular_velocities = np.zeros((n, p, 3))

        # episode bookkeeping
        self.ticks = np.zeros(n, dtype=np.int64)
        self._collision = np.zeros(n, dtype=bool)
        self._collision_force = np.zeros(n)
        self._prev_collision = np.zeros(n, dtype=bool)
        self._prev_joint_limit = np.zeros(n, dtype=bool)
        self._events_pending = False  # any True in the _prev_* or per-tick flag arrays (else skip their upkeep)
        self._diverged_pending = False  # the diverged column of the flags holds a True
        self._collision_count = np.zeros(n, dtype=np.int64)
        self._joint_limit_count = np.zeros(n, dtype=np.int64)
        self._max_force = np.zeros(n)
        self._force = np.zeros(6)
        limited = self.robot.limited
        # |q − mid| > half ⇔ q outside [lower + margin, upper − margin]; only limited joints are tested
        limited_ids = np.flatnonzero(limited)
        lo = self.robot.joint_lower[limited_ids] + self.joint_limit_margin
        hi = self.robot.joint_upper[limited_ids] - self.joint_limit_margin
        steps = np.diff(limited_ids)
        # a strided slice (a view) when the limited joints are evenly spaced, as the Jaco's 2, 4, 6 are
        evenly = len(limited_ids) > 1 and np.all(steps == steps[0])
        self._limited = slice(int(limited_ids[0]), int(limited_ids[-1]) + 1, int(steps[0])) if evenly else limited_ids
        self._limit_mid, self._limit_half = (lo + hi) / 2, (hi - lo) / 2
        self._divergence_cols = self._warn_col + np.array([int(w) for w in DIVERGENCE_WARNINGS])

    def _make_specs(self) -> None:
        n, dof, dtype, device = self.num_envs, self.robot.dof, self.float_dtype, self.device
        s, p = self.n_spheres, self.n_planes
        shape = torch.Size([n])

        def box(*dims: int) -> Unbounded:
            return Unbounded(shape=(n, *dims), dtype=dtype, device=device)

        def flag() -> Categorical:
            return Categorical(2, shape=(n, 1), dtype=torch.bool, device=device)

        def mask(k: int) -> Bounded:
            return Bounded(0.0, 1.0, shape=(n, k), dtype=dtype, device=device)

        def counter() -> Unbounded:
            return Unbounded(shape=(n, 1), dtype=torch.int64, device=device)

        robot = Composite(
            q=box(dof),
            qd=box(dof),
            mass_matrix=box(dof, dof),
            bias=box(dof),
            ee_position=box(3),
            ee_rotation=box(3, 3),
            base_position=box(3),
            base_rotation=box(3, 3),
            shape=shape,
            device=device,
        )
        obstacles = Composite(
            sphere_centers=box(s, 3),
            sphere_radii=box(s),
            sphere_mask=mask(s),
            plane_points=box(p, 3),
            plane_normals=box(p, 3),
            plane_mask=mask(p),
            plane_hand_contact=mask(p),
            plane_velocities=box(p, 3),
            plane_angular_velocities=box(p, 3),
            shape=shape,
            device=device,
        )
        safety = Composite(
            collision=flag(),
            joint_limit=flag(),
            diverged=flag(),
            collision_force=box(1),
            max_collision_force=box(1),
            collision_count=counter(),
            joint_limit_count=counter(),
            shape=shape,
            device=device,
        )
        self.observation_spec = Composite(
            observation=box(self.observation_size), robot=robot, obstacles=obstacles, safety=safety, shape=shape, device=device
        )
        limits = torch.as_tensor(self.torque_limits, dtype=dtype).expand(n, dof)
        self.action_spec = Bounded(-limits, limits, shape=(n, dof), dtype=dtype, device=device)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=dtype, device=device)
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=shape, device=device)

    # ---- TorchRL API ----------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        # One independent stream per env: env i's scenes depend only on (seed, i).
        self.rngs = [np.random.default_rng(child) for child in np.random.SeedSequence(seed).spawn(self.num_envs)]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            ids = np.arange(self.num_envs)
        else:
            ids = np.flatnonzero(reset.reshape(self.num_envs, -1).any(-1).cpu().numpy())
        if len(ids):
            self._reset_envs(ids)
        self._bools[:] = False
        return self._make_tensordict(with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach()
        if not action.is_floating_point():  # an int or bool tensor is a bug upstream, never a torque
            raise TypeError(f"'action' (joint torques, N·m) must be a floating-point tensor, got dtype {action.dtype}")
        if tuple(action.shape) != (self.num_envs, self.robot.dof):
            raise ValueError(f"'action' (joint torques) must have shape [{self.num_envs}, {self.robot.dof}], got {list(action.shape)}")
        torques = action.cpu().numpy().reshape(self.num_envs, -1)
        # one float64 sum is non-finite iff some torque is NaN/inf (float32 maxima cannot overflow it)
        if not math.isfinite(torques.sum(dtype=np.float64)):
            raise ValueError("'action' contains NaN or inf joint torques")
        np.clip(torques, self._torque_low, self.torque_limits, out=self._ctrl)
        partial = tensordict.get("_step", None)
        stepped = None if partial is None else partial.reshape(self.num_envs).cpu().numpy().astype(bool)
        if self._events_pending:
            self._collision[:] = False
            self._collision_force[:] = 0.0
        self._simulate(None if stepped is None else np.flatnonzero(stepped))
        self._gather_state()
        self.ticks += 1 if stepped is None else stepped
        self._post_tick(stepped)
        return self._make_tensordict(with_reward=True)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # EnvBase's version reshapes the reward to the reward spec's shape and fills missing done keys;
        # _make_tensordict already writes every done key and the reward at their spec shapes, so the
        # only remaining work is the optional type checks.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    # ---- simulation -----------------------------------------------------------------------------
    def _simulate(self, env_ids: np.ndarray | None) -> None:
        """``substeps`` MuJoCo steps per env at constant torque.

        ``mj_step`` is split into ``mj_step2`` (actuation, constraint solve, integration) and
        ``mj_step1`` (kinematics, collisions, inertia, bias forces, sensors of the *new* state), so
        after a tick everything MuJoCo derived belongs to the state the observation reports, for the
        cost of one ``mj_step``.  Contacts are looked at between the two halves, when ``efc_force``
        holds the forces the solver applied to them in this substep.
        """
        m, step1, step2 = self.model, mujoco.mj_step1, mujoco.mj_step2
        items = zip(self.datas, self._ctrl_views, self._ctrl_rows)
        if env_ids is not None:
            items = [(self.datas[i], self._ctrl_views[i], self._ctrl_rows[i]) for i in env_ids]
        if self.substeps == 1:  # the common case, without the inner loop
            for d, ctrl_view, ctrl in items:
                ctrl_view[...] = ctrl  # [...] is cheaper than [:] for numpy
                step2(m, d)
                if d.ncon:
                    self._check_contacts(d)
                step1(m, d)
            return
        for d, ctrl_view, ctrl in items:
            ctrl_view[...] = ctrl
            for _ in range(self.substeps):
                step2(m, d)
                if d.ncon:
                    self._check_contacts(d)
                step1(m, d)

    def _check_contacts(self, d: mujoco.MjData) -> None:
        """Classify ``d``'s contacts (called only when there are some) and record collisions and forces."""
        i = self._data_ids[id(d)]
        robot_found = self._contact_found[i][0]
        if robot_found == 0:
            return  # contacts between other bodies only (robot-contact sensor, computed in mj_step2)
        if self._allowed_found and robot_found <= sum(d.sensordata[k] for k in self._allowed_found):
            return  # every robot contact is an allowed pair (those sensors count the same contact list)
        contact = d.contact
        hits = np.flatnonzero(self._pair_table[contact.geom1, contact.geom2] & (contact.exclude == 0))
        if len(hits) == 0:
            return
        force = self._force
        largest = self._collision_force[i]
        for c in hits:
            mujoco.mj_contactForce(self.model, d, int(c), force)
            largest = max(largest, abs(force[0]))
        self._collision[i] = True
        self._collision_force[i] = largest
        self._events_pending = True

    def _gather_state(self) -> None:
        """Copy sensors, bias forces, sparse inertia and warning counters of all envs into ``self._gather``
        (one C loop), then unpack the rotation and the dense mass matrix."""
        np.concatenate(self._views, out=self._gather_flat, casting="unsafe")
        self.arm.ee_rotation[:] = self._axes.transpose(0, 2, 1)
        np.take(self._gather_flat, self._mass_take, out=self._mass_tmp)
        self._mass_flat[:] = self._mass_tmp

    def _place_spheres(self, i: int) -> None:
        d = self.datas[i]
        parked = self.sphere_mask[i] == 0
        self.sphere_centers[i][parked] = scene.PARKED_POSITION
        for s, mocap in enumerate(self._sphere_mocap):
            d.mocap_pos[mocap] = self.sphere_centers[i, s]

    def _reset_envs(self, env_ids: np.ndarray) -> None:
        """Fresh episode for ``env_ids``: home posture + noise, task randomisation, counters cleared."""
        dof = self.robot.dof
        home = np.asarray(self.robot.home, dtype=np.float64)
        for i in env_ids:
            d = self.datas[i]
            # mj_resetData also clears warm start, warnings, time and mocap poses: same seed ⇒ same rollout.
            mujoco.mj_resetData(self.model, d)
            d.qpos[self._q0 : self._q0 + dof] = home + self.rngs[i].uniform(-self.reset_noise, self.reset_noise, dof)
        self._reset_task(env_ids)
        for i in env_ids:
            self._place_spheres(int(i))
            mujoco.mj_forward(self.model, self.datas[i])
        for array in (self.ticks, self._prev_collision, self._prev_joint_limit, self._collision_count, self._joint_limit_count):
            array[env_ids] = 0
        for array in (self._max_force, self._collision, self._collision_force):
            array[env_ids] = 0
        self._gather_state()
        self._write_static_outputs(env_ids)
        self._write_dynamic_outputs()
        self._write_safety_outputs()

    # ---- events, reward, outputs ----------------------------------------------------------------
    def _detect_divergence(self) -> np.ndarray | None:
        """``[N]`` bool of diverged envs, or ``None`` when there are none (the common case: four whole-array reductions)."""
        g, qd = self._gather, self.arm.qd
        # one sum over the whole (contiguous) gather is non-finite iff some state entry is NaN/inf (or the
        # state is astronomically large: diverged too); the warning counters in it are small finite counts
        limit = self.max_joint_speed
        if math.isfinite(g.sum()) and not g[:, self._warn_col :].any() and qd.max() <= limit and qd.min() >= -limit:
            return None
        state = g[:, : self._warn_col]
        diverged = ~np.isfinite(state).all(axis=1) | (g[:, self._divergence_cols] > 0).any(axis=1) | ~(np.abs(qd) <= limit).all(axis=1)
        return diverged if diverged.any() else None  # e.g. only a harmless warning (inertia) was raised

    def _post_tick(self, stepped: np.ndarray | None) -> None:
        diverged = self._detect_divergence()
        if diverged is not None:
            # The task must not see garbage (rewards, progress): show it the home posture until the reset below.
            self._gather[diverged, : self._warn_col] = 0.0
            self.arm.q[diverged] = np.asarray(self.robot.home)
            self.arm.ee_rotation[diverged] = np.eye(3)
            self._collision[diverged] = False
        outside = np.abs(self.arm.q[:, self._limited] - self._limit_mid) > self._limit_half
        joint_limit = outside.any(axis=1) if outside.any() else None
        if joint_limit is not None and diverged is not None:
            joint_limit &= ~diverged
        if joint_limit is not None and stepped is not None:
            joint_limit &= stepped
        if stepped is not None:
            self._collision &= stepped

        reward, terminated = self._task_step()
        bools = self._bools
        if self._events_pending or joint_limit is not None:
            reward, terminated = self._safety_events(reward, terminated, joint_limit)
        truncated = self.ticks >= self.max_ticks
        if diverged is not None:
            terminated = terminated | diverged
            reward[diverged] = 0.0
        if stepped is not None:
            reward[~stepped] = 0.0
            terminated = terminated & stepped
            truncated &= stepped
        self._outv["reward"][:, 0] = reward
        bools[:, 1] = terminated
        bools[:, 2] = truncated
        np.logical_or(terminated, truncated, out=bools[:, 0])
        if diverged is None:
            if self._diverged_pending:
                bools[:, 5] = self._diverged_pending = False
            self._write_dynamic_outputs()
            return
        bools[:, 5] = diverged
        self._diverged_pending = True
        self._write_safety_outputs()
        ids = np.flatnonzero(diverged)
        # the step output keeps the ended episode's counts and forces; the reset clears the env's own
        ints, forces = self._ints[ids].copy(), self._out[np.ix_(ids, self._safety_cols)]
        self._reset_envs(ids)
        self._ints[ids], self._out[np.ix_(ids, self._safety_cols)] = ints, forces
        self._events_pending = True

    def _safety_events(self, reward: np.ndarray, terminated: np.ndarray, joint_limit: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Flags, onsets, counters, penalties and terminations of collisions and joint-limit events."""
        collision = self._collision
        if joint_limit is None:
            joint_limit = np.zeros(self.num_envs, dtype=bool)
        collision_onset = collision & ~self._prev_collision
        joint_limit_onset = joint_limit & ~self._prev_joint_limit
        self._prev_collision[:] = collision
        self._prev_joint_limit[:] = joint_limit
        self._collision_count += collision_onset
        self._joint_limit_count += joint_limit_onset
        np.maximum(self._max_force, self._collision_force, out=self._max_force)
        reward = reward + self.collision_penalty * collision_onset + self.joint_limit_penalty * joint_limit_onset
        if self.terminate_on_collision:
            terminated = terminated | collision
        if self.terminate_on_joint_limit:
            terminated = terminated | joint_limit
        self._bools[:, 3] = collision
        self._bools[:, 4] = joint_limit
        self._events_pending = bool(collision.any() or joint_limit.any())
        self._write_safety_outputs()
        return reward, terminated

    def _write_safety_outputs(self) -> None:
        self._outv[("safety", "collision_force")][:, 0] = self._collision_force
        self._outv[("safety", "max_collision_force")][:, 0] = self._max_force
        self._ints[:, 0] = self._collision_count
        self._ints[:, 1] = self._joint_limit_count

    def _write_dynamic_outputs(self) -> None:
        """Per-tick float outputs not unpacked by :meth:`_gather_state`: q, q̇, EE position, bias, observation
        (and moving planes, :meth:`_update_planes`)."""
        self._state_block[:] = self._gather[:, : self._state_block.shape[1]]
        self._outv[("robot", "bias")][:] = self.arm.bias
        self._write_observation(self._outv["observation"])
        if self._update_planes():
            self._outv[("obstacles", "plane_points")][:] = self.plane_points
            self._outv[("obstacles", "plane_normals")][:] = self.plane_normals
            self._outv[("obstacles", "plane_velocities")][:] = self.plane_velocities
            self._outv[("obstacles", "plane_angular_velocities")][:] = self.plane_angular_velocities

    def _write_static_outputs(self, env_ids: np.ndarray) -> None:
        """Outputs that change only on reset: base pose and obstacle geometry of ``env_ids``."""
        o = self._outv
        o[("robot", "base_position")][env_ids] = self.base_position
        o[("robot", "base_rotation")][env_ids] = self.base_rotation
        o[("obstacles", "sphere_centers")][env_ids] = self.sphere_centers[env_ids]
        o[("obstacles", "sphere_radii")][env_ids] = self._sphere_radius
        o[("obstacles", "sphere_mask")][env_ids] = self.sphere_mask[env_ids]
        o[("obstacles", "plane_points")][env_ids] = self.plane_points[env_ids]
        o[("obstacles", "plane_normals")][env_ids] = self.plane_normals[env_ids]
        o[("obstacles", "plane_mask")][env_ids] = self.plane_mask[env_ids]
        o[("obstacles", "plane_hand_contact")][env_ids] = self.plane_hand_contact[env_ids]
        o[("obstacles", "plane_velocities")][env_ids] = self.plane_velocities[env_ids]
        o[("obstacles", "plane_angular_velocities")][env_ids] = self.plane_angular_velocities[env_ids]

    def _make_tensordict(self, with_reward: bool) -> TensorDictBase:
        """One tensor per dtype from the numpy buffers (fresh storage each call), split into keyed views."""
        # numpy's single-threaded cast: torch's .to() goes multi-threaded above 32k elements, and waking
        # its worker threads between MuJoCo loops cost milliseconds per call on a busy 2-core machine
        values = self._float_layout.torch_views(torch.from_numpy(self._out.astype(self._np_dtype)))
        values += self._bool_layout.torch_views(torch.from_numpy(self._bools.copy()))
        values += self._int_layout.torch_views(torch.from_numpy(self._ints.copy()))
        robot: dict = {}
        obstacles: dict = {}
        safety: dict = {}
        source: dict = {"robot": None, "obstacles": None, "safety": None}  # the key order of the previous versions
        groups = {None: source, "robot": robot, "obstacles": obstacles, "safety": safety}
        for group, leaf, value in zip(self._groups, self._leaves, values):
            groups[group][leaf] = value
        if not with_reward:
            del source["reward"]
        # _new_unsafe skips re-validating shapes we built ourselves (as torchrl's brax and
        # mujoco_playground wrappers do); nested=False: the values are already tensors / tensordicts
        batch = self.batch_size
        new = TensorDict._new_unsafe
        source["robot"] = new(robot, batch_size=batch, nested=False)
        source["obstacles"] = new(obstacles, batch_size=batch, nested=False)
        source["safety"] = new(safety, batch_size=batch, nested=False)
        out = new(source, batch_size=batch, nested=False)
        return out if self.device == torch.device("cpu") else out.to(self.device)
