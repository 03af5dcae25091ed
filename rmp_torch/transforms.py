"""TorchRL transforms: the agent's VICES command → joint torques, and the agent-rate hold loop.

* :class:`VICESTransform` / :class:`RMPVICESTransform` — the inverse path turns the agent's 12-D
  action in ``[−1, 1]`` (docs/maths.md §6: Δp, Δr, position and orientation stiffness) into joint torques
  ``"action" [*B, 7]`` for a torque env (:class:`envs.base.JacoBatchedEnv`), reading the controller's
  state from the tensordict (``("robot", …)`` and ``("obstacles", …)`` keys), so the same transform
  works in-process, around a ``ParallelEnv`` and inside its workers.
* :class:`AgentRateTransform` — one agent step = ``ticks`` control ticks: the goal pose and gains
  set by the agent's action are **held**, and the controller is re-evaluated on the *current* state
  at every tick; rewards are summed and safety events aggregated over the ticks; an env that ends
  during the ticks stops there.

Usage (the paper's setting: 20 Hz agent, controller at the env's control rate)::

    env = TransformedEnv(TrajFollowEnv(num_envs=8), Compose(RMPVICESTransform(), AgentRateTransform(25)))

Order matters: in a ``Compose`` inverses run last → first, so the controller goes first (nearest
the env) and the agent-rate transform after it (docs/modelling.md, Tool notes).  TorchRL's ``FrameSkipTransform``
re-sends the first tick's input tensordict on every repeat, so a controller would see a stale state
(and recompute the goal from it): that is why the hold loop is written here.

How the hold works: on the first tick the controller computes the goal from the action and the EE
pose and writes it under ``("controller", …)`` in the tensordict it passes to the env;
:class:`AgentRateTransform` copies those keys into each later tick's input, and a controller that
finds ``("controller", "goal_position")`` in its input uses the held goal instead of the action.
The collected (outer) tensordicts never contain these keys: only ``("controller",
"clipped_fraction")`` (share of joint torques clipped to the actuator limits, ``[*B, 1]``, averaged
over the agent step's ticks) is written to the env's output.

Learned metrics (docs/maths.md §7): ``RMPVICESTransform(learn_metric=True)`` takes a 25-D action, the VICES
command followed by the 13 metric parameters of :mod:`rmp_torch.metric` (attractor Cholesky factors and
a collision-metric scale, neutral at 0); the metrics are held like the goal (:data:`METRIC_KEYS`).

Inside a replay buffer (a ``Compose`` that no env owns) the controller transforms are the identity
in both directions: a buffer calls ``inv`` on ``extend`` (docs/modelling.md, Tool notes) and must store the
agent's actions, not torques.
"""

from __future__ import annotations

import math
import warnings

import torch
from pytorch_kinematics.transforms import matrix_to_axis_angle
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, Transform
from torchrl.envs.batched_envs import BatchedEnvBase
from torchrl.envs.transforms import Compose

from rmp_torch.checks import check_tensor
from rmp_torch.control import (
    ACCELERATION_NAME,
    GOAL_NAMES,
    METRIC_NAMES,
    Controller,
    InverseDynamicsController,
    RMPVICESController,
    VICESCommandController,
    VICESController,
)
from rmp_torch.control import VICES_ACTION_SIZE as VICES_ACTION_SIZE  # re-exported
from rmp_torch.controllers import (
    clip_torques,
)
from rmp_torch.metric import (
    COLLISION_SCALE,
    DIAGONAL_SCALE,
    OFF_DIAGONAL_SCALE,
)
from rmp_torch.robots import jaco2
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.schema import CONTROLLER, OBSTACLE_KEYS, OPTIONAL_OBSTACLE_KEYS, ROBOT_KEYS
from rmp_torch.tree import RMPTree
from rmp_torch.tree_config import DEFAULT_TREE_OPTIONS as DEFAULT_TREE_OPTIONS  # re-exported: its historic home
from rmp_torch.tree_config import RMPVICESTreeConfig
from rmp_torch.vec import axis_angle_to_matrix

#: The held command, written by a controller on the first tick of an agent step.
GOAL_KEYS = tuple((CONTROLLER, name) for name in GOAL_NAMES)
#: The held metrics of ``RMPVICESTransform(learn_metric=True)`` (absent otherwise).
METRIC_KEYS = tuple((CONTROLLER, name) for name in METRIC_NAMES)
#: The held joint acceleration of :class:`InverseDynamicsTransform` (absent otherwise).
HELD_ACCELERATION_KEY = (CONTROLLER, ACCELERATION_NAME)
CLIPPED_KEY = ("controller", "clipped_fraction")
#: The orientation goal carried from one agent step to the next (``hold_rotation_goal=True``), ``[*B, 3, 3]`` world.
HELD_ROTATION_KEY = (CONTROLLER, "held_goal_rotation")
#: A caller's partial-step mask, kept by :class:`AgentRateTransform` for its later ticks.
_CALLER_STEP_KEY = "_agent_rate_step"


def _get(tensordict: TensorDictBase, key: tuple[str, ...] | str, user: str) -> Tensor:
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{user} needs the key {key!r} in the tensordict; it has {sorted(map(str, tensordict.keys(True, True)))}")
    return value


class ControllerTransform(Transform):
    """TorchRL glue of a :class:`rmp_torch.control.Controller`: the agent's action → joint torques, in an env.

    On the first tick of an agent step the controller's :meth:`~rmp_torch.control.Controller.command` is written
    under ``"controller"`` (:attr:`command_keys`); on every tick :meth:`~rmp_torch.control.Controller.torques` of
    the state and that held command, clipped to the robot's torque limits, replaces the action (the clipped share in
    ``("controller", "clipped_fraction")``).  Subclasses name their controller class (:attr:`controller_class`).

    Args:
        robot: the robot (default :func:`rmp_torch.robots.jaco2`); its MJCF gives the torque limits.
        controller: a ready controller (then ``robot`` and the controller options are not used).
        action_key: the action entry (agent side and env side).
        robot_key, obstacles_key: sub-tensordicts holding the controller's state.
        compute_dtype: dtype of the controller's arithmetic (``None``: the state's dtype); torques are
            cast back to the state's dtype.
        hold_rotation_goal: apply the action's rotation to the last agent step's orientation goal instead of the
            hand's reached orientation (the VICES default, ``False``), carried in :data:`HELD_ROTATION_KEY` and set
            to the hand's orientation at reset.  Why: re-anchored every agent step, the goal follows whatever the hand
            has reached, so a hand pivoted by contact stays pivoted; the RMP tree's ``τ = M q̈`` (the coupled
            operational-space law) pivots a hand pressed on the block until the wrist meets its limit
            (``tests/test_push_orientation.py``).  A held goal keeps the attractor pulling back.
        max_rotation_lag: with ``hold_rotation_goal``, the held goal is first brought within this angle (rad) of the
            reached orientation, so that a goal the hand cannot follow does not wind up.
        controller_options: the controller class's keyword arguments (e.g. ``position_scale``, ``rotation_scale``,
            ``stiffness_range``: the action scaling, docs/maths.md §6).
    """

    invertible = True
    controller_class: type[Controller] = VICESCommandController

    def __init__(
        self,
        robot: SerialRobot | None = None,
        *,
        controller: Controller | None = None,
        action_key: str = "action",
        robot_key: str = "robot",
        obstacles_key: str = "obstacles",
        compute_dtype: torch.dtype | None = None,
        hold_rotation_goal: bool = False,
        max_rotation_lag: float = 0.5,
        **controller_options: object,
    ) -> None:
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key], out_keys_inv=[action_key])
        if not isinstance(hold_rotation_goal, bool):
            raise ValueError(f"'hold_rotation_goal' must be true or false, got {hold_rotation_goal!r}")
        if isinstance(max_rotation_lag, bool) or not (isinstance(max_rotation_lag, (int, float)) and 0 < max_rotation_lag < math.pi):
            raise ValueError(f"'max_rotation_lag' must be an angle in (0, π) rad, got {max_rotation_lag!r}")
        self.hold_rotation_goal, self.max_rotation_lag = hold_rotation_goal, float(max_rotation_lag)
        if controller is None:
            controller = self.controller_class(robot if robot is not None else jaco2(), **controller_options)
        elif controller_options:
            raise TypeError(f"{type(self).__name__}: options {sorted(controller_options)} beside a ready controller")
        self.controller = controller
        self.action_key = action_key
        self.robot_key, self.obstacles_key = robot_key, obstacles_key
        self.compute_dtype = compute_dtype
        self._warned_buffer = False

    # ---- the controller ------------------------------------------------------------------------
    @property
    def robot(self) -> SerialRobot:
        return self.controller.robot

    @property
    def action_size(self) -> int:
        """Trailing size of the agent's action."""
        return self.controller.action_size

    @property
    def action_label(self) -> str:
        return self.controller.action_label

    @property
    def command_keys(self) -> tuple[tuple[str, str], ...]:
        """The held command entries written on the first tick of an agent step (the first one present in the
        tensordict marks a later tick of a held step)."""
        return tuple((CONTROLLER, name) for name in self.controller.command_names)

    def torques(self, state: dict[str, Tensor], command: dict[str, Tensor]) -> Tensor:
        """Unclipped torques ``[*B, n]`` (:meth:`rmp_torch.control.Controller.torques`)."""
        return self.controller.torques(state, command)

    def needs_obstacles(self) -> bool:
        """Whether :meth:`torques` reads the ``("obstacles", …)`` entries."""
        return self.controller.needs_obstacles()

    def command_from_action(self, action: Tensor, state: dict[str, Tensor]) -> dict[str, Tensor]:
        """The held command of one agent step (:meth:`rmp_torch.control.Controller.command`)."""
        return self.controller.command(action, state)

    # ---- TorchRL plumbing ----------------------------------------------------------------------
    def _in_replay_buffer(self) -> bool:
        """True when the transform sits in a ``Compose`` that no env owns (a replay buffer's chain)."""
        container = self.__dict__.get("_container")
        container = container() if container is not None else None
        while isinstance(container, Compose):
            ref = container.__dict__.get("_container")
            outer = ref() if ref is not None else None
            if outer is None:
                return True
            container = outer
        return False

    def _read_state(self, tensordict: TensorDictBase) -> dict[str, Tensor]:
        name = type(self).__name__
        robot = _get(tensordict, self.robot_key, name)
        state = {k: _get(robot, k, f"{name} ('{self.robot_key}' entry)") for k in ROBOT_KEYS}
        if self.needs_obstacles():
            obstacles = _get(tensordict, self.obstacles_key, name)
            state.update({k: _get(obstacles, k, f"{name} ('{self.obstacles_key}' entry)") for k in OBSTACLE_KEYS})
            state.update({k: v for k in OPTIONAL_OBSTACLE_KEYS if (v := obstacles.get(k, None)) is not None})
        dtype = self.compute_dtype or state["q"].dtype
        return {k: v.to(dtype) for k, v in state.items()}

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._in_replay_buffer():
            if not self._warned_buffer:
                warnings.warn(f"{type(self).__name__} in a replay buffer is the identity (the buffer stores agent actions)", stacklevel=2)
                self._warned_buffer = True
            return tensordict
        state = self._read_state(tensordict)
        out_dtype = tensordict.get((self.robot_key, "q")).dtype
        if tensordict.get(self.command_keys[0], None) is not None:  # a later tick of a held agent step
            command = {key[-1]: tensordict.get(key).to(state["q"].dtype) for key in self.command_keys}
        else:
            action = _get(tensordict, self.action_key, type(self).__name__)
            check_tensor(f"'{self.action_key}' ({self.action_label})", action, (self.action_size,), state["q"].shape[:-1])
            command = self.command_from_action(action, self._command_state(tensordict, state))
            for key in self.command_keys:
                tensordict.set(key, command[key[-1]])
        torque = self.torques(state, command)
        clipped, fraction = clip_torques(torque, self.controller.torque_limits.to(torque))
        tensordict.set(self.action_key, clipped.to(out_dtype))
        tensordict.set(CLIPPED_KEY, fraction[..., None].to(out_dtype))
        return tensordict

    def _command_state(self, tensordict: TensorDictBase, state: dict[str, Tensor]) -> dict[str, Tensor]:
        """The state the command is built from: with ``hold_rotation_goal``, ``ee_rotation`` is the held goal (brought
        within ``max_rotation_lag`` of the reached orientation), so the action's rotation applies to it."""
        held = tensordict.get(HELD_ROTATION_KEY, None) if self.hold_rotation_goal else None
        if held is None:
            return state
        reached = state["ee_rotation"]
        lag = matrix_to_axis_angle(held.to(reached) @ reached.transpose(-1, -2))  # [*B, 3] world: reached → held
        angle = lag.norm(dim=-1, keepdim=True)
        lag = lag * torch.clamp(self.max_rotation_lag / angle.clamp_min(1e-12), max=1.0)
        return {**state, "ee_rotation": axis_angle_to_matrix(lag) @ reached}

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        fraction = tensordict.get(CLIPPED_KEY, None)
        if fraction is not None:
            next_tensordict.set(CLIPPED_KEY, fraction)
        if self.hold_rotation_goal:
            goal = tensordict.get((CONTROLLER, "goal_rotation"), None)
            if goal is not None:
                next_tensordict.set(HELD_ROTATION_KEY, goal.to(next_tensordict.get((self.robot_key, "ee_rotation")).dtype))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        q = tensordict_reset.get((self.robot_key, "q"))
        tensordict_reset.set(CLIPPED_KEY, torch.zeros(*q.shape[:-1], 1, dtype=q.dtype, device=q.device))
        if self.hold_rotation_goal:  # the reset envs' goal is their hand's orientation; the others keep theirs
            reached = tensordict_reset.get((self.robot_key, "ee_rotation"))
            previous = None if tensordict is None else tensordict.get(HELD_ROTATION_KEY, None)
            mask = None if tensordict is None else tensordict.get("_reset", None)
            if previous is not None and mask is not None:
                reached = torch.where(mask.reshape(*mask.shape[: q.dim() - 1], 1, 1).to(torch.bool), reached, previous.to(reached))
            tensordict_reset.set(HELD_ROTATION_KEY, reached.clone())
        return tensordict_reset

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        torque_spec = action_spec[self.action_key]
        action_spec[self.action_key] = Bounded(
            low=-1.0,
            high=1.0,
            shape=(*torque_spec.shape[:-1], self.action_size),
            dtype=torque_spec.dtype,
            device=torque_spec.device,
        )
        return action_spec

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        q_spec = observation_spec[(self.robot_key, "q")]
        batch = q_spec.shape[:-1]
        if "controller" not in observation_spec.keys():
            observation_spec["controller"] = Composite(shape=batch, device=q_spec.device)
        observation_spec[CLIPPED_KEY] = Unbounded(shape=(*batch, 1), dtype=q_spec.dtype, device=q_spec.device)
        if self.hold_rotation_goal:
            observation_spec[HELD_ROTATION_KEY] = Unbounded(shape=(*batch, 3, 3), dtype=q_spec.dtype, device=q_spec.device)
        return observation_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict


class VICESTransform(ControllerTransform):
    """VICES (docs/maths.md §5) in an env: :class:`rmp_torch.control.VICESController`.

    Keywords: the controller's (``posture``, ``null_stiffness``, ``cutoff``, ``uncouple_pos_ori``, the action
    scaling) and :class:`ControllerTransform`'s.
    """

    controller_class = VICESController

    @property
    def posture(self) -> Tensor:
        return self.controller.posture


class RMPVICESTransform(ControllerTransform):
    """RMP-VICES (paper §III): the RMP tree's ``q̈`` as torques ``τ = M q̈ + b``.

    With ``learn_metric=True`` the agent's action is ``[*B, 25]`` in ``[−1, 1]``: the 12-D VICES command,
    then the position-attractor Cholesky parameters (6), the orientation-attractor ones (6) and the
    collision-metric scale (1) of :func:`rmp_torch.metric.scale_metric_action` (bounds
    ``metric_scales = (s_d, s_o, s_c)``).  The metrics are held over the agent step with the goal.  At
    metric parameters 0 the metrics are the paper's (``I₃``, scale 1) and the torques equal those of
    the fixed-metric transform (``tests/test_metric.py``).

    The controller is :class:`rmp_torch.control.RMPVICESController`.

    Args:
        robot: see :class:`ControllerTransform`.
        tree: an RMP tree with the context keys of :func:`rmp_torch.build_rmp_vices_tree`
            (default: that tree with :data:`DEFAULT_TREE_OPTIONS`, and ``learned_metric=learn_metric``).
            With ``learn_metric`` a given tree must read the metric keys (``learned_metric=True``).
        tree_options: when ``tree`` is ``None``, the tree's :class:`rmp_torch.tree_config.RMPVICESTreeConfig`, or an
            option dict applied over :data:`DEFAULT_TREE_OPTIONS` per top-level option.
        learn_metric: take the metric parameters as part of the action (default ``False``: 12-D action).
        metric_scales: ``(diagonal, off-diagonal, collision)`` bounds of :mod:`rmp_torch.metric`.
        metric_shape_only: with ``learn_metric``, the learned attractor metrics have determinant 1 and the collision
            scale is 1 (shape only: the agent cannot weaken the safety leaves against the attractors;
            :func:`rmp_torch.metric.scale_metric_action`).
        compile_tree: evaluate the tree through ``torch.compile`` (:meth:`RMPTree.compile_core`; ~2× faster
            per control tick at N = 64 on CPU, BENCHMARKS.md; each new batch size compiles once, seconds).
            Modifies a given ``tree`` in place.  Default ``False`` (eager: no start-up cost).
        kwargs: :class:`ControllerTransform` options.
    """

    controller_class = RMPVICESController

    def __init__(
        self,
        robot: SerialRobot | None = None,
        *,
        tree: RMPTree | None = None,
        tree_options: RMPVICESTreeConfig | dict | None = None,
        learn_metric: bool = False,
        metric_scales: tuple[float, float, float] = (DIAGONAL_SCALE, OFF_DIAGONAL_SCALE, COLLISION_SCALE),
        metric_shape_only: bool = False,
        compile_tree: bool = False,
        **kwargs: object,
    ) -> None:
        options = {"tree": tree, "tree_config": tree_options, "learn_metric": learn_metric, "metric_scales": metric_scales}
        options.update(metric_shape_only=metric_shape_only, compile_tree=compile_tree)
        if kwargs.get("controller") is not None:  # a ready controller carries its own tree
            options = {}
        super().__init__(robot, **options, **kwargs)

    @property
    def tree(self) -> RMPTree:
        return self.controller.tree

    @property
    def learn_metric(self) -> bool:
        return self.controller.learn_metric

    @property
    def metric_scales(self) -> tuple[float, ...]:
        return self.controller.metric_scales

    @property
    def metric_shape_only(self) -> bool:
        return self.controller.metric_shape_only


class InverseDynamicsTransform(ControllerTransform):
    """Env transform: the agent's joint acceleration ``"action" [*B, n]`` (rad/s²) → torques ``τ = M_q q̈ + b``
    (:class:`rmp_torch.control.InverseDynamicsController`).

    ``M_q`` (``("robot", "mass_matrix")``) and ``b`` (``("robot", "bias")``: Coriolis, centrifugal and gravity)
    come from the tensordict's current state; torques are clipped to the robot's limits and the clipped share
    is reported in ``("controller", "clipped_fraction")`` as for the VICES controllers.  On the first tick of an
    agent step ``q̈`` is written to :data:`HELD_ACCELERATION_KEY`; with :class:`AgentRateTransform` later ticks
    reuse it and recompute ``τ`` from their own state.  Put it first in the ``Compose``; in a replay buffer it is
    the identity (:class:`ControllerTransform`).  A policy with the RMP tree inside it (``trainers.structured``)
    is what produces such an action.
    """

    controller_class = InverseDynamicsController

    def __init__(self, robot: SerialRobot | None = None, *, action_key: str = "action", robot_key: str = "robot") -> None:
        super().__init__(robot, action_key=action_key, robot_key=robot_key)

    def _read_state(self, tensordict: TensorDictBase) -> dict[str, Tensor]:
        robot = tensordict.get(self.robot_key, None)
        if robot is None or robot.get("mass_matrix", None) is None or robot.get("bias", None) is None:
            raise KeyError(f"InverseDynamicsTransform needs ('{self.robot_key}', 'mass_matrix') and ('{self.robot_key}', 'bias')")
        # q only sets the dtypes (ControllerTransform holds the command and writes the torques in q's dtype)
        return {k: robot.get(k) for k in ("q", "mass_matrix", "bias")}

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        torque_spec = action_spec[self.action_key]
        action_spec[self.action_key] = Unbounded(shape=torque_spec.shape, dtype=torque_spec.dtype, device=torque_spec.device)
        return action_spec


class AgentRateTransform(Transform):
    """Hold the agent's command over ``ticks`` control ticks, re-evaluating the controller every tick.

    Placed after a :class:`ControllerTransform` in a ``Compose``.  On each agent step the first tick
    is the env step TorchRL already runs; this transform runs ``ticks − 1`` more through its parent
    env (base env + the transforms before it) with the *current* state and the held command.  Over
    the ticks of an agent step:

    * the reward is summed;
    * ``done`` / ``terminated`` / ``truncated`` and the ``("safety", …)`` event flags (``collision``,
      ``joint_limit``, ``diverged``) are OR-ed, ``collision_force`` is the maximum, running counters
      are those after the last tick; ``("controller", "clipped_fraction")`` is averaged;
    * an env that is done stops: it is not stepped again (partial steps, ``"_step"``) and its outputs
      are those of the tick that ended it; an env the caller excluded with ``"_step"`` is not stepped
      on any tick.  Inside a ``ParallelEnv`` of batched envs, partial steps
      must select whole workers, so a worker keeps stepping while any of its envs runs and the ended
      envs' outputs are frozen instead.
    * the held command is opaque to it: the action and the whole ``"controller"`` sub-tensordict the controller
      wrote on the first tick (goal, learned metrics, a joint acceleration: whatever its
      :meth:`~rmp_torch.control.Controller.command` returned; not the per-tick clipped fraction) are carried to
      the later ticks, where the controller finds its command and only recomputes the torques.
    * it steps its parent with ``parent._step``, the hook TorchRL's own ``FrameSkipTransform`` uses to repeat
      a step: ``parent.step`` would wrap each tick's outputs in a ``"next"`` entry and re-run the
      root-level checks that only the agent step needs.

    Args:
        ticks: control ticks per agent step (25 ⇒ 20 Hz agent at the 2 ms control period).
    """

    #: flags OR-ed and force entries max-ed over an agent step's ticks
    ANY_KEYS = (("safety", "collision"), ("safety", "joint_limit"), ("safety", "diverged"))
    MAX_KEYS = (("safety", "collision_force"),)
    #: entries that describe the contact of ``collision_force``: kept from the tick where that force peaked
    PEAK_KEYS = (("safety", "collision_geoms"), ("safety", "collision_kind"))

    def __init__(self, ticks: int = 25) -> None:
        if int(ticks) < 1:
            raise ValueError(f"'ticks' must be >= 1, got {ticks}")
        super().__init__(in_keys=[], out_keys=[])
        self.ticks = int(ticks)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("AgentRateTransform only works inside a TransformedEnv (it steps its parent env)")

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # TransformedEnv pops a caller's partial-step mask "_step" before the transforms' _step run;
        # keep a copy so that envs the caller did not step are not stepped on the later ticks either.
        mask = tensordict.get("_step", None)
        if mask is not None:
            tensordict.set(_CALLER_STEP_KEY, mask)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.ticks == 1:
            return next_tensordict
        parent = self.parent
        if parent is None:
            raise RuntimeError("AgentRateTransform needs a parent env: use it inside a TransformedEnv")
        reward_keys, done_keys = parent.reward_keys, parent.done_keys
        held = tensordict.select(*parent.action_keys, CONTROLLER, strict=False).exclude(CLIPPED_KEY)
        result = next_tensordict
        done = result.get("done").reshape(result.batch_size).clone()
        caller_mask = tensordict.get(_CALLER_STEP_KEY, None)
        if caller_mask is not None:  # envs the caller did not step count as done for this agent step
            done = done | ~caller_mask.reshape(done.shape).to(torch.bool)
        rewards = {key: result.get(key).clone() for key in reward_keys}
        dones = {key: result.get(key).clone() for key in done_keys}
        anys = {key: result.get(key).clone() for key in self.ANY_KEYS if key in result.keys(True, True)}
        maxes = {key: result.get(key).clone() for key in self.MAX_KEYS if key in result.keys(True, True)}
        force_key = self.MAX_KEYS[0]
        peaks = {key: result.get(key).clone() for key in self.PEAK_KEYS if key in result.keys(True, True) and force_key in maxes}
        clipped = result.get(CLIPPED_KEY, None)
        clipped_sum = None if clipped is None else clipped.clone()
        ticks_run = torch.ones(result.batch_size, dtype=torch.long, device=done.device)
        whole_workers = isinstance(parent.base_env, BatchedEnvBase) and len(result.batch_size) > 1
        for _ in range(self.ticks - 1):
            active = ~done
            if not bool(active.any()):
                break
            tick_in = result.exclude(*reward_keys, *done_keys, CLIPPED_KEY).update(held)
            step_mask = active
            if whole_workers:  # a batched env's partial step selects whole workers
                workers = active.reshape(active.shape[0], -1).any(-1)
                step_mask = workers.reshape(-1, *([1] * (active.dim() - 1))).expand_as(active)
            if not bool(step_mask.all()):
                tick_in.set("_step", step_mask)
            new = parent._step(tick_in)
            if not bool(active.all()):  # keep the outputs of envs that already ended
                frozen = result.clone()
                frozen[active] = new[active]
                new = frozen
            ticks_run += active.long()
            mask = active.reshape(*active.shape, 1)
            for key in reward_keys:
                rewards[key] = rewards[key] + torch.where(mask, new.get(key), torch.zeros_like(rewards[key]))
            for key in done_keys:
                dones[key] = dones[key] | (mask & new.get(key))
            for key in anys:
                anys[key] = anys[key] | (mask & new.get(key))
            if peaks:  # before the force's running max moves: the tick whose contact pushed hardest names the pair
                harder = mask & (new.get(force_key) > maxes[force_key])
                for key in peaks:
                    peaks[key] = torch.where(harder, new.get(key), peaks[key])
            for key in maxes:
                maxes[key] = torch.where(mask, torch.maximum(maxes[key], new.get(key)), maxes[key])
            if clipped_sum is not None:
                clipped_sum = clipped_sum + torch.where(mask, new.get(CLIPPED_KEY), torch.zeros_like(clipped_sum))
            done = done | (active & new.get("done").reshape(active.shape))
            result = new
        for group in (rewards, dones, anys, maxes, peaks):
            for key, value in group.items():
                result.set(key, value)
        if clipped_sum is not None:
            result.set(CLIPPED_KEY, clipped_sum / ticks_run.reshape(*ticks_run.shape, 1).to(clipped_sum.dtype))
        return result

    def __repr__(self) -> str:
        return f"{type(self).__name__}(ticks={self.ticks})"


def controlled_env(
    base_env: EnvBase,
    controller: str | ControllerTransform | Controller = "rmp_vices",
    ticks: int | None = None,
    **controller_kwargs: object,
):
    """``TransformedEnv(base_env, Compose(controller, AgentRateTransform(ticks)))``.

    ``controller``: ``"vices"``, ``"rmp_vices"``, a :class:`ControllerTransform`, or a
    :class:`rmp_torch.control.Controller` of one's own (wrapped in a :class:`ControllerTransform`); ``ticks``
    defaults to the env's ``ticks_per_agent_step`` (else 25).  Keyword arguments build the named controller.
    """
    from torchrl.envs import TransformedEnv

    if isinstance(controller, Controller):
        controller = ControllerTransform(controller=controller, **controller_kwargs)

    if isinstance(controller, str):
        kinds = {"vices": VICESTransform, "rmp_vices": RMPVICESTransform}
        if controller not in kinds:
            raise ValueError(f"'controller' must be one of {sorted(kinds)} or a ControllerTransform, got {controller!r}")
        robot = getattr(base_env, "robot", None)
        controller = kinds[controller](robot, **controller_kwargs)
    if ticks is None:
        ticks = int(getattr(base_env, "ticks_per_agent_step", 25))
    return TransformedEnv(base_env, Compose(controller, AgentRateTransform(ticks)))
