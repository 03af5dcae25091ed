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


#: Value domains a map or leaf may declare for its context entries (:func:`check_domain`).
DOMAINS = ("nonnegative", "unit_interval", "rotation", "nonzero_vectors", "positive")


def check_domain(name: str, value: Tensor, domain: str, where: Tensor | None = None) -> None:
    """Raise ``ValueError`` naming ``name`` unless every entry of ``value`` lies in ``domain``:

    ``nonnegative`` / ``positive`` (stiffness, radii, scales), ``unit_interval`` (masks, 0–1), ``rotation`` (``[..., 3, 3]``
    with ``RᵀR = I`` and ``det R = +1`` to 1e-3: a goal orientation), ``nonzero_vectors`` (``[..., 3]`` rows of
    norm > 1e-6: plane normals, which are normalised inside).  ``where`` (bool, ``value``'s leading shape): only
    those entries are checked (padding slots masked off may hold anything).

    Called every control tick: each domain is one or two reductions and one host read on the passing path; the
    offending entry is located only when the check fails."""
    if value.numel() == 0:
        return
    bad = _domain_violations(value, domain)
    if where is not None:
        bad = bad & where.reshape(where.shape + (1,) * (bad.ndim - where.ndim)).expand_as(bad)
    if bool(bad.any()):
        index = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(f"'{name}' must be {domain.replace('_', ' ')} everywhere; entry {list(index)} is not")


def _domain_violations(value: Tensor, domain: str) -> Tensor:
    """Bool tensor of the entries (rows for vectors, matrices for rotations) outside ``domain``."""
    if domain == "nonnegative":
        return value < 0
    if domain == "positive":
        return value <= 0
    if domain == "unit_interval":
        return (value < 0) | (value > 1)
    if domain == "rotation":
        # columns orthonormal (the Gram matrix is I) and right-handed (c0 × c1 · c2 = det R > 0)
        gram = value.transpose(-1, -2) @ value
        off = (gram - torch.eye(3, dtype=value.dtype, device=value.device)).abs().amax((-2, -1))
        det = (torch.linalg.cross(value[..., 0], value[..., 1], dim=-1) * value[..., 2]).sum(-1)
        return (off > 1e-3) | (det <= 0)
    if domain == "nonzero_vectors":
        return (value * value).sum(-1) <= 1e-12
    raise ValueError(f"unknown domain {domain!r}; one of {list(DOMAINS)}")
