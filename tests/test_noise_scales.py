"""``scripts/noise_scales.py``: the exploration noise it reads from a checkpoint is the one the trained actor samples
with (the oracle: the actor's own TanhNormal), with and without a floor under it that binds."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from trainers.config import compose_config
from trainers.ppo import PPOTrainer

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from noise_scales import VICES_DIMENSIONS, noise_scales  # noqa: E402

TINY = [
    "env.compile_tree=false",
    "env.num_envs=2",
    "env.episode_steps=4",
    "env.ticks=2",
    "collector.frames_per_batch=8",
    "collector.batches=1",
    "collector.workers=0",
    "loss.mini_batch_size=4",
    "loss.ppo_epochs=2",
    "loss.compile_update=false",
    "logger.progress=false",
]


def _actor_scale(trainer: PPOTrainer) -> torch.Tensor:
    obs_size = trainer.critic.module[0].in_features  # the critic's first layer reads the observation
    td = TensorDict({"observation": torch.zeros(1, obs_size)}, [1])
    return trainer.actor.get_dist(td).scale[0].double()


@pytest.mark.parametrize("floor", [None, 1.5])
def test_the_scales_are_the_ones_the_actor_samples_with(tmp_path, floor) -> None:
    extra = [] if floor is None else [f"model.scale_lb={floor}"]  # 1.5: above every initial scale (1), so it binds
    trainer = PPOTrainer(compose_config("train", [*TINY, *extra, f"run_dir={tmp_path}"]))
    trainer.train()
    out = noise_scales(tmp_path)
    assert out["batch"] == 1 and tuple(out["scales"]) == VICES_DIMENSIONS
    read = torch.tensor(list(out["scales"].values()), dtype=torch.float64)
    torch.testing.assert_close(read, _actor_scale(trainer), rtol=0, atol=5e-5)  # the script rounds to 4 decimals
    if floor is None:
        assert out["at_floor"] == [] and (read != 1.0).any()  # four Adam steps moved the scales off their initial 1
    else:
        assert out["at_floor"] == list(VICES_DIMENSIONS) and (read == floor).all()
