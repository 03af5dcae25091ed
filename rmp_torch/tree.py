"""The RMP tree: pushforward → leaves → pullback → resolve, batched (docs/maths.md §1).

Build a tree by adding maps under the root (or under other nodes) and leaves on nodes::

    tree = RMPTree(dof=7)
    fk = tree.add_map("fk", ForwardKinematics(robot))
    ee = fk.add_map("ee_position", LinkPoints([6], [[0, 0, -0.16]]))
    ee.add_leaf("ee_attractor", ImpedanceAttractor())
    result = tree(q, qd, context)          # result.qdd [*B, 7]

Evaluation runs in four phases (each timed when ``timings`` is passed):

1. pushforward — every map, parents before children, Jacobians composed to the root;
2. leaves — every leaf on its node's state;
3. pullback — ``f = Σ Jᵀ (f_leaf − M J̇q̇)``, ``M = Σ Jᵀ M_leaf J`` with ``f_leaf = M a`` unless
   the leaf returns its own natural-form force (GDS curvature); masked entries contribute
   exactly zero (their metric and force are replaced by zeros, not multiplied);
4. resolve — regularised ``q̈ = M⁺ f`` with an acceleration cap (:mod:`rmp_torch.resolve`).

Speed: at a few hundred samples one evaluation is ~2 000 small ATen ops, bound by per-op dispatch,
not FLOPs.  :meth:`RMPTree.compile_core` runs phases 1–3 through ``torch.compile`` (input checks
stay eager, outside the graph); ``keep=True`` and ``timings`` always use the eager path.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from rmp_torch.checks import check_domain, check_tensor, require_key
from rmp_torch.leaves import Leaf, LeafOutput
from rmp_torch.maps import TaskMap
from rmp_torch.resolve import resolve
from rmp_torch.state import TaskState
from rmp_torch.tree_checks import CheckedContext, ContextKeyError, check_leaf_output, check_map_output, describe, dtype_error


class Node(nn.Module):
    """A task space of the tree: the map from its parent and the leaves that live on it."""

    def __init__(self, name: str, task_map: TaskMap | None, tree: RMPTree | None) -> None:
        super().__init__()
        self.name = name
        self.task_map = task_map
        self.children_nodes = nn.ModuleList()
        self.leaves = nn.ModuleDict()
        # a plain attribute (not a submodule) so the tree is not registered twice
        object.__setattr__(self, "_tree", tree)

    def add_map(self, name: str, task_map: TaskMap) -> Node:
        """Add a child space reached through ``task_map``; returns its node."""
        self._tree._claim(name)
        node = Node(name, task_map, self._tree)
        self.children_nodes.append(node)
        return node

    def add_leaf(self, name: str, leaf: Leaf) -> Leaf:
        """Attach a leaf policy to this space; ``name`` keys its terms in :class:`RMPResult`."""
        self._tree._claim(name)
        self.leaves[name] = leaf
        return leaf


@dataclass
class RMPResult:
    """What one tree evaluation computed (batch dims ``[*B]`` as given).

    Attributes:
        qdd: ``[*B, n]`` resolved joint acceleration, rad/s².
        force: ``[*B, n]`` root natural-form force ``f``.
        metric: ``[*B, n, n]`` root metric ``M``.
        states: per node name, its :class:`TaskState` (flattened batch ``[B]``), if kept.
        leaf_outputs: per leaf name, its :class:`LeafOutput` (flattened batch), if kept.
        leaf_terms: per leaf name, its pulled-back ``(f_i [*B, n], M_i [*B, n, n])``, if kept.
    """

    qdd: Tensor
    force: Tensor
    metric: Tensor
    states: dict[str, object] = field(default_factory=dict)
    leaf_outputs: dict[str, LeafOutput] = field(default_factory=dict)
    leaf_terms: dict[str, tuple[Tensor, Tensor]] = field(default_factory=dict)


class _Blocks:
    """Per-entry force ``f [B, K, m]`` and metric blocks (diagonal ``[B, K, m]`` and/or full
    ``[B, K, m, m]``) accumulated on one task space before it is pulled back to its parent."""

    def __init__(self) -> None:
        self.force: Tensor | None = None
        self.diag: Tensor | None = None
        self.full: Tensor | None = None

    def add(self, force: Tensor, metric: Tensor, diagonal: bool) -> None:
        self.force = force if self.force is None else self.force + force
        if diagonal:
            self.diag = metric if self.diag is None else self.diag + metric
        else:
            self.full = metric if self.full is None else self.full + metric

    def apply(self, v: Tensor) -> Tensor:
        """``M v`` for ``v [B, K, m]``."""
        out = torch.zeros_like(v)
        if self.diag is not None:
            out = out + self.diag * v
        if self.full is not None:
            out = out + (self.full @ v[..., None])[..., 0]
        return out


def leaf_blocks(state: TaskState, out: LeafOutput) -> tuple[Tensor, Tensor]:
    """A leaf's natural-form force ``f = M a`` (or its own ``f``) and metric, masked entries zeroed."""
    metric = out.metric
    if out.force is not None:
        force = out.force
    elif out.diagonal:
        force = metric * out.accel
    else:
        force = (metric @ out.accel[..., None])[..., 0]
    if state.mask is not None:
        keep = state.mask[..., None]
        # torch.where, not a product: a masked entry contributes exactly zero even if its
        # (unused) values are huge
        force = torch.where(keep, force, torch.zeros_like(force))
        metric = torch.where(keep if out.diagonal else keep[..., None], metric, torch.zeros_like(metric))
    return force, metric


def pull_to_parent(state: TaskState, blocks: _Blocks) -> tuple[Tensor, Tensor]:
    """Pull a factored space's blocks into its parent's entries: ``(f [B, P, m_p], M [B, P, m_p, m_p])``.

    ``f_p = Σ_g J_lᵀ (f − M J̇_l ẋ)``, ``M_p = Σ_g J_lᵀ M J_l`` over the ``G`` children of entry ``p``.
    """
    jl = state.local_J  # [B, P, G, m, m_p]
    b, p, g, m, mp = jl.shape
    residual = (blocks.force - blocks.apply(state.local_curvature.reshape(b, p * g, m))).reshape(b, p, g, m)
    if m == 1 and blocks.full is None:
        # scalar banks (distances): one batched matmul per term over the B·P parent entries;
        # einsum over 5-D operands would not pick this layout
        n_t = jl[..., 0, :].transpose(-1, -2)  # [B, P, m_p, G]
        force = (n_t @ residual)[..., 0]
        metric = (n_t * blocks.diag.reshape(b, p, 1, g)) @ n_t.transpose(-1, -2)
        return force, metric
    force = torch.einsum("bpgmi,bpgm->bpi", jl, residual)
    metric = torch.zeros(b, p, mp, mp, dtype=jl.dtype, device=jl.device)
    if blocks.diag is not None:
        metric = metric + torch.einsum("bpgmi,bpgmj->bpij", jl * blocks.diag.reshape(b, p, g, m, 1), jl)
    if blocks.full is not None:
        metric = metric + torch.einsum("bpgmi,bpgml,bpglj->bpij", jl, blocks.full.reshape(b, p, g, m, m), jl)
    return force, metric


def pull_to_root(state: TaskState, blocks: _Blocks) -> tuple[Tensor, Tensor]:
    """Pull a root-referred space's blocks to the root: ``f = Σ Jᵀ(f_k − M_k J̇q̇_k)``, ``M = Σ Jᵀ M_k J``."""
    jac = state.J  # [B, K, m, n]
    b, k, m, n = jac.shape
    residual = blocks.force - blocks.apply(state.Jdqd)
    flat = jac.reshape(b, k * m, n)
    force = (flat.transpose(1, 2) @ residual.reshape(b, k * m, 1))[..., 0]
    metric = torch.zeros(b, n, n, dtype=jac.dtype, device=jac.device)
    if blocks.diag is not None:
        metric = metric + (flat * blocks.diag.reshape(b, k * m, 1)).transpose(1, 2) @ flat
    if blocks.full is not None:
        weighted = blocks.full @ jac  # M_k J_k, [B, K, m, n]
        metric = metric + flat.transpose(1, 2) @ weighted.reshape(b, k * m, n)
    return force, metric


def pullback(state: TaskState, out: LeafOutput) -> tuple[Tensor, Tensor]:
    """One leaf pulled back all the way to the root: ``(f [B, n], M [B, n, n])``."""
    blocks = _Blocks()
    blocks.add(*leaf_blocks(state, out), out.diagonal)
    while state.factored:
        force, metric = pull_to_parent(state, blocks)
        state, blocks = state.parent, _Blocks()
        blocks.add(force, metric, diagonal=False)
    return pull_to_root(state, blocks)


class RMPTree(nn.Module):
    """A Riemannian-Motion-Policy tree over an ``n``-dimensional configuration space.

    Args:
        dof: ``n``.
        eps_rel, eps_abs, max_accel: resolve settings (:func:`rmp_torch.resolve.resolve`).
    """

    def __init__(self, dof: int, eps_rel: float | None = None, eps_abs: float = 0.0, max_accel: float | None = 1e3) -> None:
        super().__init__()
        self.dof = dof
        self.eps_rel, self.eps_abs, self.max_accel = eps_rel, eps_abs, max_accel
        self._names: set[str] = {"root"}
        self._structure = None
        self._domains: dict[str, tuple[str, str | None]] = {}
        # (dtype, device, context keys) of the calls whose maps and leaves passed the checks of rmp_torch.tree_checks
        self._checked: set[tuple[torch.dtype, torch.device, tuple[str, ...]]] = set()
        self.root = Node("root", None, self)
        self._compiled = None  # torch.compile'd _assemble, see compile_core
        self._compile_kwargs: dict[str, object] = {}

    def compile_core(self, enabled: bool = True, **compile_kwargs: object) -> RMPTree:
        """Evaluate phases 1–3 with ``torch.compile(**compile_kwargs)`` (default ``dynamic=False``; resolve stays eager).

        Why: the eager tree is dispatch-bound at small batches (~4.5 ms per call at B = 64 on one CPU
        thread, ~2.3 ms compiled; BENCHMARKS.md).  Input validation runs eagerly before the graph, so
        bad inputs still raise naming the key.  The first call at a new batch size or obstacle count
        compiles (seconds); if compilation fails (e.g. no C++ compiler), the tree warns once and stays
        eager.  Returns ``self``.
        """
        if enabled:
            compile_kwargs.setdefault("dynamic", False)
            self._compile_kwargs = dict(compile_kwargs)
            self._compiled = torch.compile(self._assemble, **compile_kwargs)
        else:
            self._compiled = None
        return self

    @property
    def is_compiled(self) -> bool:
        return self._compiled is not None

    # ---- building -------------------------------------------------------------------------
    def _claim(self, name: str) -> None:
        if name in self._names:
            raise ValueError(f"RMP tree already has a node or leaf named '{name}'")
        self._names.add(name)
        self._structure = None  # node order and context spec are rebuilt on the next call
        self._checked = set()  # and the new maps and leaves are checked on it
        if self._compiled is not None:  # a new graph for the new shape of the tree
            self.compile_core(True, **self._compile_kwargs)

    def _cached_structure(self) -> tuple[list[tuple[Node, Node]], tuple[dict[str, tuple[int | str | None, ...]], set[str]]]:
        """``(parent, node)`` order and context spec, computed once per tree shape (Python overhead
        dominates small batches)."""
        if self._structure is None:
            self._structure = (list(self.nodes()), self.context_spec())
            self._domains = self.context_domains()
        return self._structure

    def add_map(self, name: str, task_map: TaskMap) -> Node:
        """Add a space under the root (configuration space)."""
        return self.root.add_map(name, task_map)

    def add_leaf(self, name: str, leaf: Leaf) -> Leaf:
        """Add a leaf on the configuration space itself."""
        return self.root.add_leaf(name, leaf)

    def nodes(self) -> Iterator[tuple[Node | None, Node]]:
        """``(parent, node)`` pairs, parents before children (root excluded)."""
        stack = [(self.root, child) for child in reversed(self.root.children_nodes)]
        while stack:
            parent, node = stack.pop()
            yield parent, node
            stack.extend((node, child) for child in reversed(node.children_nodes))

    def node(self, name: str) -> Node:
        for _, node in self.nodes():
            if node.name == name:
                return node
        if name == "root":
            return self.root
        raise KeyError(f"no node named '{name}'; nodes: {sorted(n.name for _, n in self.nodes())}")

    def context_spec(self) -> tuple[dict[str, tuple[int | str | None, ...]], set[str]]:
        """All context keys the tree reads, with trailing shapes, and the optional ones."""
        spec: dict[str, tuple[int | str | None, ...]] = {}
        optional: set[str] = set()
        required: set[str] = set()
        modules = [n.task_map for _, n in self.nodes()] + [leaf for _, n in self.nodes() for leaf in n.leaves.values()]
        modules += list(self.root.leaves.values())
        for module in modules:
            for key, shape in module.context_spec().items():
                spec[key] = shape
                (optional if key in module.optional_context() else required).add(key)
        return spec, optional - required

    def context_domains(self) -> dict[str, tuple[str, str | None]]:
        """Value domains the maps and leaves declare for their context entries (checked by :meth:`forward`)."""
        modules = [n.task_map for _, n in self.nodes()] + [leaf for _, n in self.nodes() for leaf in n.leaves.values()]
        modules += list(self.root.leaves.values())
        domains: dict[str, tuple[str, str | None]] = {}
        for module in modules:
            domains.update(module.context_domains())
        return domains

    # ---- evaluation -----------------------------------------------------------------------
    def _prepare(
        self, q: Tensor, qd: Tensor, context: Mapping[str, Tensor] | None
    ) -> tuple[tuple[int, ...], Tensor, Tensor, dict[str, Tensor]]:
        check_tensor("q", q, (self.dof,))
        batch = tuple(q.shape[:-1])
        check_tensor("qd", qd, (self.dof,), batch)
        if qd.dtype != q.dtype or qd.device != q.device:
            raise TypeError(f"'qd' must match 'q' in dtype and device ({q.dtype}, {q.device}); got ({qd.dtype}, {qd.device})")
        b = 1
        for size in batch:
            b *= size
        context = dict(context or {})
        spec, optional = self._cached_structure()[1]
        flat: dict[str, Tensor] = {}
        sizes: dict[str, tuple[int, str]] = {}
        for key, trailing in spec.items():
            if key not in context:
                if key in optional:
                    continue
                require_key(context, key, "the RMP tree")
            value = context[key]
            if isinstance(value, Tensor) and value.dtype == torch.bool:
                value = value.to(q.dtype)
            check_tensor(key, value, trailing, batch, sizes)
            if value.dtype != q.dtype or value.device != q.device:
                raise TypeError(
                    f"context '{key}' must match 'q' in dtype and device ({q.dtype}, {q.device}); got ({value.dtype}, {value.device})"
                )
            flat[key] = value.reshape(b, *value.shape[len(batch) :])
        # value domains after every shape check, so a mask that decides where a domain applies has a valid shape
        for key, (domain, mask_key) in self._domains.items():
            if key in flat:
                mask = flat.get(mask_key) if mask_key is not None else None
                check_domain(key, flat[key], domain, None if mask is None else mask > 0)
        return batch, q.reshape(b, self.dof), qd.reshape(b, self.dof), flat

    def forward(
        self,
        q: Tensor,
        qd: Tensor,
        context: Mapping[str, Tensor] | None = None,
        keep: bool = False,
        timings: dict[str, float] | None = None,
    ) -> RMPResult:
        """Evaluate the tree.

        Args:
            q, qd: ``[*B, n]`` joint positions and velocities.
            context: ``[*B, ...]`` tensors named by the maps and leaves (goals, stiffness,
                obstacles, base pose); see :meth:`context_spec`.
            keep: keep per-node states, leaf outputs and pulled-back leaf terms in the result.
            timings: if given, accumulates seconds per phase (``fk``, ``maps``, ``leaves``,
                ``pullback_resolve``); synchronises CUDA between phases.

        The first call per tree structure, dtype, device and set of context keys evaluates the maps and
        leaves eagerly under the checks of :mod:`rmp_torch.tree_checks` (undeclared context keys, output
        shapes, dtypes and devices, each error naming the map or leaf); later calls skip them.
        """
        batch, q, qd, ctx = self._prepare(q, qd, context)
        n = self.dof
        if q.shape[0] == 0:  # an empty batch: nothing to evaluate (several maps' reshapes need a known size)
            zero = q.new_zeros
            return RMPResult(qdd=zero(*batch, n), force=zero(*batch, n), metric=zero(*batch, n, n))
        signature = (q.dtype, q.device, tuple(ctx))
        given = None if signature in self._checked else set(context or {})
        if self._compiled is not None and not keep and timings is None:
            if given is not None:  # once, eagerly, so that the graph never holds the checks (nor fails on a user's error)
                self._checked_push_and_leaves(q, qd, ctx, given)
                self._checked.add(signature)
            qdd, force, metric = self._run_compiled(q, qd, ctx)
            return RMPResult(qdd=qdd.reshape(*batch, n), force=force.reshape(*batch, n), metric=metric.reshape(*batch, n, n))
        clock = _Clock(timings, q.device)
        if given is None:
            states, outputs = self._push_and_leaves(q, qd, ctx, clock)
        else:
            states, outputs = self._checked_push_and_leaves(q, qd, ctx, given, clock)
            self._checked.add(signature)
        force, metric = self._pullback(states, outputs)
        qdd = resolve(metric, force, self.eps_rel, self.eps_abs, self.max_accel)
        clock.lap("pullback_resolve")
        result = RMPResult(qdd=qdd.reshape(*batch, n), force=force.reshape(*batch, n), metric=metric.reshape(*batch, n, n))
        if keep:
            result.states = states
            result.leaf_outputs = {name: out for name, _, out in outputs}
            for name, node_name, out in outputs:
                f_i, m_i = pullback(states[node_name], out)
                result.leaf_terms[name] = (f_i.reshape(*batch, n), m_i.reshape(*batch, n, n))
        return result

    def _push_and_leaves(
        self, q: Tensor, qd: Tensor, ctx: dict[str, Tensor], clock: _Clock | None = None
    ) -> tuple[dict[str, object], list[tuple[str, str, LeafOutput]]]:
        """Phases 1–2 on the flattened batch: every node's state and every leaf's output."""
        states: dict[str, object] = {"root": TaskState.root(q, qd)}
        order = self._cached_structure()[0]
        for parent, node in order:
            states[node.name] = node.task_map(states[parent.name], ctx)
            if clock is not None:
                clock.lap(node.task_map.stage)
        outputs: list[tuple[str, str, LeafOutput]] = []
        for node in [self.root] + [n for _, n in order]:
            for name, leaf in node.leaves.items():
                outputs.append((name, node.name, leaf(states[node.name], ctx)))
        if clock is not None:
            clock.lap("leaves")
        return states, outputs

    def _checked_push_and_leaves(
        self, q: Tensor, qd: Tensor, ctx: dict[str, Tensor], given: set[str], clock: _Clock | None = None
    ) -> tuple[dict[str, object], list[tuple[str, str, LeafOutput]]]:
        """:meth:`_push_and_leaves` with every map and leaf checked (:mod:`rmp_torch.tree_checks`), errors naming it."""
        order, (spec, optional) = self._cached_structure()
        checked = CheckedContext(ctx, given, set(spec), optional)
        states: dict[str, object] = {"root": TaskState.root(q, qd)}
        for parent, node in order:
            checked.reader = ("map", node.name, node.task_map)
            who = describe(*checked.reader)
            child = _named_call(who, node.task_map, states[parent.name], checked, q.dtype)
            check_map_output(who, child, q.shape[0], self.dof, q, len(node.leaves) > 0)
            states[node.name] = child
            if clock is not None:
                clock.lap(node.task_map.stage)
        outputs: list[tuple[str, str, LeafOutput]] = []
        for node in [self.root] + [n for _, n in order]:
            for name, leaf in node.leaves.items():
                checked.reader = ("leaf", name, leaf)
                who = describe(*checked.reader)
                out = _named_call(who, leaf, states[node.name], checked, q.dtype)
                check_leaf_output(who, node.name, out, states[node.name], q)
                outputs.append((name, node.name, out))
        if clock is not None:
            clock.lap("leaves")
        return states, outputs

    def _assemble(self, q: Tensor, qd: Tensor, ctx: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Phases 1–3 on validated, flattened inputs: root ``(f [B, n], M [B, n, n])`` (what :meth:`compile_core` compiles;
        the resolve stays eager: its data-dependent fallback would split the graph)."""
        states, outputs = self._push_and_leaves(q, qd, ctx)
        return self._pullback(states, outputs)

    def _run_compiled(self, q: Tensor, qd: Tensor, ctx: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        self._cached_structure()  # build the node order outside the graph
        # the graph is specialised to its inputs' strides: a first call on a view of the env's state buffer and later
        # calls on fresh tensors would compile it twice (a second, ~1-3 s compilation in every collector process)
        q, qd = q.contiguous(), qd.contiguous()
        ctx = {key: value.contiguous() for key, value in ctx.items()}
        try:
            force, metric = self._compiled(q, qd, ctx)
        except Exception as error:  # noqa: BLE001 - any backend failure; a real input error re-raises eagerly below
            warnings.warn(f"RMPTree: torch.compile failed ({type(error).__name__}: {error}); evaluating eagerly", stacklevel=3)
            self._compiled = None
            force, metric = self._assemble(q, qd, ctx)
        return resolve(metric, force, self.eps_rel, self.eps_abs, self.max_accel), force, metric

    def _pullback(self, states: dict[str, object], outputs: list[tuple[str, str, LeafOutput]]) -> tuple[Tensor, Tensor]:
        """Recursive pullback: leaves → their space, children → parents (reverse order) → root."""
        blocks: dict[str, _Blocks] = {}
        for _, node_name, out in outputs:
            blocks.setdefault(node_name, _Blocks()).add(*leaf_blocks(states[node_name], out), out.diagonal)
        ref = states["root"].x
        force = torch.zeros(ref.shape[0], self.dof, dtype=ref.dtype, device=ref.device)
        metric = torch.zeros(ref.shape[0], self.dof, self.dof, dtype=ref.dtype, device=ref.device)
        order = [("", self.root)] + [(p.name, n) for p, n in self._cached_structure()[0]]
        for parent_name, node in reversed(order):
            if node.name not in blocks:
                continue
            state = states[node.name]
            if state.factored:
                f_p, m_p = pull_to_parent(state, blocks.pop(node.name))
                if parent_name not in blocks:
                    blocks[parent_name] = _Blocks()
                blocks[parent_name].add(f_p, m_p, diagonal=False)
            else:
                f_r, m_r = pull_to_root(state, blocks.pop(node.name))
                force, metric = force + f_r, metric + m_r
        return force, metric


def _named_call(who: str, module: nn.Module, state: object, context: CheckedContext, dtype: torch.dtype) -> object:
    """``module(state, context)``; a dtype mismatch inside it re-raised as a ``TypeError`` naming ``who``, other errors noted."""
    try:
        return module(state, context)
    except ContextKeyError:
        raise  # names the reader already
    except Exception as error:
        named = dtype_error(who, error, dtype)
        if named is not None:
            raise named from error
        if hasattr(error, "add_note"):  # Python ≥ 3.11
            error.add_note(f"raised in {who} of the RMP tree")
        raise


class _Clock:
    """Accumulates wall time per phase into a dict (no-op when the dict is None)."""

    def __init__(self, timings: dict[str, float] | None, device: torch.device) -> None:
        self.timings, self.device = timings, device
        self.last = time.perf_counter() if timings is not None else 0.0

    def lap(self, stage: str) -> None:
        if self.timings is None:
            return
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - self.last
        self.last = now
