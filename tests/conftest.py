"""Test-session setup.

MuJoCo chooses its OpenGL backend when it is first imported, so headless rendering tests need
``MUJOCO_GL`` set before any test module imports mujoco: EGL (Mesa's software renderer works
without a GPU). A user-set value wins; tests that cannot get a GL context skip with the reason.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RL_WARNINGS", "0")

import pytest  # noqa: E402
import torch  # noqa: E402

# Under pytest-xdist (pyproject.toml: one worker per core) each worker keeps to its share of the cores: torch's
# default of one thread per core in every worker would oversubscribe them, and small ops stall when a thread waits.
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
if _WORKERS > 1:
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // _WORKERS))


@pytest.fixture
def one_thread():
    """One torch thread for the test (the trainer's setting; small ops stall with 2 threads on a shared machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class Killed(Exception):
    """Raised from a training's batch callback to stop it as a kill would (no checkpoint written on the way out)."""


def train_killed_after(trainer, batch: int) -> None:
    """Train ``trainer`` (a ``PPOTrainer``) and kill it once batch ``batch`` is done."""

    def kill(done: int, metrics: dict) -> None:
        if done == batch:
            raise Killed

    with pytest.raises(Killed):
        trainer.train(on_batch=kill)


def assert_same_training_state(straight, resumed) -> None:
    """Two ``PPOTrainer`` s hold bit-identical actor, critic and optimiser state (exact-resume checks)."""
    for module in ("actor", "critic"):
        sa, sb = getattr(straight, module).state_dict(), getattr(resumed, module).state_dict()
        assert sa.keys() == sb.keys()
        assert all(torch.equal(sa[k], sb[k]) for k in sa), module
    for name, x in straight.optim.state_dict()["state"].items():
        for key, value in x.items():
            assert torch.equal(value, resumed.optim.state_dict()["state"][name][key]), (name, key)
