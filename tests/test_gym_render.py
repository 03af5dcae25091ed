"""Gymnasium single-env versions (envs/gym_envs.py) and offscreen rendering (envs/render.py).

The rendering tests need an OpenGL context.  MuJoCo picks its backend when it is first imported: on a
machine without a display run the tests with ``MUJOCO_GL=egl`` (or ``osmesa``), e.g.
``MUJOCO_GL=egl python -m pytest tests``; without a working backend they skip and say why.
"""

from __future__ import annotations

import importlib
import os
import sys
import warnings

os.environ.setdefault("RL_WARNINGS", "0")
if "mujoco" not in sys.modules and not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"  # only effective when this module is the first to import mujoco

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import envs  # noqa: E402, F401  (registers the gymnasium ids)
from envs import render  # noqa: E402
from envs.gym_envs import ENV_IDS  # noqa: E402
from rmp_torch.robots import jaco2  # noqa: E402

Image = pytest.importorskip("PIL.Image", reason="Pillow reads the GIFs back (it comes with matplotlib, a pytorch-kinematics dependency)")

TRAJ = "rmp_torch/JacoTrajFollow-v0"
TASK_MODULES = {TRAJ: "envs.traj_env", "rmp_torch/JacoDoorOpen-v0": "envs.door_env", "rmp_torch/JacoBlockPush-v0": "envs.block_env"}
#: check_env's advice that holds by design: torques in N·m (not [-1, 1]) and unbounded observation vectors
EXPECTED_WARNINGS = ("symmetric and normalized space", "minimum value is -infinity", "maximum value is infinity")

needs_gl = pytest.mark.skipif(render.gl_unavailable_reason() is not None, reason=str(render.gl_unavailable_reason()))


def require_task(env_id: str) -> None:
    try:
        importlib.import_module(TASK_MODULES[env_id])
    except ImportError as error:
        pytest.skip(f"{env_id}: task module {TASK_MODULES[env_id]} not importable ({error})")


def test_ids_registered_on_import() -> None:
    assert set(ENV_IDS) == set(TASK_MODULES)
    for env_id in ENV_IDS:
        assert env_id in gym.registry


@pytest.mark.parametrize("env_id", list(TASK_MODULES))
def test_check_env(env_id: str) -> None:
    require_task(env_id)
    gl = render.gl_unavailable_reason() is None
    env = gym.make(env_id, render_mode="rgb_array" if gl else None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=not gl)
    unexpected = [str(w.message) for w in caught if not any(text in str(w.message) for text in EXPECTED_WARNINGS)]
    assert not unexpected, unexpected
    env.close()


@pytest.mark.parametrize("env_id", list(TASK_MODULES))
def test_spaces_and_info(env_id: str) -> None:
    require_task(env_id)
    env = gym.make(env_id)
    limits = np.asarray(jaco2().torque_limits, dtype=np.float32)
    space = env.action_space
    assert space.shape == (7,) and space.dtype == np.float32
    np.testing.assert_array_equal(space.high, limits)
    np.testing.assert_array_equal(space.low, -limits)
    np.testing.assert_array_equal(space.high, np.asarray(env.unwrapped.batched.robot.torque_limits, dtype=np.float32))
    obs, info = env.reset(seed=0)
    size = env.unwrapped.batched.observation_size
    assert env.observation_space.shape == (size,) and obs.shape == (size,) and obs.dtype == np.float32
    if env_id == TRAJ:
        assert size == 29
    obs, reward, terminated, truncated, info = env.step(np.zeros(7, dtype=np.float32))
    assert isinstance(reward, float) and terminated is False and truncated is False
    for key in ("collision", "joint_limit", "diverged", "is_success"):
        assert isinstance(info[key], bool), key
    for key in ("collision_force", "max_collision_force"):
        assert isinstance(info[key], float), key
    for key in ("collision_count", "joint_limit_count", "ticks"):
        assert isinstance(info[key], int), key
    assert info["ticks"] == 1
    env.close()


def rollout(env: gym.Env, seed: int, steps: int) -> list:
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        action = 0.2 * env.action_space.sample()
        out.append(env.step(action))
    return out


def test_seed_determinism() -> None:
    a, b = gym.make(TRAJ), gym.make(TRAJ, eval_obstacles=False)
    first, second = rollout(a, 7, 40), rollout(b, 7, 40)
    np.testing.assert_array_equal(first[0], second[0])
    for (obs0, rew0, term0, trunc0, info0), (obs1, rew1, term1, trunc1, info1) in zip(first[1:], second[1:]):
        np.testing.assert_array_equal(obs0, obs1)
        assert (rew0, term0, trunc0, info0) == (rew1, term1, trunc1, info1)
    # the same env reseeded repeats itself; another seed draws another scene (the via points, obs[13:25])
    np.testing.assert_array_equal(rollout(a, 7, 40)[-1][0], first[-1][0])
    other, _ = a.reset(seed=8)
    assert not np.array_equal(other[13:25], first[0][13:25])
    # reset() without a seed continues the seeded stream: a new scene, reproducibly
    a.reset(seed=7)
    b.reset(seed=7)
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])
    assert not np.array_equal(a.reset()[0][13:25], first[0][13:25])


def test_ticks_per_step_aggregates_ticks() -> None:
    fine, coarse = gym.make(TRAJ), gym.make(TRAJ, ticks_per_step=5)
    fine.reset(seed=3)
    coarse.reset(seed=3)
    action = np.linspace(-1.0, 1.0, 7, dtype=np.float32)
    steps = [fine.step(action) for _ in range(5)]
    obs, reward, _, _, info = coarse.step(action)
    np.testing.assert_array_equal(obs, steps[-1][0])
    assert reward == pytest.approx(sum(step[1] for step in steps), rel=1e-12)
    assert info["ticks"] == 5
    tick_seconds = 0.002 * coarse.unwrapped.batched.substeps
    assert coarse.unwrapped.metadata["render_fps"] == pytest.approx(1.0 / (5 * tick_seconds))


def test_write_rollout_gif_pillow(tmp_path) -> None:
    frames = [np.full((24, 32, 3), 40 * k, dtype=np.uint8) for k in range(5)]
    for k, frame in enumerate(frames):
        frame[:, : 4 * (k + 1), 0] = 255
    path = render.write_rollout(frames, tmp_path / "synthetic.gif", fps=10)
    with Image.open(path) as gif:
        assert gif.n_frames == 5 and gif.size == (32, 24)
        gif.seek(3)
        np.testing.assert_allclose(np.asarray(gif.convert("RGB"), dtype=float), frames[3], atol=8)
    with pytest.raises(ValueError):
        render.write_rollout([], tmp_path / "empty.gif")
    try:
        import imageio  # noqa: F401
    except ImportError:
        with pytest.raises(RuntimeError, match="imageio"):
            render.write_rollout(frames, tmp_path / "video.mp4")
    else:
        assert render.write_rollout([np.full((32, 32, 3), 40 * k, np.uint8) for k in range(5)], tmp_path / "video.mp4").stat().st_size > 0


@needs_gl
def test_rendered_frames_show_the_arm() -> None:
    env = envs.TrajFollowEnv(1, seed=0)
    with render.EnvRenderer(env, height=120, width=160) as renderer:
        frame = renderer.render(0)
        assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
        assert frame.astype(float).std() > 10.0
        # the arm is in view: hiding the robot's geom group changes a good part of the frame
        renderer.option.geomgroup[3] = 0
        without_arm = renderer.render(0)
        renderer.option.geomgroup[3] = 1
        assert (np.abs(frame.astype(int) - without_arm).max(axis=-1) > 30).mean() > 0.02
        # moving the arm changes the frame
        d = env.datas[0]
        d.qpos[:7] += np.array([0.8, 0.4, 0.0, 0.5, 0.0, 0.0, 0.0])
        env.refresh()
        moved = renderer.render(0)
        assert (np.abs(frame.astype(int) - moved).max(axis=-1) > 30).mean() > 0.01
        np.testing.assert_array_equal(renderer.render(0), moved)  # same state, same frame


@needs_gl
def test_gym_render_and_rollout_gif(tmp_path) -> None:
    env = gym.make(TRAJ, render_mode="rgb_array", render_height=96, render_width=128)
    env.reset(seed=1)
    frames = [env.render()]
    assert frames[0].shape == (96, 128, 3) and frames[0].dtype == np.uint8
    action = np.array([6.0, 0, 0, 0, 0, 0, 0], dtype=np.float32)
    for _ in range(5):
        for _ in range(40):
            obs, *_ = env.step(action + env.unwrapped.batched.arm.bias[0].astype(np.float32))
        frames.append(env.render())
    assert all(not np.array_equal(a, b) for a, b in zip(frames, frames[1:]))
    path = render.write_rollout(frames, tmp_path / "rollout.gif", fps=12.5)
    with Image.open(path) as gif:
        assert gif.n_frames == len(frames) and gif.size == (128, 96)
    env.close()
    env.close()  # closing twice is fine
