"""Batched, stateless torque controllers: ``command`` once per agent step, ``torques`` every control tick.

The split is robosuite's ``set_goal`` / ``run_controller``: :meth:`Controller.command` turns the agent's action and
the state at the start of an agent step into a *command* (a dict of tensors: the goal pose and stiffness, learned
metrics, a joint acceleration), which the caller holds; :meth:`Controller.torques` turns a state and that held
command into joint torques, every tick.  Nothing is stored between calls, so one controller serves any batch, any
number of robots and any loop: a TorchRL env (:mod:`rmp_torch.transforms` wraps these), a MuJoCo loop of one's own,
or a real robot.  This module needs torch only.

``state`` holds the :data:`rmp_torch.schema.ROBOT_STATE` entries by leaf name (``q``, ``qd`` ``[*B, n]``,
``mass_matrix [*B, n, n]``, ``bias [*B, n]``, ``ee_position [*B, 3]``, ``ee_rotation [*B, 3, 3]``,
``base_position``, ``base_rotation``; world frame, SI units) and, for controllers with :attr:`needs_obstacles`,
the :data:`rmp_torch.schema.OBSTACLES` entries.

Example:
    >>> import torch
    >>> from rmp_torch.control import RMPVICESController
    >>> from rmp_torch.robots import jaco2
    >>> from rmp_torch.scenes import random_context
    >>> robot = jaco2()
    >>> controller = RMPVICESController(robot)
    >>> q, qd, ctx = random_context(robot, 4, torch.Generator().manual_seed(0))
    >>> state = {"q": q, "qd": qd, "mass_matrix": torch.eye(7).expand(4, 7, 7), "bias": torch.zeros(4, 7), **ctx}
    >>> state.update(controller.end_effector(state))
    >>> command = controller.command(torch.zeros(4, 12), state)   # once per agent step
    >>> tau, clipped = controller.clipped_torques(state, command)  # every tick
    >>> tau.shape, clipped.shape
    (torch.Size([4, 7]), torch.Size([4]))
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from rmp_torch.controllers import (
    NULL_STIFFNESS,
    POSITION_SCALE,
    ROTATION_SCALE,
    SINGULAR_CUTOFF,
    STIFFNESS_RANGE,
    clip_torques,
    ee_kinematics,
    goal_command,
    inverse_dynamics_torque,
    uncoupled_hand_correction,
    vices_terms_from_state,
)
from rmp_torch.kinematics import SerialKinematics
from rmp_torch.metric import (
    COLLISION_SCALE,
    COLLISION_SCALE_KEY,
    DIAGONAL_SCALE,
    METRIC_ACTION_SIZE,
    METRIC_POSITION_KEY,
    METRIC_ROTATION_KEY,
    OFF_DIAGONAL_SCALE,
    scale_metric_action,
)
from rmp_torch.rmp_vices import build_rmp_vices_tree
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.schema import tree_context
from rmp_torch.tree import RMPTree
from rmp_torch.tree_config import RMPVICESTreeConfig, default_tree_config

#: Size of the agent's VICES action (docs/maths.md §6).
VICES_ACTION_SIZE = 12
#: The command entries of a VICES-action controller (the ``("controller", …)`` leaf names of :mod:`rmp_torch.schema`).
GOAL_NAMES = ("goal_position", "goal_rotation", "stiffness_position", "stiffness_rotation")
METRIC_NAMES = (METRIC_POSITION_KEY, METRIC_ROTATION_KEY, COLLISION_SCALE_KEY)
ACCELERATION_NAME = "joint_acceleration"


class Controller(torch.nn.Module):
    """Base of the controllers (module docstring).  Subclasses set :attr:`action_size` and :attr:`command_names`
    and implement :meth:`command` and :meth:`torques`.  A module only so that ``.to(device)`` moves what it holds
    (the tree's constants); it has no parameters and keeps no state between calls.

    Args:
        robot: the arm; its torque limits bound :meth:`clipped_torques`.
    """

    #: trailing size of the agent's action
    action_size: int = VICES_ACTION_SIZE
    #: the keys of the dict :meth:`command` returns
    command_names: tuple[str, ...] = GOAL_NAMES
    #: what the agent's action is, for error messages
    action_label: str = "VICES action"

    def __init__(self, robot: SerialRobot) -> None:
        super().__init__()
        self.robot = robot
        # built once (float64, exact): each tick only casts it to the torques' dtype and device
        self.torque_limits = torch.as_tensor(robot.torque_limits, dtype=torch.float64)

    def needs_obstacles(self) -> bool:
        """Whether :meth:`torques` reads the obstacle entries of the state."""
        return False

    def command(self, action: Tensor, state: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """The command of one agent step from ``action [*B, action_size]`` and the state at its start."""
        raise NotImplementedError

    def torques(self, state: Mapping[str, Tensor], command: Mapping[str, Tensor]) -> Tensor:
        """Unclipped joint torques ``[*B, n]`` (N·m) from ``state`` and a held ``command``."""
        raise NotImplementedError

    def clipped_torques(self, state: Mapping[str, Tensor], command: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """``(τ [*B, n] clipped to the torque limits, clipped fraction [*B])`` (:func:`rmp_torch.controllers.clip_torques`)."""
        torque = self.torques(state, command)
        return clip_torques(torque, self.torque_limits.to(torque))

    def end_effector(self, state: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """``ee_position [*B, 3]`` and ``ee_rotation [*B, 3, 3]`` (world) from ``q`` and the base pose, for a caller
        whose simulator or robot does not report them."""
        q, qd = state["q"], state.get("qd", torch.zeros_like(state["q"]))
        ee = ee_kinematics(self.robot, q, qd, state["base_position"], state["base_rotation"])
        return {"ee_position": ee["ee_position"], "ee_rotation": ee["ee_rotation"]}


class VICESCommandController(Controller):
    """A controller whose command is the VICES goal pose and stiffness from a 12-D action in ``[−1, 1]``
    (:func:`rmp_torch.controllers.goal_command`; ``position_scale`` m, ``rotation_scale`` rad, ``stiffness_range``
    1/s², docs/maths.md §6)."""

    def __init__(
        self,
        robot: SerialRobot,
        *,
        position_scale: float = POSITION_SCALE,
        rotation_scale: float = ROTATION_SCALE,
        stiffness_range: tuple[float, float] = STIFFNESS_RANGE,
    ) -> None:
        super().__init__(robot)
        self.position_scale, self.rotation_scale, self.stiffness_range = position_scale, rotation_scale, stiffness_range

    def command(self, action: Tensor, state: Mapping[str, Tensor]) -> dict[str, Tensor]:
        return goal_command(
            action, state["ee_position"], state["ee_rotation"], self.position_scale, self.rotation_scale, self.stiffness_range
        )


class VICESController(VICESCommandController):
    """VICES (docs/maths.md §5): operational-space impedance control with a null-space posture term,
    ``τ = J_pᵀ Λ_pos F + J_ωᵀ Λ_ori Mr + τ_null + b`` (:func:`rmp_torch.controllers.vices_torques`); the end-effector
    kinematics come from pytorch-kinematics, ``M`` and ``b`` from the state.

    Args:
        robot: the arm.
        posture: ``[n]`` null-space target (rad; default the robot's home).
        null_stiffness, cutoff, uncouple_pos_ori: see :func:`rmp_torch.controllers.vices_terms`.
        scales: :class:`VICESCommandController`'s.
    """

    def __init__(
        self,
        robot: SerialRobot,
        *,
        posture: Sequence[float] | Tensor | None = None,
        null_stiffness: float = NULL_STIFFNESS,
        cutoff: float = SINGULAR_CUTOFF,
        uncouple_pos_ori: bool = True,
        **scales: float | tuple[float, float],
    ) -> None:
        super().__init__(robot, **scales)
        self.posture = torch.as_tensor(robot.home if posture is None else posture, dtype=torch.float64)
        self.null_stiffness, self.cutoff, self.uncouple_pos_ori = null_stiffness, cutoff, uncouple_pos_ori
        self._kin = SerialKinematics(robot)

    def torques(self, state: Mapping[str, Tensor], command: Mapping[str, Tensor]) -> Tensor:
        terms = vices_terms_from_state(
            self.robot,
            state,
            command["goal_position"],
            command["goal_rotation"],
            command["stiffness_position"],
            command["stiffness_rotation"],
            self.posture.to(state["q"]),
            self._kin,
            null_stiffness=self.null_stiffness,
            cutoff=self.cutoff,
            uncouple_pos_ori=self.uncouple_pos_ori,
        )
        return terms.torque


class RMPVICESController(VICESCommandController):
    """RMP-VICES (paper §III): the RMP tree's ``q̈`` on the VICES command as torques ``τ = M q̈ + b``.

    Args:
        robot: the arm.
        tree: an RMP tree with the context keys of :func:`rmp_torch.build_rmp_vices_tree`; default: that tree with
            ``tree_config`` (:func:`rmp_torch.tree_config.default_tree_config`: a typed config, an option dict over
            the default tree's, or ``None`` for the default tree) and ``learned_metric=learn_metric``.
        learn_metric: the action is ``[*B, 25]``: the 12-D VICES command, then the attractor metrics' Cholesky
            parameters (6 + 6) and the collision-metric scale (1) of :func:`rmp_torch.metric.scale_metric_action`
            (bounds ``metric_scales``); the metrics are part of the held command.
        metric_shape_only: with ``learn_metric``, attractor metrics of unit determinant and the collision dampers'
            own weight (:func:`rmp_torch.metric.scale_metric_action` ``shape_only``).
        compile_tree: evaluate the tree through ``torch.compile`` (:meth:`RMPTree.compile_core`).
        uncouple_pos_ori: execute the hand's share of the tree's ``q̈`` with VICES's uncoupled operational-space law
            (:func:`rmp_torch.controllers.uncoupled_hand_correction`, ``cutoff`` its eigenvalue cut-off) instead of
            ``τ = M q̈ + b`` alone, so that a push the hand cannot complete puts no moment on it.  Off: the paper's law.
        scales: :class:`VICESCommandController`'s.
    """

    def __init__(
        self,
        robot: SerialRobot,
        *,
        tree: RMPTree | None = None,
        tree_config: RMPVICESTreeConfig | Mapping | None = None,
        learn_metric: bool = False,
        metric_scales: tuple[float, float, float] = (DIAGONAL_SCALE, OFF_DIAGONAL_SCALE, COLLISION_SCALE),
        metric_shape_only: bool = False,
        compile_tree: bool = False,
        uncouple_pos_ori: bool = False,
        cutoff: float = SINGULAR_CUTOFF,
        **scales: float | tuple[float, float],
    ) -> None:
        super().__init__(robot, **scales)
        if not isinstance(uncouple_pos_ori, bool):
            raise ValueError(f"uncouple_pos_ori must be true or false, got {uncouple_pos_ori!r}")
        self.uncouple_pos_ori, self.cutoff = uncouple_pos_ori, float(cutoff)
        self._kin = SerialKinematics(robot) if uncouple_pos_ori else None
        if not isinstance(metric_shape_only, bool):
            raise ValueError(f"metric_shape_only must be true or false, got {metric_shape_only!r}")
        if metric_shape_only and not learn_metric:
            raise ValueError("metric_shape_only=True needs learn_metric=True (there is no learned metric to normalise)")
        self.learn_metric = bool(learn_metric)
        self.metric_scales = tuple(float(v) for v in metric_scales)
        self.metric_shape_only = metric_shape_only
        if self.learn_metric:
            self.action_size = VICES_ACTION_SIZE + METRIC_ACTION_SIZE
            self.command_names = GOAL_NAMES + METRIC_NAMES
        if tree is None:
            config = default_tree_config(tree_config)
            if self.learn_metric:
                config = config.replace(learned_metric=True)
            tree = build_rmp_vices_tree(robot, config)
        if self.learn_metric and not set(METRIC_NAMES) <= set(tree.context_spec()[0]):
            # the tree would silently ignore the metric part of the action
            raise ValueError("learn_metric=True needs a tree built with build_rmp_vices_tree(..., learned_metric=True)")
        self.tree = tree.compile_core() if compile_tree else tree

    def needs_obstacles(self) -> bool:
        return True

    def command(self, action: Tensor, state: Mapping[str, Tensor]) -> dict[str, Tensor]:
        if not self.learn_metric:
            return super().command(action, state)
        command = super().command(action[..., :VICES_ACTION_SIZE], state)
        metric = scale_metric_action(
            action[..., VICES_ACTION_SIZE:].to(state["q"].dtype), *self.metric_scales, shape_only=self.metric_shape_only
        )
        command.update(metric.as_context())
        return command

    def torques(self, state: Mapping[str, Tensor], command: Mapping[str, Tensor]) -> Tensor:
        qdd = self.tree(state["q"], state["qd"], tree_context(state, command)).qdd
        torque = inverse_dynamics_torque(state["mass_matrix"], qdd, state["bias"])
        if self.uncouple_pos_ori:
            ee = ee_kinematics(self.robot, state["q"], state["qd"], state["base_position"], state["base_rotation"], self._kin)
            torque = torque + uncoupled_hand_correction(state["mass_matrix"], qdd, ee["jac_pos"], ee["jac_rot"], self.cutoff).to(torque)
        return torque


class InverseDynamicsController(Controller):
    """The agent's joint acceleration ``[*B, n]`` (rad/s²) as torques ``τ = M q̈ + b``; the command is ``q̈`` itself
    (a policy with the RMP tree inside it, e.g. ``trainers.structured``, produces it)."""

    command_names = (ACCELERATION_NAME,)
    action_label = "joint acceleration"

    def __init__(self, robot: SerialRobot) -> None:
        super().__init__(robot)
        self.action_size = robot.dof

    def command(self, action: Tensor, state: Mapping[str, Tensor]) -> dict[str, Tensor]:
        return {ACCELERATION_NAME: action}

    def torques(self, state: Mapping[str, Tensor], command: Mapping[str, Tensor]) -> Tensor:
        return inverse_dynamics_torque(state["mass_matrix"], command[ACCELERATION_NAME], state["bias"])
