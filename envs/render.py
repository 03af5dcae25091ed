"""Offscreen ``rgb_array`` frames of a batched Jaco env and a helper that writes a rollout to a GIF or MP4.

Usage::

    import envs  # sets MUJOCO_GL=egl on a headless Linux machine if mujoco is not imported yet
    from envs.render import EnvRenderer, write_rollout

    env = envs.TrajFollowEnv(4, seed=0)
    with EnvRenderer(env, height=240, width=320) as renderer:
        frames = []
        td = env.reset()
        for _ in range(100):
            td["action"] = td["robot", "bias"]
            td = env.step(td)["next"]
            frames.append(renderer.render(index=2))  # env 2 of the batch, [240, 320, 3] uint8
    write_rollout(frames, "rollout.gif", fps=25)

**Headless OpenGL.** MuJoCo picks its OpenGL backend once, when ``mujoco`` is first imported, from the
``MUJOCO_GL`` environment variable (``glfw`` — needs a display —, ``egl`` or ``osmesa``).  Without a
display, set ``MUJOCO_GL=egl`` (or ``osmesa``) *before* anything imports mujoco, e.g.
``MUJOCO_GL=egl python train.py``.  As a convenience, importing this module (``import envs`` does) sets
``MUJOCO_GL=egl`` when it is unset, the platform is Linux, there is no ``DISPLAY`` / ``WAYLAND_DISPLAY``
and mujoco is not imported yet (``osmesa`` if no EGL library is found).  Debian packages:
``libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1`` for EGL (software rendering with Mesa's llvmpipe when
there is no GPU; an NVIDIA driver brings its own EGL), ``libosmesa6`` for OSMesa; ``libgl1`` for GLFW/GLX.
:func:`gl_unavailable_reason` tells whether rendering works in this process and why not.

The robot's capsules are in geom group 3, which MuJoCo hides by default: :func:`scene_option` shows every
geom group.  The camera (:func:`default_camera`) is a fixed free camera 2.2 m from a point 30 cm in front of
and above the robot base, looking down 30° from behind the arm on its +y side (so the door's front face and
handle are in view); it is placed relative to the base, so it suits every task.
"""

from __future__ import annotations

import ctypes.util
import os
import sys
from collections.abc import Sequence
from pathlib import Path

if (
    "mujoco" not in sys.modules
    and not os.environ.get("MUJOCO_GL")
    and sys.platform.startswith("linux")
    and not os.environ.get("DISPLAY")
    and not os.environ.get("WAYLAND_DISPLAY")
):
    os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") or not ctypes.util.find_library("OSMesa") else "osmesa"

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

#: Camera pose relative to the robot base (m, degrees): point looked at, distance, azimuth, elevation.
CAMERA_LOOKAT_OFFSET = (0.3, 0.0, 0.3)
CAMERA_DISTANCE = 2.2
CAMERA_AZIMUTH = -45.0
CAMERA_ELEVATION = -30.0

_gl_checked: dict[str, str | None] = {}


def gl_backend() -> str:
    """The OpenGL backend mujoco chose when it was imported: ``"glfw"``, ``"egl"``, ``"osmesa"`` (or ``"none"``)."""
    context = getattr(mujoco, "GLContext", None)
    module = getattr(context, "__module__", "") or ""
    return module.rsplit(".", 1)[-1] if module.startswith("mujoco.") else "none"


def gl_unavailable_reason() -> str | None:
    """``None`` if an offscreen :class:`mujoco.Renderer` can be made in this process, else why not (cached)."""
    headless = sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY")
    if "reason" not in _gl_checked and gl_backend() == "glfw" and headless:
        _gl_checked["reason"] = (
            "mujoco's GLFW backend (MUJOCO_GL unset or glfw when mujoco was imported) needs a display and there is none; "
            "set MUJOCO_GL=egl or osmesa before mujoco is imported "
            "(e.g. MUJOCO_GL=egl python -m pytest) and install libegl1 libegl-mesa0 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa)"
        )
    if "reason" not in _gl_checked:
        try:
            renderer = mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>"), 8, 8)
            renderer.close()
            _gl_checked["reason"] = None
        except Exception as error:  # any failure means no rendering here
            _gl_checked["reason"] = (
                f"no OpenGL context for offscreen rendering (backend {gl_backend()!r}: {type(error).__name__}: {error}); "
                "set MUJOCO_GL=egl or osmesa before mujoco is imported and install libegl1 libegl-mesa0 libgl1-mesa-dri "
                "(EGL) or libosmesa6 (OSMesa)"
            )
    return _gl_checked["reason"]


def default_camera(env) -> mujoco.MjvCamera:
    """A fixed free camera looking at the arm of ``env`` (a :class:`~envs.base.JacoBatchedEnv`), relative to its base."""
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = np.asarray(env.base_position) + np.asarray(CAMERA_LOOKAT_OFFSET)
    camera.distance = CAMERA_DISTANCE
    camera.azimuth = CAMERA_AZIMUTH
    camera.elevation = CAMERA_ELEVATION
    return camera


def scene_option() -> mujoco.MjvOption:
    """Visualisation options with every geom group shown (the robot's geoms are in group 3)."""
    option = mujoco.MjvOption()
    option.geomgroup[:] = 1
    return option


class EnvRenderer:
    """Offscreen renderer of the envs of one batched env (they share one ``MjModel``).

    Args:
        env: a :class:`~envs.base.JacoBatchedEnv` (``env.model``, ``env.datas``).
        height, width: frame size in pixels; the model's offscreen buffer is enlarged if needed.
        camera: a ``mujoco.MjvCamera``, a camera name or id of the model, or ``None`` for :func:`default_camera`.

    Raises:
        RuntimeError: no OpenGL context can be made in this process (the message says why, see :func:`gl_unavailable_reason`).
    """

    def __init__(self, env, height: int = 360, width: int = 480, camera: mujoco.MjvCamera | str | int | None = None) -> None:
        reason = gl_unavailable_reason()
        if reason is not None:
            raise RuntimeError(reason)
        self.env = env
        visual = env.model.vis.global_
        visual.offwidth, visual.offheight = max(int(visual.offwidth), width), max(int(visual.offheight), height)
        self.camera = default_camera(env) if camera is None else camera
        self.option = scene_option()
        self._renderer: mujoco.Renderer | None = mujoco.Renderer(env.model, height, width)

    def render(self, index: int = 0) -> np.ndarray:
        """``[height, width, 3]`` uint8 RGB frame of env ``index`` in its current state (a fresh array)."""
        if self._renderer is None:
            raise RuntimeError("the renderer is closed")
        self._renderer.update_scene(self.env.datas[index], self.camera, scene_option=self.option)
        return self._renderer.render()

    def close(self) -> None:
        """Free the OpenGL context (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> EnvRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def render_frame(
    env, index: int = 0, height: int = 360, width: int = 480, camera: mujoco.MjvCamera | str | int | None = None
) -> np.ndarray:
    """One frame of env ``index`` (makes and frees a GL context: use :class:`EnvRenderer` for rollouts)."""
    with EnvRenderer(env, height, width, camera) as renderer:
        return renderer.render(index)


def write_rollout(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float = 25.0) -> Path:
    """Write ``frames`` (``[H, W, 3]`` uint8 each) to ``path``: a looping GIF (``.gif``) or a video (``.mp4`` …).

    GIFs are written with ``imageio`` if it is installed, else with Pillow (GIF frame times are whole
    centiseconds, so ``fps`` is rounded to them; both merge identical consecutive frames into one longer
    frame).  Videos need ``imageio`` with a video plugin (``pip install imageio imageio-ffmpeg``, the
    ``render`` extra).  Returns the path.
    """
    path = Path(path)
    if len(frames) == 0:
        raise ValueError("no frames to write")
    arrays = [np.ascontiguousarray(frame, dtype=np.uint8) for frame in frames]
    if any(a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape != arrays[0].shape for a in arrays):
        raise ValueError("frames must all be [H, W, 3] (or RGBA [H, W, 4]) arrays of one size")
    duration_ms = 1000.0 / fps
    try:
        import imageio.v3 as iio
    except ImportError:
        iio = None
    if path.suffix.lower() == ".gif":
        if iio is not None:
            iio.imwrite(path, np.stack(arrays), extension=".gif", duration=duration_ms, loop=0)
            return path
        from PIL import Image

        images = [Image.fromarray(a) for a in arrays]
        images[0].save(path, save_all=True, append_images=images[1:], duration=duration_ms, loop=0)
        return path
    if iio is None:
        raise RuntimeError(f"writing {path.suffix or 'video'} files needs imageio and a video plugin: pip install imageio imageio-ffmpeg")
    iio.imwrite(path, np.stack(arrays), fps=fps)
    return path
