"""The contract between an env and the controllers, declared once: keys, shapes, dtypes, units, frames.

An env that drives the RMP-VICES or VICES controllers writes, every control tick, the sub-tensordicts

* ``"robot"`` (:data:`ROBOT_STATE`): the arm's state and dynamics,
* ``"obstacles"`` (:data:`OBSTACLES`): the scene the collision leaves see,
* ``"safety"`` (:data:`SAFETY`): the events the env monitors (not read by the controllers),

and the agent-rate transform holds the controller's ``"controller"`` entries (:data:`COMMAND`) over an agent step.
Shapes are symbolic: ``n`` joints, ``S`` sphere slots, ``P`` plane slots, after the env's batch ``[*B]``.
``"float"`` fields carry the env's float dtype; the leaf names of ``"obstacles"`` and ``"controller"`` are exactly
the context keys of :func:`rmp_torch.build_rmp_vices_tree`, and :func:`tree_context` assembles that context.

The envs in ``envs/`` lay out their outputs from these declarations and the transforms read them through it, so a
key, shape or unit changes in one place.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from torch import Tensor

ROBOT = "robot"
OBSTACLES_GROUP = "obstacles"
SAFETY_GROUP = "safety"
CONTROLLER = "controller"


@dataclass(frozen=True)
class Field:
    """One declared entry: ``(group, name)``, trailing ``shape`` (symbols ``n``, ``S``, ``P``), ``dtype``
    (``"float"``: the env's float dtype; ``"bool"``; ``"int64"``), ``unit``, ``frame`` and what it is."""

    group: str
    name: str
    shape: tuple[int | str, ...]
    dtype: str
    unit: str
    doc: str
    frame: str = "world"
    optional: bool = False
    bounds: tuple[float, float] | None = None  # the value range a spec declares (masks: 0/1)

    @property
    def key(self) -> tuple[str, str]:
        return (self.group, self.name)

    def shape_for(self, dof: int, spheres: int = 0, planes: int = 0) -> tuple[int, ...]:
        """The trailing shape with the symbols resolved."""
        sizes = {"n": dof, "S": spheres, "P": planes}
        return tuple(sizes[s] if isinstance(s, str) else s for s in self.shape)


#: ``("robot", …)``: written by the env every tick and reset.
ROBOT_STATE: tuple[Field, ...] = (
    Field(ROBOT, "q", ("n",), "float", "rad", "joint positions", frame="joint"),
    Field(ROBOT, "qd", ("n",), "float", "rad/s", "joint velocities", frame="joint"),
    Field(ROBOT, "ee_position", (3,), "float", "m", "end-effector site position"),
    Field(ROBOT, "bias", ("n",), "float", "N·m", "bias torques qfrc_bias (Coriolis, centrifugal, gravity)", frame="joint"),
    Field(ROBOT, "mass_matrix", ("n", "n"), "float", "kg·m²", "joint-space inertia incl. armature (mj_fullM)", frame="joint"),
    Field(ROBOT, "ee_rotation", (3, 3), "float", "", "end-effector rotation (columns: the site's axes)"),
    Field(ROBOT, "base_position", (3,), "float", "m", "robot base position"),
    Field(ROBOT, "base_rotation", (3, 3), "float", "", "robot base rotation"),
)

#: ``("obstacles", …)``: padded slots, masks are 0/1 floats; zero rates for static planes.
OBSTACLES: tuple[Field, ...] = (
    Field(OBSTACLES_GROUP, "sphere_centers", ("S", 3), "float", "m", "obstacle sphere centres"),
    Field(OBSTACLES_GROUP, "sphere_radii", ("S",), "float", "m", "obstacle sphere radii"),
    Field(OBSTACLES_GROUP, "sphere_mask", ("S",), "float", "", "1 for a live sphere slot", bounds=(0.0, 1.0)),
    Field(OBSTACLES_GROUP, "sphere_velocities", ("S", 3), "float", "m/s", "sphere centre velocities", optional=True),
    Field(OBSTACLES_GROUP, "plane_points", ("P", 3), "float", "m", "a point on each plane"),
    Field(OBSTACLES_GROUP, "plane_normals", ("P", 3), "float", "", "unit normals, pointing to the free side"),
    Field(OBSTACLES_GROUP, "plane_mask", ("P",), "float", "", "1 for a live plane slot", bounds=(0.0, 1.0)),
    Field(
        OBSTACLES_GROUP, "plane_hand_contact", ("P",), "float", "", "1 where the hand may touch the plane", optional=True, bounds=(0.0, 1.0)
    ),
    Field(OBSTACLES_GROUP, "plane_velocities", ("P", 3), "float", "m/s", "velocity of each plane's point", optional=True),
    Field(OBSTACLES_GROUP, "plane_angular_velocities", ("P", 3), "float", "rad/s", "each plane's angular velocity", optional=True),
)

#: What a collision touched, by the pair's other geom (``envs.safety.collision_kind_table``): an evaluation sphere,
#: the static scene (floor, table, pedestal, door frame), a task object (door panel / handle, block) or the robot
#: itself; the columns of ``("safety", "collision_kind_counts")`` and the values of ``("safety", "collision_kind")``.
COLLISION_KINDS: tuple[str, ...] = ("obstacle", "environment", "task_object", "self")

#: ``("safety", …)``: the env's event monitor (bool events this tick, the episode's counters and forces, the geom pair
#: of each collision: MuJoCo geom ids, the robot's geom first, −1 for none).
SAFETY: tuple[Field, ...] = (
    Field(SAFETY_GROUP, "collision", (1,), "bool", "", "a counted contact this tick"),
    Field(SAFETY_GROUP, "joint_limit", (1,), "bool", "", "a limited joint within the event margin this tick"),
    Field(SAFETY_GROUP, "diverged", (1,), "bool", "", "the simulation diverged and was reset this tick"),
    Field(SAFETY_GROUP, "collision_force", (1,), "float", "N", "largest normal force of a counted contact this tick"),
    Field(SAFETY_GROUP, "max_collision_force", (1,), "float", "N", "the episode's largest collision force"),
    Field(SAFETY_GROUP, "collision_count", (1,), "int64", "", "collision onsets this episode"),
    Field(SAFETY_GROUP, "joint_limit_count", (1,), "int64", "", "joint-limit event onsets this episode"),
    Field(SAFETY_GROUP, "collision_geoms", (2,), "int64", "", "geom ids of this tick's counted contact with the largest normal force"),
    Field(SAFETY_GROUP, "collision_kind", (1,), "int64", "", "index in COLLISION_KINDS of this tick's collision_geoms"),
    Field(SAFETY_GROUP, "first_collision_geoms", (2,), "int64", "", "collision_geoms at the episode's first collision onset"),
    Field(SAFETY_GROUP, "collision_kind_counts", (len(COLLISION_KINDS),), "int64", "", "collision onsets this episode by kind"),
)

#: ``("controller", …)``: the command held over an agent step (goal pose and stiffness; learned metrics and a joint
#: acceleration only for the controllers that take them).
COMMAND: tuple[Field, ...] = (
    Field(CONTROLLER, "goal_position", (3,), "float", "m", "end-effector goal position"),
    Field(CONTROLLER, "goal_rotation", (3, 3), "float", "", "end-effector goal rotation"),
    Field(CONTROLLER, "stiffness_position", (3,), "float", "1/s²", "position stiffness per axis"),
    Field(CONTROLLER, "stiffness_rotation", (3,), "float", "1/s²", "orientation stiffness per axis"),
    Field(CONTROLLER, "metric_position", (3, 3), "float", "", "learned position-attractor metric", optional=True),
    Field(CONTROLLER, "metric_rotation", (3, 3), "float", "", "learned orientation-attractor metric", optional=True),
    Field(CONTROLLER, "collision_metric_scale", (), "float", "", "learned collision-metric scale", optional=True),
    Field(CONTROLLER, "joint_acceleration", ("n",), "float", "rad/s²", "agent's joint acceleration", frame="joint", optional=True),
)

#: Leaf names of the ``"robot"`` entries the controllers read.
ROBOT_KEYS: tuple[str, ...] = tuple(f.name for f in ROBOT_STATE)
#: Leaf names of the ``"obstacles"`` entries every env writes / may write.
OBSTACLE_KEYS: tuple[str, ...] = tuple(f.name for f in OBSTACLES if not f.optional)
OPTIONAL_OBSTACLE_KEYS: tuple[str, ...] = tuple(f.name for f in OBSTACLES if f.optional)
#: The tree's base-pose context keys (from the robot state).
BASE_KEYS: tuple[str, ...] = ("base_position", "base_rotation")


def tree_context(state: Mapping[str, Tensor], command: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """The RMP-VICES tree's context from a robot/obstacle ``state`` and a held ``command``.

    Args:
        state: leaf name → tensor, holding the base pose and every required obstacle entry (``[*B, ...]`` as
            declared; e.g. ``{**td["robot"], **td["obstacles"]}``); the optional obstacle entries pass when present.
        command: the held ``"controller"`` entries by leaf name (goal, stiffness, learned metrics).

    Returns:
        ``command``'s entries, the obstacle entries and ``base_position`` / ``base_rotation``.

    Raises:
        KeyError: naming a missing required entry.
    """
    context = dict(command)
    for key in (*OBSTACLE_KEYS, *BASE_KEYS):
        if key not in state:
            group = ROBOT if key in BASE_KEYS else OBSTACLES_GROUP
            raise KeyError(f"tree_context needs the ({group!r}, {key!r}) entry of the env (rmp_torch.schema)")
        context[key] = state[key]
    for key in OPTIONAL_OBSTACLE_KEYS:
        if key in state:
            context[key] = state[key]
    return context


def tensordict_tree_context(tensordict, command: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """:func:`tree_context` of a tensordict with ``"robot"`` and ``"obstacles"`` sub-tensordicts."""
    state = {**dict(tensordict[ROBOT].items()), **dict(tensordict[OBSTACLES_GROUP].items())}
    return tree_context(state, command)
