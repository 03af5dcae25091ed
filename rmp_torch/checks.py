"""Input validation that names the offending input.  Cheap, and done once per tree call."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor


def check_tensor(
    name: str,
    value: object,
    trailing: Sequence[int | str | None],
    batch: Sequence[int] | None = None,
    sizes: dict[str, tuple[int, str]] | None = None,
) -> Tensor:
    """Check that ``value`` is a floating tensor of shape ``[*batch, *trailing]`` with finite entries.

    ``None`` in ``trailing`` accepts any size.  A string is a named size: the first tensor that
    uses it binds it in ``sizes`` (name → (size, key)), later ones must agree (e.g. the number of
    spheres shared by ``sphere_centers``, ``sphere_radii`` and ``sphere_mask``).
    Raises ``TypeError`` / ``ValueError`` naming ``name``.
    """
    if not isinstance(value, Tensor):
        raise TypeError(f"'{name}' must be a torch.Tensor, got {type(value).__name__}")
    if not value.is_floating_point() and value.dtype != torch.bool:
        raise TypeError(f"'{name}' must be a floating-point tensor, got dtype {value.dtype}")
    trailing = tuple(trailing)
    shape = tuple(value.shape)
    tail = shape[len(shape) - len(trailing) :] if len(shape) >= len(trailing) else ()
    ok = len(shape) >= len(trailing) and all(t is None or isinstance(t, str) or s == t for s, t in zip(tail, trailing))
    if batch is not None:
        ok = ok and shape[: len(shape) - len(trailing)] == tuple(batch)
    if not ok:
        want = [*(batch if batch is not None else ["*B"]), *("?" if t is None else t for t in trailing)]
        raise ValueError(f"'{name}' must have shape [{', '.join(map(str, want))}], got {list(shape)}")
    if sizes is not None:
        for size, symbol in zip(tail, trailing):
            if not isinstance(symbol, str):
                continue
            if symbol in sizes and sizes[symbol][0] != size:
                bound, other = sizes[symbol]
                raise ValueError(f"'{name}' has {size} entries along '{symbol}' but '{other}' has {bound}; they must agree")
            sizes.setdefault(symbol, (size, name))
    if value.is_floating_point() and not bool(torch.isfinite(value).all()):
        raise ValueError(f"'{name}' contains NaN or inf")
    return value


def require_key(context: Mapping[str, Tensor], key: str, user: str) -> Tensor:
    """``context[key]``, or a ``KeyError`` that names ``user`` and lists the keys present."""
    if key not in context:
        raise KeyError(f"{user} needs context key '{key}'; context has {sorted(context)}")
    return context[key]
