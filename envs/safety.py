"""The safety-event monitor of the batched Jaco env (:class:`SafetyMonitor`): collisions, joint-limit
events, contact forces and diverging simulations, with their per-env buffers.

Safety events (every control tick):

* **collision** — a contact between a robot geom (base, links, hand) and any other geom, robot
  self-contacts included (MuJoCo already skips parent–child pairs), except pairs the task allows
  (``JacoBatchedEnv._allowed_contact_pairs``, e.g. hand–door handle).  A contact counts during
  the tick whose constraint solve gave it a force (``mj_contactForce``).
* **joint-limit event** — a limited joint within ``joint_limit_margin`` (default 0.1 rad, the VICES
  door task's value) of either end of its range.

Each event's *onset* (first tick of a run of ticks in the event) adds its penalty (default −50, VICES)
and increments its counter; with the default flags an event also terminates the episode, as in the
paper (the ablation switches termination off).

A diverging simulation (non-finite state, a joint faster than ``max_joint_speed``, or a MuJoCo
bad-state / arena-full warning, after which MuJoCo silently resets the data itself) is detected here
(:meth:`SafetyMonitor.detect_divergence`); the env resets it, flags it in ``("safety", "diverged")``
and terminates it, with reward 0.

Who touched what: each tick's collision carries the geom pair of its counted contact with the largest normal
force (``collision_geoms``, MuJoCo geom ids, the robot's geom first; ``collision_force`` is that contact's force)
and the pair's **kind** (:data:`rmp_torch.schema.COLLISION_KINDS`), derived from the model alone by
:func:`geom_kinds` / :func:`collision_kind_table`:

* ``obstacle`` — an evaluation sphere (the geoms of the obstacle-slot bodies, :func:`envs.scene.obstacle_body_name`);
* ``environment`` — the static scene: geoms welded to the world (floor, table, pedestal, door frame) and any other
  mocap body's geoms;
* ``task_object`` — geoms of a body that moves by its own joints and is not the robot (door panel and handle, block);
* ``self`` — a robot geom on a robot geom.

The episode keeps the pair of its first collision onset (``first_collision_geoms``) and its onsets by kind
(``collision_kind_counts``, counted with the kind of the onset tick's pair); :meth:`SafetyMonitor.geom_name` names ids.

The monitor writes its outputs (the ``collision`` / ``joint_limit`` flags, ``collision_force``,
``max_collision_force``, the counters and the geom pairs) into the env's output buffers (:class:`envs.layout.Outputs`).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from envs import scene
from envs.layout import BOOL_KEYS, Outputs
from rmp_torch.robots.serial_robot import SerialRobot
from rmp_torch.schema import COLLISION_KINDS

#: Indices of the collision kinds (:data:`rmp_torch.schema.COLLISION_KINDS`); −1: no collision.
OBSTACLE, ENVIRONMENT, TASK_OBJECT, SELF = (COLLISION_KINDS.index(k) for k in ("obstacle", "environment", "task_object", "self"))
NO_COLLISION = -1


def obstacle_geom_mask(model: mujoco.MjModel) -> np.ndarray:
    """``[ngeom]`` bool: geoms of the obstacle-slot bodies (``obstacle_0``, ``obstacle_1``, … while they exist)."""
    bodies = []
    while (b := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, scene.obstacle_body_name(len(bodies)))) >= 0:
        bodies.append(b)
    return np.isin(model.geom_bodyid, bodies)


def geom_kinds(model: mujoco.MjModel, robot_geoms: np.ndarray) -> np.ndarray:
    """``[ngeom]`` int8: the kind of a robot contact with geom ``g`` (module docstring): ``SELF`` for a robot geom,
    ``OBSTACLE`` for an obstacle slot's, ``TASK_OBJECT`` for a body with its own joints, else ``ENVIRONMENT``."""
    body = model.geom_bodyid
    welded_to_world = model.body_weldid[body] == 0
    mocap = model.body_mocapid[body] >= 0
    kinds = np.full(model.ngeom, ENVIRONMENT, dtype=np.int8)
    kinds[~welded_to_world & ~mocap] = TASK_OBJECT
    kinds[obstacle_geom_mask(model)] = OBSTACLE
    kinds[robot_geoms] = SELF
    return kinds


def collision_kind_table(model: mujoco.MjModel, robot_geoms: np.ndarray, pair_table: np.ndarray) -> np.ndarray:
    """``[ngeom, ngeom]`` int8: the kind of a contact between geoms ``a`` and ``b`` that counts as a collision
    (``pair_table``, :func:`envs.scene.collision_pair_table`): the other geom's :func:`geom_kinds` when one of them
    is the robot's, ``SELF`` when both are; :data:`NO_COLLISION` for the pairs that do not count.  Symmetric."""
    kinds = geom_kinds(model, robot_geoms)
    table = np.where(robot_geoms[:, None], kinds[None, :], kinds[:, None]).astype(np.int8)
    table[~pair_table] = NO_COLLISION
    return table


def joint_limit_distances(q: np.ndarray, robot: SerialRobot) -> np.ndarray:
    """``[N, L]`` each limited joint's distance to its nearer limit (rad; negative past it) from ``q [N, n]``: (the block
    task's ``observe_joint_limits`` observation entries, the diagnostic scripts' joint margins) (``L``: the robot's limited joints,
    in chain order)."""
    limited = np.flatnonzero(robot.limited)
    lower, upper = np.asarray(robot.joint_lower)[limited], np.asarray(robot.joint_upper)[limited]
    angles = np.asarray(q, dtype=np.float64)[:, limited]
    return np.minimum(angles - lower, upper - angles)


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


class SafetyMonitor:
    """Per-env safety events of N ``MjData`` sharing one ``MjModel``; see the module docstring.

    Args:
        model, datas: the scene and the N simulations.
        robot: the robot (joint limits).
        robot_geoms: ``[ngeom]`` bool, the robot's geoms (``scene.robot_geom_mask``).
        allowed_pairs: geom-name pairs whose contacts are not collisions; the scene holds a contact sensor
            ``rmp_allowed_contact_{k}`` for pair ``k``.
        gather: the env's ``[N, W]`` per-tick gather buffer (state columns, then MuJoCo's warning counters
            from column ``warn_col`` on); ``qd`` its ``[N, dof]`` joint-velocity view.
        outputs: the env's output buffers, where the monitor writes its flags, forces and counters.
        collision_penalty, joint_limit_penalty, terminate_on_collision, terminate_on_joint_limit,
        joint_limit_margin, max_joint_speed: as the env's arguments.

    Attributes:
        collision, collision_force: ``[N]`` a counted contact in this tick, and its largest normal force (N).
        collision_geoms, collision_kind: ``[N, 2]`` / ``[N]`` int64, that contact's geom ids (the robot's first; two
            robot geoms in increasing order) and kind (module docstring); −1 without a collision.
        first_collision_geoms: ``[N, 2]`` int64, ``collision_geoms`` at the episode's first collision onset (−1 before).
        collision_kind_counts: ``[N, K]`` int64, the episode's collision onsets by kind.
        geom_names: ``[ngeom]`` the model's geom names (``"geom_{id}"`` for an unnamed geom).
        kind_table: ``[ngeom, ngeom]`` int8, :func:`collision_kind_table`.
        prev_collision, prev_joint_limit: ``[N]`` the previous tick's events (onsets are the rising edges).
        collision_count, joint_limit_count: ``[N]`` int64 event onsets of the episode.
        max_force: ``[N]`` the episode's largest counted contact force (N).
        events_pending: any True in the event arrays (else their upkeep is skipped).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        datas: list[mujoco.MjData],
        robot: SerialRobot,
        robot_geoms: np.ndarray,
        allowed_pairs: list[tuple[str, str]],
        gather: np.ndarray,
        qd: np.ndarray,
        warn_col: int,
        outputs: Outputs,
        *,
        collision_penalty: float,
        joint_limit_penalty: float,
        terminate_on_collision: bool,
        terminate_on_joint_limit: bool,
        joint_limit_margin: float,
        max_joint_speed: float,
    ) -> None:
        n = len(datas)
        self.num_envs, self.model = n, model
        self.collision_penalty, self.joint_limit_penalty = collision_penalty, joint_limit_penalty
        self.terminate_on_collision, self.terminate_on_joint_limit = terminate_on_collision, terminate_on_joint_limit
        self.max_joint_speed = max_joint_speed
        self._pair_table = scene.collision_pair_table(model, robot_geoms, allowed_pairs)
        self._robot_geoms = np.asarray(robot_geoms, dtype=bool)
        self.kind_table = collision_kind_table(model, self._robot_geoms, self._pair_table)
        self.geom_names = tuple(model.geom(g).name or f"geom_{g}" for g in range(model.ngeom))
        self._data_ids = {id(d): i for i, d in enumerate(datas)}
        contact = model.sensor(scene.SENSOR_ROBOT_CONTACT).adr[0]
        self._contact_found = [row[contact : contact + 1] for row in (d.sensordata for d in datas)]
        self._allowed_found = [int(model.sensor(f"rmp_allowed_contact_{k}").adr[0]) for k in range(len(allowed_pairs))]
        self._gather, self._qd, self._warn_col = gather, qd, warn_col
        self._divergence_cols = warn_col + np.array([int(w) for w in DIVERGENCE_WARNINGS])
        self._outputs = outputs
        self._collision_flag, self._joint_limit_flag = BOOL_KEYS.index(("safety", "collision")), BOOL_KEYS.index(("safety", "joint_limit"))

        self.collision = np.zeros(n, dtype=bool)
        self.collision_force = np.zeros(n)
        self.prev_collision = np.zeros(n, dtype=bool)
        self.prev_joint_limit = np.zeros(n, dtype=bool)
        self.events_pending = False
        self.collision_count = np.zeros(n, dtype=np.int64)
        self.joint_limit_count = np.zeros(n, dtype=np.int64)
        self.max_force = np.zeros(n)
        self.collision_geoms = np.full((n, 2), NO_COLLISION, dtype=np.int64)
        self.collision_kind = np.full(n, NO_COLLISION, dtype=np.int64)
        self.first_collision_geoms = np.full((n, 2), NO_COLLISION, dtype=np.int64)
        self.collision_kind_counts = np.zeros((n, len(COLLISION_KINDS)), dtype=np.int64)
        self._force = np.zeros(6)
        limited = robot.limited
        # |q − mid| > half ⇔ q outside [lower + margin, upper − margin]; only limited joints are tested
        limited_ids = np.flatnonzero(limited)
        lo = robot.joint_lower[limited_ids] + joint_limit_margin
        hi = robot.joint_upper[limited_ids] - joint_limit_margin
        steps = np.diff(limited_ids)
        # a strided slice (a view) when the limited joints are evenly spaced, as the Jaco's 2, 4, 6 are
        evenly = len(limited_ids) > 1 and np.all(steps == steps[0])
        self._limited = slice(int(limited_ids[0]), int(limited_ids[-1]) + 1, int(steps[0])) if evenly else limited_ids
        self._limit_mid, self._limit_half = (lo + hi) / 2, (hi - lo) / 2

    def start_tick(self) -> None:
        """Clear the per-tick collision flags and forces before a tick (skipped when none is set)."""
        if self.events_pending:
            self.collision[:] = False
            self.collision_force[:] = 0.0
            self.collision_geoms[:] = NO_COLLISION
            self.collision_kind[:] = NO_COLLISION

    def reset(self, env_ids: np.ndarray) -> None:
        """A fresh episode for ``env_ids``: events, counters and forces cleared."""
        for array in (self.prev_collision, self.prev_joint_limit, self.collision_count, self.joint_limit_count):
            array[env_ids] = 0
        for array in (self.max_force, self.collision, self.collision_force, self.collision_kind_counts):
            array[env_ids] = 0
        for array in (self.collision_geoms, self.collision_kind, self.first_collision_geoms):
            array[env_ids] = NO_COLLISION

    def geom_name(self, geom: int) -> str:
        """The name of MuJoCo geom id ``geom`` (``""`` for −1, no geom)."""
        geom = int(geom)
        if geom == NO_COLLISION:
            return ""
        if not 0 <= geom < len(self.geom_names):
            raise IndexError(f"geom id {geom} is not in the model (ngeom = {len(self.geom_names)})")
        return self.geom_names[geom]

    def pair_kind(self, geom1: int, geom2: int) -> str:
        """The collision kind (:data:`rmp_torch.schema.COLLISION_KINDS`) of a contact between two geom ids; ``""`` for
        a pair that is not a collision (allowed, between two non-robot geoms, or −1)."""
        if geom1 < 0 or geom2 < 0:
            return ""
        kind = int(self.kind_table[geom1, geom2])
        return COLLISION_KINDS[kind] if kind >= 0 else ""

    def check_contacts(self, d: mujoco.MjData) -> None:
        """Classify ``d``'s contacts (called only when there are some) and record collisions and forces."""
        i = self._data_ids[id(d)]
        robot_found = self._contact_found[i][0]
        if robot_found == 0:
            return  # contacts between other bodies only (robot-contact sensor, computed in mj_step2)
        if self._allowed_found and robot_found <= sum(d.sensordata[k] for k in self._allowed_found):
            return  # every robot contact is an allowed pair (those sensors count the same contact list)
        contact = d.contact
        geom1, geom2 = contact.geom1, contact.geom2
        hits = np.flatnonzero(self._pair_table[geom1, geom2] & (contact.exclude == 0))
        if len(hits) == 0:
            return
        force = self._force
        best, best_force = -1, -1.0
        for c in hits:
            mujoco.mj_contactForce(self.model, d, int(c), force)
            if abs(force[0]) > best_force:  # the first of equal forces
                best, best_force = int(c), abs(force[0])
        if not self.collision[i] or best_force > self.collision_force[i]:  # the tick's largest so far: its pair
            a, b = int(geom1[best]), int(geom2[best])
            robot = self._robot_geoms
            if robot[b] and (not robot[a] or b < a):
                a, b = b, a
            self.collision_geoms[i] = (a, b)
            self.collision_kind[i] = self.kind_table[a, b]
            self.collision_force[i] = max(self.collision_force[i], best_force)
        self.collision[i] = True
        self.events_pending = True

    def detect_divergence(self) -> np.ndarray | None:
        """``[N]`` bool of diverged envs, or ``None`` when there are none (the common case: four whole-array reductions)."""
        g, qd = self._gather, self._qd
        # one sum over the whole (contiguous) gather is non-finite iff some state entry is NaN/inf (or the
        # state is astronomically large: diverged too); the warning counters in it are small finite counts
        limit = self.max_joint_speed
        if math.isfinite(g.sum()) and not g[:, self._warn_col :].any() and qd.max() <= limit and qd.min() >= -limit:
            return None
        state = g[:, : self._warn_col]
        diverged = ~np.isfinite(state).all(axis=1) | (g[:, self._divergence_cols] > 0).any(axis=1) | ~(np.abs(qd) <= limit).all(axis=1)
        return diverged if diverged.any() else None  # e.g. only a harmless warning (inertia) was raised

    def joint_limit(self, q: np.ndarray) -> np.ndarray | None:
        """``[N]`` bool: a limited joint of ``q [N, dof]`` within the margin of its range; ``None`` when none is."""
        outside = np.abs(q[:, self._limited] - self._limit_mid) > self._limit_half
        return outside.any(axis=1) if outside.any() else None

    def events(self, reward: np.ndarray, terminated: np.ndarray, joint_limit: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Flags, onsets, counters, penalties and terminations of collisions and joint-limit events."""
        collision = self.collision
        if joint_limit is None:
            joint_limit = np.zeros(self.num_envs, dtype=bool)
        collision_onset = collision & ~self.prev_collision
        joint_limit_onset = joint_limit & ~self.prev_joint_limit
        self.prev_collision[:] = collision
        self.prev_joint_limit[:] = joint_limit
        if collision_onset.any():
            onsets = np.flatnonzero(collision_onset)
            first = onsets[self.collision_count[onsets] == 0]
            self.first_collision_geoms[first] = self.collision_geoms[first]
            np.add.at(self.collision_kind_counts, (onsets, self.collision_kind[onsets]), 1)
        self.collision_count += collision_onset
        self.joint_limit_count += joint_limit_onset
        np.maximum(self.max_force, self.collision_force, out=self.max_force)
        reward = reward + self.collision_penalty * collision_onset + self.joint_limit_penalty * joint_limit_onset
        if self.terminate_on_collision:
            terminated = terminated | collision
        if self.terminate_on_joint_limit:
            terminated = terminated | joint_limit
        bools = self._outputs.bools
        bools[:, self._collision_flag] = collision
        bools[:, self._joint_limit_flag] = joint_limit
        self.events_pending = bool(collision.any() or joint_limit.any())
        self.write_outputs()
        return reward, terminated

    def write_outputs(self) -> None:
        """Forces, counters and geom pairs into the output buffers (a tick whose collision was dropped, a diverged
        simulation's, shows no pair)."""
        o = self._outputs
        o.views[("safety", "collision_force")][:, 0] = self.collision_force
        o.views[("safety", "max_collision_force")][:, 0] = self.max_force
        ints = o.int_views
        ints[("safety", "collision_count")][:, 0] = self.collision_count
        ints[("safety", "joint_limit_count")][:, 0] = self.joint_limit_count
        geoms, kind = ints[("safety", "collision_geoms")], ints[("safety", "collision_kind")][:, 0]
        geoms[:] = self.collision_geoms
        kind[:] = self.collision_kind
        dropped = ~self.collision
        geoms[dropped] = NO_COLLISION
        kind[dropped] = NO_COLLISION
        ints[("safety", "first_collision_geoms")][:] = self.first_collision_geoms
        ints[("safety", "collision_kind_counts")][:] = self.collision_kind_counts
