"""Test-session setup.

MuJoCo chooses its OpenGL backend when it is first imported, so headless rendering tests need
``MUJOCO_GL`` set before any test module imports mujoco: EGL (Mesa's software renderer works
without a GPU). A user-set value wins; tests that cannot get a GL context skip with the reason.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RL_WARNINGS", "0")
