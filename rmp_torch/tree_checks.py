"""Checks of what the tree's maps and leaves read and return, run eagerly on a tree's first call per
structure, dtype, device and set of context keys (:meth:`rmp_torch.tree.RMPTree.forward`).

A map or leaf written outside this package fails here, naming itself, instead of deep inside the
pullback: a context key it reads but does not declare in ``context_spec()``, an output of the wrong
shape for its node, a tensor of another dtype or device than the tree's inputs.  Later calls with
the same signature skip these checks (and the compiled graph never contains them).
"""

from __future__ import annotations

import re

from torch import Tensor, nn

from rmp_torch.leaves import LeafOutput
from rmp_torch.state import TaskState

#: words of PyTorch's dtype-mismatch messages ("expected scalar type Double but found Float", "... same dtype ...")
_DTYPE_WORDS = re.compile(r"dtype|scalar type|\b(Double|Float|Half|BFloat16)\b")


def describe(kind: str, name: str, module: nn.Module) -> str:
    """``"leaf 'name' (ClassName)"``: how errors name a map or leaf of the tree."""
    return f"{kind} '{name}' ({type(module).__name__})"


class ContextKeyError(KeyError):
    """A map or leaf read a context key the tree does not pass it."""


class CheckedContext(dict):
    """The tree's (filtered) context, whose missing keys raise a ``KeyError`` naming the reader.

    ``reader`` is set by the tree before each map or leaf call; ``given`` holds the keys the caller
    passed (some of which the tree did not forward because no map or leaf declares them);
    ``declared`` the keys the tree reads and ``optional`` those that may be absent.
    """

    def __init__(self, flat: dict[str, Tensor], given: set[str], declared: set[str], optional: set[str]) -> None:
        super().__init__(flat)
        self.given, self.declared, self.optional = given, declared, optional
        self.reader: tuple[str, str, nn.Module] | None = None

    def __missing__(self, key: object) -> Tensor:
        kind, name, module = self.reader if self.reader is not None else ("module", "?", self)
        who = describe(kind, name, module)
        own = module.context_spec() if hasattr(module, "context_spec") else {}
        if key in own or key in self.declared:
            reason = (
                f"which {'it' if key in own else 'another map or leaf'} declares optional in optional_context(), "
                "and this call's context does not have it; read optional keys with context.get(key)"
            )
        else:
            passed = "the context given has it, but " if key in self.given else ""
            reason = (
                f"which it does not declare: {passed}the tree passes a map or leaf only the keys declared in context_spec() "
                f"(here {sorted(self) or 'none'}); declare it in {type(module).__name__}.context_spec(), "
                f"e.g. {{{key!r}: (3,)}} for a [B, 3] entry"
            )
        raise ContextKeyError(f"{who} reads context key {key!r}, {reason}")


def dtype_error(who: str, error: Exception, dtype: object) -> TypeError | None:
    """A ``TypeError`` naming ``who`` for a dtype-mismatch ``error`` raised inside it, else ``None``."""
    if not isinstance(error, (RuntimeError, TypeError)) or not _DTYPE_WORDS.search(str(error)):
        return None
    return TypeError(
        f"{who} failed with a dtype mismatch on {_dtype_name(dtype)} inputs: {error}. Its tensors (constants in a "
        "DifferentiableMap's function, buffers, parameters) must follow the inputs' dtype: create them with "
        "dtype=x.dtype or cast with .to(x), register them as buffers so that tree.to(dtype) casts them, "
        "or evaluate the tree in their dtype"
    )


def check_map_output(who: str, child: object, batch: int, dof: int, like: Tensor, has_leaves: bool) -> None:
    """Raise naming ``who`` unless a map's ``child`` is a consistent :class:`TaskState` of ``like``'s dtype and device."""
    if not isinstance(child, TaskState):
        if has_leaves:
            raise TypeError(f"{who} must return a TaskState for the leaves on its node, got {type(child).__name__}")
        return  # an intermediate value for child maps (LinkFrames of ForwardKinematics)
    xd = child.xd
    _check_like(who, "xd", xd, like)
    if xd.dim() != 3 or xd.shape[0] != batch:
        raise ValueError(f"{who} returned 'xd' of shape {list(xd.shape)}; a TaskState's xd is [B, K, m] with B = {batch}")
    b, k, m = xd.shape
    _check_like(who, "x", child.x, like)
    if tuple(child.x.shape[:2]) != (b, k):
        raise ValueError(f"{who} returned 'x' of shape {list(child.x.shape)} for 'xd' of shape {[b, k, m]}; x must be [B, K, ...]")
    if child.mask is not None and tuple(child.mask.shape) != (b, k):
        raise ValueError(f"{who} returned 'mask' of shape {list(child.mask.shape)}; expected [B, K] = {[b, k]}")
    if not child.factored:
        _check_shape(who, "J", child.J, like, (b, k, m, dof))
        _check_shape(who, "Jdqd", child.Jdqd, like, (b, k, m))
        return
    parent_state = child.parent
    if not isinstance(parent_state, TaskState) or child.local_J is None or child.local_curvature is None:
        raise TypeError(f"{who} returned a TaskState with neither 'J' nor the factored form ('parent', 'local_J', 'local_curvature')")
    p, m_p = parent_state.size, parent_state.dim
    g = k // p if p and k % p == 0 else -1
    _check_shape(who, "local_J", child.local_J, like, (b, p, g, m, m_p))
    _check_shape(who, "local_curvature", child.local_curvature, like, (b, p, g, m))


def check_leaf_output(who: str, node: str, out: object, state: object, like: Tensor) -> None:
    """Raise naming ``who`` unless ``out`` fits the :class:`TaskState` ``state`` of node ``node``.

    ``accel`` / ``force`` ``[B, K, m]`` (at least one of them), ``metric`` ``[B, K, m]`` (diagonal) or
    ``[B, K, m, m]``, all of ``like``'s dtype and device.
    """
    if not isinstance(out, LeafOutput):
        raise TypeError(f"{who} must return a LeafOutput(accel, metric, force=None), got {type(out).__name__}")
    if not isinstance(state, TaskState):
        raise TypeError(f"{who} sits on node '{node}', whose map returns a {type(state).__name__}, not a TaskState")
    b, k, m = state.xd.shape
    space = f"node '{node}' is a bank of K = {k} spaces of dimension m = {m} (batch B = {b})"
    if out.accel is None and out.force is None:
        raise ValueError(f"{who} returned neither 'accel' nor 'force'; a leaf needs one of them with its metric")
    for field in ("accel", "force"):
        value = getattr(out, field)
        if value is not None:
            _check_like(who, field, value, like)
            if tuple(value.shape) != (b, k, m):
                raise ValueError(f"{who} returned '{field}' of shape {list(value.shape)}; {space}, so it must be [B, K, m] = {[b, k, m]}")
    metric = out.metric
    if not isinstance(metric, Tensor):
        raise TypeError(f"{who} returned 'metric' of type {type(metric).__name__}; it must be a tensor")
    _check_like(who, "metric", metric, like)
    if tuple(metric.shape) not in ((b, k, m), (b, k, m, m)):
        raise ValueError(
            f"{who} returned 'metric' of shape {list(metric.shape)}; {space}, so it must be "
            f"[B, K, m] = {[b, k, m]} (diagonal) or [B, K, m, m] = {[b, k, m, m]} (full)"
        )


def _check_like(who: str, field: str, value: object, like: Tensor) -> None:
    if not isinstance(value, Tensor):
        raise TypeError(f"{who} returned '{field}' of type {type(value).__name__}; it must be a tensor")
    if value.dtype != like.dtype or value.device != like.device:
        raise TypeError(
            f"{who} returned '{field}' as {_dtype_name(value.dtype)} on {value.device}, but the tree's inputs are "
            f"{_dtype_name(like.dtype)} on {like.device}; its tensors must follow the inputs' dtype and device"
        )


def _check_shape(who: str, field: str, value: object, like: Tensor, shape: tuple[int, ...]) -> None:
    _check_like(who, field, value, like)
    if tuple(value.shape) != shape:
        raise ValueError(f"{who} returned '{field}' of shape {list(value.shape)}; expected {list(shape)}")


def _dtype_name(dtype: object) -> str:
    return str(dtype).replace("torch.", "")
