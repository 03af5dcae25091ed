"""The output TensorDict of the batched Jaco env: its keys, specs and buffers.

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
  and ``max_collision_force [N, 1]``; who touched what (int64, MuJoCo geom ids, the robot's geom first, −1 for
  none; :mod:`envs.safety`): ``collision_geoms [N, 2]`` (this tick's counted contact with the largest normal
  force, whose force ``collision_force`` is), ``collision_kind [N, 1]`` (its index in
  :data:`rmp_torch.schema.COLLISION_KINDS`), the episode's ``first_collision_geoms [N, 2]`` (the pair at its first
  collision onset) and ``collision_kind_counts [N, K]`` (collision onsets by kind; they sum to ``collision_count``).
  They are part of every step's output, so an auto-reset (``step_and_maybe_reset``, collectors) never loses
  them: the ``"next"`` entry of the last step of an episode holds its totals.  (Over an agent step of several
  ticks, :class:`rmp_torch.transforms.AgentRateTransform` reports the last tick's ``collision_geoms`` /
  ``collision_kind``; the episode's records and counts are exact at any rate.)

All float outputs live in one float64 numpy buffer ``[N, width]`` that the env updates in place (the
bool and int outputs in one buffer each); one conversion per dtype and one ``split`` per step turn
them into every output tensor (:meth:`Outputs.tensordict`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from rmp_torch.schema import OBSTACLES, ROBOT_STATE, SAFETY, Field

BOOL_KEYS = ("done", "terminated", "truncated", *[f.key for f in SAFETY if f.dtype == "bool"])
INT_KEYS = tuple(f.key for f in SAFETY if f.dtype == "int64")
#: The int outputs' per-env shapes (any shape: counters ``[1]``, geom pairs ``[2]``, counts by kind).
INT_FIELDS = tuple((f.key, f.shape_for(0)) for f in SAFETY if f.dtype == "int64")


class Layout:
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


def float_fields(observation_size: int, dof: int, s: int, p: int) -> list[tuple[object, tuple[int, ...]]]:
    """The float outputs, in buffer order: key and per-env shape (``S`` sphere slots, ``P`` plane slots).

    The robot, obstacle and safety entries are the float fields of :mod:`rmp_torch.schema`, in its order (q, qd,
    ee_position first: they sit in that order in MuJoCo's sensordata, one block copy per tick)."""
    declared = [f for f in (*ROBOT_STATE, *OBSTACLES, *SAFETY) if f.dtype == "float"]
    return [("observation", (observation_size,)), *[(f.key, f.shape_for(dof, s, p)) for f in declared], ("reward", (1,))]


class Outputs:
    """The env's output buffers: ``floats [N, width]`` (float64), ``bools`` (:data:`BOOL_KEYS`), ``ints``
    (:data:`INT_FIELDS`), and ``views`` / ``int_views``, ``key → [N, *shape]`` numpy views of ``floats`` / ``ints``."""

    def __init__(self, n: int, observation_size: int, dof: int, s: int, p: int) -> None:
        self.float_layout = layout = Layout(float_fields(observation_size, dof, s, p))
        self.floats = np.zeros((n, layout.width))
        self.views = layout.numpy_views(self.floats)
        self.bool_layout = Layout([(key, (1,)) for key in BOOL_KEYS])
        self.bools = np.zeros((n, self.bool_layout.width), dtype=bool)
        self.int_layout = Layout(INT_FIELDS)
        self.ints = np.zeros((n, self.int_layout.width), dtype=np.int64)
        self.int_views = self.int_layout.numpy_views(self.ints)
        self._groups, self._leaves = output_keys(layout, self.bool_layout, self.int_layout)

    def tensordict(self, with_reward: bool, np_dtype: np.dtype, batch_size: torch.Size, device: torch.device) -> TensorDictBase:
        """One tensor per dtype from the numpy buffers (fresh storage each call), split into keyed views."""
        # numpy's single-threaded cast: torch's .to() goes multi-threaded above 32k elements, and waking
        # its worker threads between MuJoCo loops cost milliseconds per call on a busy 2-core machine
        values = self.float_layout.torch_views(torch.from_numpy(self.floats.astype(np_dtype)))
        values += self.bool_layout.torch_views(torch.from_numpy(self.bools.copy()))
        values += self.int_layout.torch_views(torch.from_numpy(self.ints.copy()))
        out = keyed_tensordict(self._groups, self._leaves, values, with_reward, batch_size)
        return out if device == torch.device("cpu") else out.to(device)


def output_keys(float_layout: Layout, bool_layout: Layout, int_layout: Layout) -> tuple[list, list]:
    """``(groups, leaves)``: each output's group (``"robot"``, ``"obstacles"``, ``"safety"``, or ``None`` at the top)
    and leaf name, in the order of the float, bool and int layouts' keys."""
    keys = float_layout.keys + bool_layout.keys + int_layout.keys
    return [key[0] if isinstance(key, tuple) else None for key in keys], [key[1] if isinstance(key, tuple) else key for key in keys]


def keyed_tensordict(
    groups: Sequence[str | None], leaves: Sequence[str], values: Sequence[torch.Tensor], with_reward: bool, batch_size: torch.Size
) -> TensorDictBase:
    """The env's output TensorDict from one tensor per output (``[N, *shape]``, named by ``groups`` / ``leaves``,
    :func:`output_keys`), ``"reward"`` left out unless ``with_reward``."""
    robot: dict = {}
    obstacles: dict = {}
    safety: dict = {}
    source: dict = {"robot": None, "obstacles": None, "safety": None}  # the key order of the previous versions
    by_group = {None: source, "robot": robot, "obstacles": obstacles, "safety": safety}
    for group, leaf, value in zip(groups, leaves, values):
        by_group[group][leaf] = value
    if not with_reward:
        del source["reward"]
    # _new_unsafe skips re-validating shapes we built ourselves (as torchrl's brax and
    # mujoco_playground wrappers do); nested=False: the values are already tensors / tensordicts
    new = TensorDict._new_unsafe
    source["robot"] = new(robot, batch_size=batch_size, nested=False)
    source["obstacles"] = new(obstacles, batch_size=batch_size, nested=False)
    source["safety"] = new(safety, batch_size=batch_size, nested=False)
    return new(source, batch_size=batch_size, nested=False)


def build_specs(
    n: int, dof: int, s: int, p: int, observation_size: int, torque_limits: np.ndarray, dtype: torch.dtype, device: torch.device
) -> tuple[Composite, Bounded, Unbounded, Composite]:
    """``(observation_spec, action_spec, reward_spec, done_spec)`` of a batch of ``n`` envs."""
    shape = torch.Size([n])

    def box(*dims: int) -> Unbounded:
        return Unbounded(shape=(n, *dims), dtype=dtype, device=device)

    def flag() -> Categorical:
        return Categorical(2, shape=(n, 1), dtype=torch.bool, device=device)

    def integers(*dims: int) -> Unbounded:
        return Unbounded(shape=(n, *dims), dtype=torch.int64, device=device)

    def declared(field: Field) -> Unbounded | Bounded | Categorical:
        dims = field.shape_for(dof, s, p)
        if field.dtype == "bool":
            return flag()
        if field.dtype == "int64":
            return integers(*dims)
        if field.bounds is not None:
            return Bounded(*field.bounds, shape=(n, *dims), dtype=dtype, device=device)
        return box(*dims)

    robot, obstacles, safety = (
        Composite({f.name: declared(f) for f in fields}, shape=shape, device=device) for fields in (ROBOT_STATE, OBSTACLES, SAFETY)
    )
    observation_spec = Composite(
        observation=box(observation_size), robot=robot, obstacles=obstacles, safety=safety, shape=shape, device=device
    )
    limits = torch.as_tensor(torque_limits, dtype=dtype).expand(n, dof)
    action_spec = Bounded(-limits, limits, shape=(n, dof), dtype=dtype, device=device)
    reward_spec = Unbounded(shape=(n, 1), dtype=dtype, device=device)
    done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=shape, device=device)
    return observation_spec, action_spec, reward_spec, done_spec
