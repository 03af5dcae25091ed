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

The monitor writes its outputs (the ``collision`` / ``joint_limit`` flags, ``collision_force``,
``max_collision_force`` and the counters) into the env's output buffers (:class:`envs.layout.Outputs`).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from envs import scene
from envs.layout import BOOL_KEYS, Outputs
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

    def reset(self, env_ids: np.ndarray) -> None:
        """A fresh episode for ``env_ids``: events, counters and forces cleared."""
        for array in (self.prev_collision, self.prev_joint_limit, self.collision_count, self.joint_limit_count):
            array[env_ids] = 0
        for array in (self.max_force, self.collision, self.collision_force):
            array[env_ids] = 0

    def check_contacts(self, d: mujoco.MjData) -> None:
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
        largest = self.collision_force[i]
        for c in hits:
            mujoco.mj_contactForce(self.model, d, int(c), force)
            largest = max(largest, abs(force[0]))
        self.collision[i] = True
        self.collision_force[i] = largest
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
        """Forces and counters into the output buffers."""
        o = self._outputs
        o.views[("safety", "collision_force")][:, 0] = self.collision_force
        o.views[("safety", "max_collision_force")][:, 0] = self.max_force
        o.ints[:, 0] = self.collision_count
        o.ints[:, 1] = self.joint_limit_count
