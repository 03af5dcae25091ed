"""Collection in worker processes (trainers/collectors.py): TorchRL ``MultiSyncCollector`` and ``RayCollector``.

On the tiny budget of tests/test_trainer.py with 4 envs split over 2 workers: the same seed and K give the same
run, on either backend; a run killed mid-segment resumes exactly; every batch is collected with the weights of the
latest update (on-policy); the workers' envs and exploration noise are seeded apart; the merged normalisation
statistics are those of one normaliser that saw every worker's data; a Ray-trained checkpoint evaluates.
"""

from __future__ import annotations

import contextlib
import io

import pytest
import torch
from conftest import assert_same_training_state, train_killed_after
from omegaconf import OmegaConf
from tensordict import TensorDict

from trainers.cli import main
from trainers.collectors import merge_norm_states, resolve_workers, worker_seed
from trainers.config import ConfigError, compose_config
from trainers.environment import FiniteVecNorm
from trainers.ppo import PPOTrainer

ray = pytest.importorskip("ray")  # the extra .[distributed]; CI installs it

TINY_WORKERS = [
    "env.compile_tree=false",
    "env.num_envs=4",
    "env.episode_steps=8",  # a checkpoint segment (2 batches of 4 steps per env) is one episode
    "env.ticks=2",
    "collector.frames_per_batch=16",
    "collector.batches=4",
    "collector.workers=2",
    "loss.mini_batch_size=8",
    "loss.ppo_epochs=2",
    "loss.compile_update=false",  # the compiled update has tests of its own (tests/test_update.py)
    "checkpoint.every=2",
    "logger.progress=false",
]


class RecordingTrainer(PPOTrainer):
    """A trainer that checks, before each update, that the batch's log-probabilities are the learner's own."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.batches_seen: list[TensorDict] = []
        self.log_prob_errors: list[float] = []

    def update(self, data):
        with torch.no_grad():
            dist = self.actor.get_dist(data.select("observation").clone())
            log_prob = dist.log_prob(data["action"])
        self.log_prob_errors.append(float((log_prob - data["action_log_prob"]).abs().max()))
        self.batches_seen.append(data.select("observation", "action", ("next", "reward")).clone())
        return super().update(data)


def _trainer(root, name: str, *extra: str) -> RecordingTrainer:
    return RecordingTrainer(compose_config("train", [*TINY_WORKERS, f"run_dir={root / name}", *extra]))


@pytest.fixture(scope="module")
def worker_runs(tmp_path_factory):
    """A: 4 batches straight (local workers); B: killed after batch 3 (``killed``: the trainer up to the kill), resumed;
    R: on a local Ray instance."""
    root = tmp_path_factory.mktemp("worker_runs")
    runs = {"root": root}
    runs["a"] = _trainer(root, "a")
    runs["a"].train()

    runs["killed"] = _trainer(root, "b")
    train_killed_after(runs["killed"], 3)
    runs["b"] = _trainer(root, "b")
    runs["b"].train()
    runs["ray"] = _trainer(root, "ray", "collector.backend=ray")
    runs["ray"].train()
    yield runs
    if ray.is_initialized():
        ray.shutdown()


def _same_batches(x: RecordingTrainer, y: RecordingTrainer, start: int = 0) -> None:
    assert len(x.batches_seen) - start == len(y.batches_seen)
    for bx, by in zip(x.batches_seen[start:], y.batches_seen):
        assert (bx == by).all()


def test_same_seed_and_workers_give_the_same_run(worker_runs):
    """Run B up to its kill (a second run of A's seed) collected A's first 3 batches, bit for bit."""
    a, killed = worker_runs["a"], worker_runs["killed"]
    assert a.workers == 2 and a.state.batch == 4
    assert len(killed.batches_seen) == 3
    for bx, by in zip(a.batches_seen, killed.batches_seen):
        assert (bx == by).all()


def test_ray_backend_runs_the_same_workers(worker_runs):
    """The seed contract does not depend on the engine: the Ray run collects the very batches of the local one."""
    a, r = worker_runs["a"], worker_runs["ray"]
    assert r.cfg.collector.backend == "ray"
    _same_batches(a, r)
    assert_same_training_state(a, r)


def test_worker_run_resumes_exactly(worker_runs):
    a, b = worker_runs["a"], worker_runs["b"]
    assert b.state.batch == 4 and len(b.state.history) == 2  # resumed from the batch-2 checkpoint
    _same_batches(a, b, start=2)
    assert_same_training_state(a, b)
    for sa, sb in zip(a.obs_norm_workers, b.obs_norm_workers):
        assert torch.equal(sa["_extra_state"]["loc.-|-.observation"], sb["_extra_state"]["loc.-|-.observation"])


def test_batches_are_collected_with_the_latest_weights(worker_runs):
    """PPO stays on-policy: the log-probability each worker stored is the learner's for the same action, batch after
    batch (a worker left with old weights would differ from the second batch on)."""
    for name in ("a", "ray"):
        errors = worker_runs[name].log_prob_errors
        assert len(errors) == 4
        assert max(errors) < 1e-4, (name, errors)
    # the weights do change between batches, so a stale copy would be caught
    first, last = worker_runs["a"].batches_seen[0], worker_runs["a"].batches_seen[-1]
    actor = worker_runs["a"].actor
    with torch.no_grad():
        fresh = PPOTrainer(compose_config("train", [*TINY_WORKERS, "run_dir=unused"])).actor
        loc_now = actor(last.select("observation").clone())["loc"]
        loc_init = fresh(last.select("observation").clone())["loc"]
    assert (loc_now - loc_init).abs().max() > 1e-3
    assert first.batch_size == torch.Size([4, 4])  # [N, T]: 4 envs, 16 frames per batch


def test_workers_are_seeded_apart(worker_runs):
    batch = worker_runs["a"].batches_seen[0]
    obs = batch["observation"][:, 0]  # the first agent step of each env: envs 0-1 on worker 0, 2-3 on worker 1
    assert not torch.allclose(obs[:2], obs[2:])
    seeds = {worker_seed(0, segment, worker) for segment in range(3) for worker in range(4)}
    assert len(seeds) == 12


def test_checkpoint_holds_per_worker_and_merged_statistics(worker_runs):
    a = worker_runs["a"]
    state = torch.load(worker_runs["root"] / "a" / "checkpoints" / "last.pt", weights_only=False)
    assert len(state["obs_norm_workers"]) == 2
    assert state["cfg"]["collector"]["workers"] == 2
    merged = state["obs_norm"]["_extra_state"]
    counts = [s["_extra_state"]["count.-|-.observation"] for s in state["obs_norm_workers"]]
    assert torch.equal(merged["count.-|-.observation"], counts[0] + counts[1])
    assert a.obs_norm_state is not None


def test_ray_checkpoint_evaluates(worker_runs, tmp_path):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(
            [
                "evaluate",
                f"checkpoint={worker_runs['root'] / 'ray'}",
                "episodes=2",
                "num_envs=2",
                "episode_steps=8",
                f"out_dir={tmp_path}",
            ]
        )
    assert code == 0
    label = "| RMP-VICES [episode: 8 steps, training: "  # the tiny run's small PPO batches follow its episode length
    rows = [line for line in out.getvalue().splitlines() if line.startswith(label) and "| traj" in line]
    assert len(rows) == 1
    cells = [cell.strip() for cell in rows[0].strip("|").split("|")]
    assert cells[-1] == "2" and cells[-2] == "1"  # 2 episodes of the one run


# ---- pieces -------------------------------------------------------------------------------------------
def _norm(decay: float) -> FiniteVecNorm:
    return FiniteVecNorm(in_keys=["observation"], decay=decay, eps=0.01, reduce_batch_dims=True)


@pytest.mark.parametrize("decay", [1.0, 0.99])
def test_merged_statistics_are_those_of_one_normaliser_over_all_data(decay):
    """Two workers' normalisers fed their own streams, merged, against one normaliser fed both halves at once."""
    from tensordict import TensorDict as TD

    gen = torch.Generator().manual_seed(0)
    workers, pooled = [_norm(decay), _norm(decay)], _norm(decay)
    for _ in range(40):
        data = 2.0 + 3.0 * torch.randn(4, 3, generator=gen)
        for w, part in enumerate((data[:2], data[2:])):
            td = TD({"observation": part}, batch_size=[2])
            workers[w]._step(td, td.clone())
        td = TD({"observation": data}, batch_size=[4])
        pooled._step(td, td.clone())
    merged = merge_norm_states([w.state_dict() for w in workers], decay)["_extra_state"]
    want = pooled.state_dict()["_extra_state"]
    assert torch.equal(merged["count.-|-.observation"], want["count.-|-.observation"])
    # the pooled EMA weighs each step once with 4 samples; the workers' twice with 2: equal for decay 1, close below
    tol = 1e-6 if decay == 1.0 else 2e-2
    for key in ("loc.-|-.observation", "var.-|-.observation"):
        torch.testing.assert_close(merged[key], want[key], rtol=tol, atol=tol)
    single = workers[0].state_dict()
    alone = merge_norm_states([single], decay)["_extra_state"]
    assert torch.equal(alone["loc.-|-.observation"], single["_extra_state"]["loc.-|-.observation"])


@pytest.mark.parametrize(
    ("num_envs", "cores", "want"),
    [(64, 2, 2), (64, 1, 0), (64, 32, 4), (64, 3, 2), (2, 2, 0), (128, 16, 8)],
)
def test_auto_workers(num_envs, cores, want):
    cfg = OmegaConf.create({"collector": {"workers": "auto"}, "env": {"num_envs": num_envs}})
    assert resolve_workers(cfg, cores=cores) == want


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        (["collector.workers=-1"], "collector.workers"),
        (["collector.workers=1.5"], "collector.workers"),
        (["collector.backend=spark"], "collector.backend"),
        (["collector.backend=ray", "collector.workers=0"], "collector.backend"),
        (["collector.workers=3"], "env.num_envs"),
        (["device=tpu9"], "device"),
    ],
)
def test_bad_collector_configs_name_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        PPOTrainer(compose_config("train", [*TINY_WORKERS, *overrides, "run_dir=unused"]))


def test_auto_workers_resume_with_the_checkpoints_count(worker_runs, tmp_path):
    """A run trained with 2 workers resumes with 2 under workers=auto, whatever this machine's auto would be."""
    trainer = PPOTrainer(compose_config("train", [*TINY_WORKERS, "collector.workers=auto", f"run_dir={worker_runs['root'] / 'a'}"]))
    assert trainer.maybe_resume()
    assert trainer.workers == 2


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_learner_on_cuda_trains_with_cpu_workers(tmp_path):
    trainer = PPOTrainer(compose_config("train", [*TINY_WORKERS, "device=cuda", "collector.batches=2", f"run_dir={tmp_path}"]))
    trainer.train()
    assert next(trainer.actor.parameters()).is_cuda and trainer.state.batch == 2
    state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False, map_location="cpu")
    assert all(torch.isfinite(v).all() for v in state["actor"].values() if v.is_floating_point())
