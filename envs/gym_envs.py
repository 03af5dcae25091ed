"""Gymnasium single-env versions of the Jaco tasks, registered on ``import envs``::

    import gymnasium as gym
    import envs  # registers the ids below

    env = gym.make("rmp_torch/JacoTrajFollow-v0", render_mode="rgb_array", eval_obstacles=True)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Ids and tasks (extra ``gym.make`` keyword arguments go to the task's constructor, e.g. ``eval_obstacles``,
``max_ticks``, ``substeps``, ``terminate_on_collision``):

* ``rmp_torch/JacoTrajFollow-v0`` — :class:`envs.traj_env.TrajFollowEnv`;
* ``rmp_torch/JacoDoorOpen-v0`` — ``envs.door_env:DoorEnv``;
* ``rmp_torch/JacoBlockPush-v0`` — ``envs.block_env:BlockEnv``.

The task module is imported when the env is made, not on ``import envs``.

Each is a :class:`JacoGymEnv`: a ``gymnasium.Env`` around the batched TorchRL env with ``num_envs=1``.

* **action** — joint torques, ``Box(-τ_lim, τ_lim, (7,), float32)`` with ``τ_lim = robot.torque_limits`` (N·m);
  the batched env clips to the same limits and rejects NaN/inf.
* **observation** — the task's agent vector ``"observation"`` (``Box(-inf, inf, (D,), float32)``; D = 29 for
  the trajectory task).
* **step** — ``ticks_per_step`` control ticks (default 1: one 10 ms tick at the default ``substeps=5``) at a constant torque;
  the reward is the sum of the ticks' rewards (per-tick scale, see the task's docstring), and the step
  stops early when the episode ends.  The task truncates by itself after ``max_ticks`` ticks, so no
  ``TimeLimit`` is registered.
* **info** (after ``reset`` and every ``step``) — the safety keys of the batched env: ``collision``,
  ``joint_limit``, ``diverged`` (bool, any tick of this step), ``collision_force`` (N, largest of this
  step), ``max_collision_force`` (N, episode), ``collision_count``, ``joint_limit_count`` (int, episode
  event onsets); plus ``is_success`` (the episode terminated and not by a safety termination or a
  divergence; a tick with both a success and a terminating event counts as a failure) and ``ticks``
  (control ticks elapsed in the episode).
* **seeding** — ``reset(seed=s)`` reseeds the task's scene generator (same seed ⇒ same scene and, with the
  same actions, the same rollout); ``reset()`` draws the next scene of the stream.
* **render** — ``render_mode="rgb_array"`` gives ``[height, width, 3]`` uint8 frames from
  :class:`envs.render.EnvRenderer` (headless machines: see :mod:`envs.render` about ``MUJOCO_GL``);
  ``metadata["render_fps"]`` is the simulated step rate.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from envs import render as _render

SAFETY_BOOL_KEYS = ("collision", "joint_limit", "diverged")
SAFETY_INT_KEYS = ("collision_count", "joint_limit_count")


def _load(entry: str | type) -> type:
    if isinstance(entry, type):
        return entry
    module, _, name = entry.partition(":")
    return getattr(importlib.import_module(module), name)


class JacoGymEnv(gymnasium.Env):
    """A gymnasium ``Env`` around one :class:`~envs.base.JacoBatchedEnv` task with ``num_envs=1``; see the module docstring.

    Args:
        task: the batched env class or ``"module:Class"`` (default: the class attribute :attr:`task`).
        render_mode: ``None`` or ``"rgb_array"``.
        ticks_per_step: control ticks per ``step`` call.
        render_height, render_width: frame size (pixels).
        camera: a ``mujoco.MjvCamera`` or camera name, ``None`` for :func:`envs.render.default_camera`.
        **task_kwargs: the task's constructor options (``eval_obstacles``, ``max_ticks``, ``seed``, …).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 500}
    #: the batched task, a class or ``"module:Class"`` (imported when the env is made)
    task: str | type = "envs.traj_env:TrajFollowEnv"

    def __init__(
        self,
        task: str | type | None = None,
        render_mode: str | None = None,
        *,
        ticks_per_step: int = 1,
        render_height: int = 360,
        render_width: int = 480,
        camera: Any = None,
        **task_kwargs: Any,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if ticks_per_step < 1:
            raise ValueError("ticks_per_step must be >= 1")
        if "num_envs" in task_kwargs:
            raise ValueError("a gymnasium env is a single env: num_envs is always 1")
        self.render_mode = render_mode
        self.ticks_per_step = int(ticks_per_step)
        self.batched = _load(self.task if task is None else task)(1, **task_kwargs)
        limits = np.asarray(self.batched.torque_limits, dtype=np.float32)
        self.action_space = spaces.Box(-limits, limits, dtype=np.float32)
        size = int(self.batched.observation_spec["observation"].shape[-1])
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)
        tick_seconds = float(self.batched.model.opt.timestep) * self.batched.substeps
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / (tick_seconds * self.ticks_per_step)}
        self._render_size = (int(render_height), int(render_width))
        self._camera = camera
        self._renderer: _render.EnvRenderer | None = None
        self._td = None
        self._action = torch.zeros(1, self.batched.robot.dof, dtype=self.batched.float_dtype)

    # ---- gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.batched.set_seed(int(seed))
        self._td = td = self.batched.reset()
        return self._observation(td), self._info(td, collision_force=0.0, any_flags=dict.fromkeys(SAFETY_BOOL_KEYS, False))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        torques = np.asarray(action, dtype=np.float64).reshape(-1)
        if torques.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {np.shape(action)}")
        self._action[0] = torch.from_numpy(torques)
        td = self._td
        reward, force = 0.0, 0.0
        flags = dict.fromkeys(SAFETY_BOOL_KEYS, False)
        for _ in range(self.ticks_per_step):
            td.set("action", self._action.clone())
            td = self.batched.step(td)["next"]
            reward += float(td["reward"])
            force = max(force, float(td["safety", "collision_force"]))
            for key in SAFETY_BOOL_KEYS:
                flags[key] = flags[key] or bool(td["safety", key])
            if bool(td["done"]):
                break
        self._td = td
        terminated, truncated = bool(td["terminated"]), bool(td["truncated"])
        return self._observation(td), reward, terminated, truncated, self._info(td, force, flags, terminated=terminated)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode: make the env with render_mode='rgb_array'")
            return None
        if self._renderer is None:
            height, width = self._render_size
            self._renderer = _render.EnvRenderer(self.batched, height, width, self._camera)
        return self._renderer.render(0)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()

    # ---- helpers --------------------------------------------------------------------------------
    def _observation(self, td) -> np.ndarray:
        return td["observation"][0].numpy().astype(np.float32)  # a fresh array every call

    def _info(self, td, collision_force: float, any_flags: dict[str, bool], terminated: bool = False) -> dict[str, Any]:
        safety = td["safety"]
        info: dict[str, Any] = dict(any_flags)
        info["collision_force"] = collision_force
        info["max_collision_force"] = float(safety["max_collision_force"])
        for key in SAFETY_INT_KEYS:
            info[key] = int(safety[key])
        batched = self.batched
        safety_end = (
            any_flags["diverged"]
            or (any_flags["collision"] and batched.terminate_on_collision)
            or (any_flags["joint_limit"] and batched.terminate_on_joint_limit)
        )
        info["is_success"] = bool(terminated and not safety_end)
        info["ticks"] = int(batched.ticks[0])
        return info


class JacoTrajFollowEnv(JacoGymEnv):
    """``rmp_torch/JacoTrajFollow-v0``: :class:`envs.traj_env.TrajFollowEnv` as a gymnasium env."""

    task = "envs.traj_env:TrajFollowEnv"


class JacoDoorOpenEnv(JacoGymEnv):
    """``rmp_torch/JacoDoorOpen-v0``: ``envs.door_env:DoorEnv`` as a gymnasium env."""

    task = "envs.door_env:DoorEnv"


class JacoBlockPushEnv(JacoGymEnv):
    """``rmp_torch/JacoBlockPush-v0``: ``envs.block_env:BlockEnv`` as a gymnasium env."""

    task = "envs.block_env:BlockEnv"


#: gymnasium id → entry point (the task module is imported by ``gymnasium.make``, not here)
ENV_IDS = {
    "rmp_torch/JacoTrajFollow-v0": "envs.gym_envs:JacoTrajFollowEnv",
    "rmp_torch/JacoDoorOpen-v0": "envs.gym_envs:JacoDoorOpenEnv",
    "rmp_torch/JacoBlockPush-v0": "envs.gym_envs:JacoBlockPushEnv",
}


def register_envs() -> None:
    """Register :data:`ENV_IDS` with gymnasium (idempotent; ``import envs`` calls it)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)


register_envs()
