"""The compiled PPO update (trainers/update.py) against the plain one: same batch, same seed, same parameters."""

from __future__ import annotations

import pytest
import torch

from trainers.config import compose_config
from trainers.environment import make_env
from trainers.ppo import PPOTrainer
from trainers.update import CompiledUpdate, PlainUpdate

BASE = [
    "env.compile_tree=false",
    "env.num_envs=4",
    "env.episode_steps=16",
    "env.ticks=2",
    "collector.frames_per_batch=64",
    "collector.batches=4",
    "collector.workers=0",
    "loss.mini_batch_size=16",
    "loss.ppo_epochs=2",
    "logger.progress=false",
    "run_dir=unused",
]


@pytest.fixture(scope="module")
def batch():
    """A batch ``[4, 16]`` of the initial VICES actor on the trajectory task (real env, real policy)."""
    trainer = PPOTrainer(compose_config("train", [*BASE, "controller=vices", "loss.compile_update=false"]))
    env = make_env(trainer.cfg, num_envs=4, seed=7)
    torch.manual_seed(3)
    with torch.no_grad():
        data = env.rollout(16, trainer.actor, break_when_any_done=False)
    env.close()
    return data


def _updated(batch, compiled: bool, extra: tuple[str, ...] = ()) -> tuple[PPOTrainer, dict[str, float]]:
    trainer = PPOTrainer(compose_config("train", [*BASE, "controller=vices", f"loss.compile_update={str(compiled).lower()}", *extra]))
    assert isinstance(trainer.updater, CompiledUpdate if compiled else PlainUpdate)
    torch.manual_seed(11)  # the mini-batch permutations
    losses = trainer.update(batch.clone())
    return trainer, losses


@pytest.mark.parametrize("extra", [(), ("optim.max_grad_norm=0.5", "loss.anneal_clip_epsilon=true"), ("loss.entropy_coef=0.01",)])
def test_compiled_update_gives_the_plain_updates_parameters(batch, extra, one_thread):
    plain, plain_losses = _updated(batch, compiled=False, extra=extra)
    fast, fast_losses = _updated(batch, compiled=True, extra=extra)
    assert not fast.updater._eager  # compiled, not the eager fallback
    init = PPOTrainer(compose_config("train", [*BASE, "controller=vices"]))
    assert plain.state.updates == fast.state.updates == 2 * 64 // 16
    for (name, p), q, p0 in zip(plain.loss.named_parameters(), fast.loss.parameters(), init.loss.parameters()):
        moved = (p - p0).abs().max()
        assert moved > 1e-4, name  # the update moved it, by far more than the tolerance below
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-6, msg=name)
    for name, state in plain.optim.state_dict()["state"].items():
        for key in ("exp_avg", "exp_avg_sq"):
            scale = float(state[key].abs().max())
            torch.testing.assert_close(fast.optim.state_dict()["state"][name][key], state[key], rtol=1e-3, atol=1e-4 * scale)
    assert plain_losses.keys() == fast_losses.keys()
    for key in plain_losses:
        assert fast_losses[key] == pytest.approx(plain_losses[key], rel=1e-4, abs=1e-6), key


def test_a_different_permutation_gives_different_parameters(batch, one_thread):
    """The comparison above can fail: the same update on other mini-batches ends elsewhere."""
    plain, _ = _updated(batch, compiled=False)
    other = PPOTrainer(compose_config("train", [*BASE, "controller=vices", "loss.compile_update=true"]))
    torch.manual_seed(12)
    other.update(batch.clone())
    diffs = [(p - q).abs().max() for p, q in zip(plain.loss.parameters(), other.loss.parameters())]
    assert max(diffs) > 1e-5
