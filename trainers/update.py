"""The PPO update of one batch: ``ppo_epochs`` epochs of shuffled mini-batch steps of ``ClipPPOLoss`` + Adam.

Two implementations of the same algorithm (``loss.compile_update``):

* :class:`PlainUpdate` — the reference: each mini-batch is a ``TensorDict`` index of the flattened batch, the
  loss runs eagerly, Adam runs its multi-tensor (``foreach``) step.
* :class:`CompiledUpdate` — the same sequence of mini-batches (the same ``torch.randperm`` per epoch, the same
  learning-rate decay per step), but: the batch's columns are permuted once per epoch and each mini-batch is a
  slice of plain tensors (no ``TensorDict`` index per step); the loss forward runs as one ``torch.compile`` graph
  whose backward is AOT-compiled too (the ``TensorDict`` the loss reads is built inside the graph, so dynamo guards
  a handful of tensors, not a nested container, and after the first call skips guard evaluation); Adam is the
  fused single-kernel step.  Profiled on the default traj batch (4096 frames, 640 steps, one CPU thread):
  2.7 ms per step plain (Adam 0.6 ms of it), 1.1 ms compiled (``BENCHMARKS.md``).

Both return the mean losses of the batch with one host synchronisation at the end, and both drive the same
state (the trainer's ``updates`` counter, the optimiser's moments), so a run may switch between them on resume:
they differ by float rounding only (``tests/test_update.py`` checks the parameters after an epoch).

The compiled path is used for the MLP actor, with or without an entropy bonus: with one the loss draws a Monte-Carlo
sample (``TanhNormal`` has no closed-form entropy), which the compiled graph draws from torch's global generator as
the plain update does (Inductor's ``fallback_random``).  The structured actor
(``rmp_vices_metric_grad``) keeps the plain update too: it runs an RMP tree inside the policy, whose compiled
double pass would take minutes to compile, and its update time is the tree's, not the framework's.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.objectives import ClipPPOLoss

NestedKey = str | tuple[str, ...]

#: The loss outputs averaged over a batch's mini-batch steps (those the loss produces).
LOGGED_LOSSES = ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction", "kl_approx")


@dataclass(frozen=True)
class UpdateSettings:
    """The config values an update reads (read once: OmegaConf access costs ~10 µs, 640 steps per batch)."""

    epochs: int
    mini_batch_size: int
    lr: float
    clip_epsilon: float
    anneal_lr: bool
    anneal_clip: bool
    max_grad_norm: float | None
    total_updates: int


class PlainUpdate:
    """The reference update (module docstring).

    Args:
        loss: the ``ClipPPOLoss`` (actor and critic inside).
        optim: Adam over the trainable parameters of both.
        advantage: ``data [N, T] -> data`` writing ``"advantage"`` / ``"value_target"`` with the current critic (GAE).
        settings: the PPO numbers.
    """

    def __init__(self, loss: ClipPPOLoss, optim: torch.optim.Optimizer, advantage: Callable, settings: UpdateSettings) -> None:
        self.loss, self.optim, self.advantage, self.settings = loss, optim, advantage, settings
        self.params = [p for group in optim.param_groups for p in group["params"]]

    # shared by both implementations ---------------------------------------------------------------
    def _anneal(self, updates: int) -> None:
        s = self.settings
        alpha = 1.0 - updates / s.total_updates
        if s.anneal_lr:  # recipe: linear decay to 0 over all updates of the run
            for group in self.optim.param_groups:
                group["lr"] = s.lr * alpha
        if s.anneal_clip:
            self.loss.clip_epsilon.copy_(s.clip_epsilon * alpha)

    def _step(self) -> None:
        if self.settings.max_grad_norm is not None:
            # the optimised parameters (the structured actor's frozen tree constants have no gradient)
            torch.nn.utils.clip_grad_norm_(self.params, self.settings.max_grad_norm, foreach=True)
        self.optim.step()

    def _flat_advantage(self, data: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            return self.advantage(data).reshape(-1)

    # ---------------------------------------------------------------------------------------------
    def __call__(self, data: TensorDictBase, updates: int) -> tuple[dict[str, float], int]:
        """Update on ``data [N, T]`` starting at optimiser step ``updates``; ``(mean losses, updates after)``."""
        sums: dict[str, Tensor] = {}
        count = 0
        for _ in range(self.settings.epochs):
            flat = self._flat_advantage(data)
            # shuffled mini-batches without replacement, a fresh permutation per epoch: what the recipe's
            # TensorDictReplayBuffer + SamplerWithoutReplacement yields, without the buffer's hidden state
            for index in torch.randperm(flat.numel()).split(self.settings.mini_batch_size):
                self._anneal(updates)
                losses = self.loss(flat[index])
                total = losses["loss_objective"] + losses["loss_critic"]
                if "loss_entropy" in losses.keys():
                    total = total + losses["loss_entropy"]
                self.optim.zero_grad(set_to_none=True)
                total.backward()
                self._step()
                updates += 1
                count += 1
                for key in LOGGED_LOSSES:
                    if key in losses.keys():  # summed as tensors: no host sync per update
                        value = losses[key].detach().float().mean()
                        sums[key] = sums[key] + value if key in sums else value
        return _means(sums, count, self.optim), updates


class CompiledUpdate(PlainUpdate):
    """The same update with the loss's forward + backward compiled and plain-tensor mini-batches (module docstring).

    ``keys`` are the batch entries the loss reads (after GAE: the PPO keys plus ``"advantage"``,
    ``"value_target"``); the compiled function takes them as a flat tuple of ``[mini_batch_size, ...]`` tensors.
    A compilation failure falls back to the eager loss with a warning (the update stays correct, only slower).
    """

    def __init__(self, loss: ClipPPOLoss, optim: torch.optim.Optimizer, advantage: Callable, settings: UpdateSettings) -> None:
        super().__init__(loss, optim, advantage, settings)
        self._keys: tuple[NestedKey, ...] | None = None
        self._outputs: tuple[str, ...] | None = None
        self._compiled: Callable | None = None
        self._eager = False
        self._warm = False

    def _losses(self, *columns: Tensor) -> tuple[Tensor, Tensor]:
        """The total loss of one mini-batch (to differentiate) and the logged losses stacked ``[len(outputs)]``.

        (The backward is called outside: inside, it would split the compiled function in two graphs, each with
        its own call overhead; called on the compiled forward's output it runs the compiled backward graph.)"""
        assert self._keys is not None and self._outputs is not None
        minibatch = TensorDict(dict(zip(self._keys, columns)), batch_size=columns[0].shape[:1])
        losses = self.loss(minibatch)
        total = losses["loss_objective"] + losses["loss_critic"]
        if "loss_entropy" in self._outputs:
            total = total + losses["loss_entropy"]
        return total, torch.stack([losses[key].detach().float().mean() for key in self._outputs])

    def _prepare(self, flat: TensorDictBase) -> None:
        self._keys = tuple(flat.keys(include_nested=True, leaves_only=True))
        # which outputs this loss writes (entropy only with a bonus, ...); the probe must not move the RNG
        with torch.no_grad(), torch.random.fork_rng(devices=[]):
            probe = self.loss(flat[: self.settings.mini_batch_size])
        self._outputs = tuple(key for key in LOGGED_LOSSES if key in probe.keys())
        # one graph per loss: a fixed mini-batch shape, so no dynamic-shape tracing
        # fallback_random: every random draw in the graph (the entropy bonus's Monte-Carlo sample: a TanhNormal has no
        # closed-form entropy) stays on torch's global generator, as the plain update's, where Inductor would replace
        # some random ops with its own Philox stream
        self._compiled = torch.compile(self._losses, dynamic=False, options={"fallback_random": True})

    def _run(self, columns: Sequence[Tensor]) -> Tensor:
        """Forward and backward of one mini-batch; the logged losses."""
        total, values = self._forward(columns)
        total.backward()
        return values

    def _forward(self, columns: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
        if not self._eager:
            try:
                if not self._warm:  # the first call compiles, with every guard
                    values = self._compiled(*columns)
                    self._warm = True
                    return values
                # Later calls skip dynamo's guard evaluation (~0.2 ms of a ~1.3 ms step): the graph's inputs are
                # the same-shaped, same-dtype slices every time and no global state it depends on changes; should
                # anything require a recompilation, dynamo raises instead, and the eager loss takes over below.
                with torch.compiler.set_stance("default", skip_guard_eval_unsafe=True):
                    return self._compiled(*columns)
            except Exception as err:  # noqa: BLE001 -- any compiler failure: the eager loss computes the same values
                warnings.warn(f"compiled PPO update failed ({type(err).__name__}: {err}); using the eager loss", stacklevel=2)
                self._eager = True
        return self._losses(*columns)

    def __call__(self, data: TensorDictBase, updates: int) -> tuple[dict[str, float], int]:
        s = self.settings
        total: Tensor | None = None
        count = 0
        for _ in range(s.epochs):
            flat = self._flat_advantage(data)
            if self._compiled is None:
                self._prepare(flat)
            perm = torch.randperm(flat.numel())  # the plain update's permutation, from the same RNG draw
            columns = [flat.get(key)[perm] for key in self._keys]
            for start in range(0, flat.numel(), s.mini_batch_size):
                self._anneal(updates)
                self.optim.zero_grad(set_to_none=True)
                values = self._run([c[start : start + s.mini_batch_size] for c in columns])
                self._step()
                total = values if total is None else total + values
                updates += 1
                count += 1
        sums = dict(zip(self._outputs, total)) if total is not None else {}
        return _means(sums, count, self.optim), updates


def _means(sums: dict[str, Tensor], count: int, optim: torch.optim.Optimizer) -> dict[str, float]:
    out = {key: float(value) / count for key, value in sums.items()}
    out["lr"] = optim.param_groups[0]["lr"]
    return out


def make_optimizer(params: Sequence[torch.nn.Parameter], lr: float, eps: float, weight_decay: float, fused: bool) -> torch.optim.Adam:
    """Adam as the recipe sets it; ``fused``: the single-kernel step (CPU and CUDA), else the multi-tensor one.

    (The CPU default is a loop over the ~12 parameter tensors; either choice is the same maths.)
    """
    if fused:
        return torch.optim.Adam(params, lr=lr, eps=eps, weight_decay=weight_decay, fused=True)
    return torch.optim.Adam(params, lr=lr, eps=eps, weight_decay=weight_decay, foreach=True)
