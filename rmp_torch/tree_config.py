"""Typed configuration of the RMP-VICES tree: one frozen dataclass per leaf group, owning the defaults.

:class:`RMPVICESTreeConfig` says which leaves the tree of :func:`rmp_torch.build_rmp_vices_tree` has and how each
is set.  Its defaults are the paper's tree (eq. 3–6 and the Cheng et al. joint-limit leaf with the published
constants); :data:`DEFAULT_TREE_CONFIG` is the tree the controllers use by default (the tuned leaves below).

* :meth:`RMPVICESTreeConfig.from_dict` is the one converter from the option dicts that configs and saved runs
  hold (``{"joint_limit": {"nu_b": 6000.0}, "joint_damping": True}``: top-level keys are
  ``build_rmp_vices_tree``'s options, a leaf group's dict holds that leaf's keyword arguments).  Unknown keys,
  wrong types and non-finite numbers raise :class:`TreeConfigError` naming the dotted field.
* :meth:`RMPVICESTreeConfig.to_dict` writes the sparse dict back (only what differs from the defaults, plus
  ``version``); ``from_dict(to_dict(c)) == c``.
* :meth:`RMPVICESTreeConfig.diff` lists the dotted fields where two configs differ (the labels of tree variants).

``sphere_collision`` and ``contact_plane_collision`` are *overrides* of ``collision`` (:class:`CollisionOverride`):
the sphere dampers use ``collision`` with the override's set fields replaced, so changing ``collision`` moves them
too, as in the option dicts.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

#: Version of :meth:`RMPVICESTreeConfig.to_dict`'s layout (``from_dict`` reads dicts without one as version 1).
TREE_CONFIG_VERSION = 1


class TreeConfigError(ValueError):
    """A tree option that cannot work; ``field`` is its dotted name (``joint_limit.nu_b``), the message starts with it."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"'{field}' {problem}")
        self.field, self.problem = field, problem


class _Inherit:
    """Marker of an override field that is not set: the base group's value applies."""

    _instance: ClassVar[_Inherit | None] = None

    def __new__(cls) -> _Inherit:
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "INHERIT"

    def __deepcopy__(self, memo: dict) -> _Inherit:
        return self


INHERIT = _Inherit()


def _check_number(path: str, value: Any, *, positive: bool = False, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TreeConfigError(path, f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise TreeConfigError(path, f"must be finite, got {value!r}")
    if value < 0 or (positive and value == 0):
        raise TreeConfigError(path, f"must be {'positive' if positive else '>= 0'}, got {value!r}")
    return value


def _check_bool(path: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise TreeConfigError(path, f"must be true or false, got {value!r}")
    return value


@dataclass(frozen=True)
class _Group:
    """A leaf group: its fields are the leaf's keyword arguments (``POSITIVE`` must be > 0, ``OPTIONAL`` may be None)."""

    POSITIVE: ClassVar[frozenset[str]] = frozenset()
    OPTIONAL: ClassVar[frozenset[str]] = frozenset()
    BOOLS: ClassVar[frozenset[str]] = frozenset({"curvature"})

    def __post_init__(self) -> None:
        self._validate(type(self).__name__)

    def _validate(self, path: str) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is INHERIT:
                continue
            if f.name in self.BOOLS:
                _check_bool(f"{path}.{f.name}", value)
            else:
                checked = _check_number(f"{path}.{f.name}", value, positive=f.name in self.POSITIVE, allow_none=f.name in self.OPTIONAL)
                object.__setattr__(self, f.name, checked)

    def kwargs(self) -> dict[str, Any]:
        """The leaf's keyword arguments."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def sparse(self) -> dict[str, Any]:
        """The fields that differ from this group's defaults."""
        default = type(self)()
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)}

    @classmethod
    def from_dict(cls, path: str, value: Any) -> _Group:
        if isinstance(value, cls):
            return value
        if not isinstance(value, Mapping):
            raise TreeConfigError(path, f"must be a mapping of {cls.__name__} fields, got {value!r}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(value) - names)
        if unknown:
            raise TreeConfigError(f"{path}.{unknown[0]}", f"is not an option here; options: {sorted(names)}")
        # built field by field so that a bad value is named by its path in the tree options, not the class
        group = cls.__new__(cls)
        for f in fields(cls):
            object.__setattr__(group, f.name, value.get(f.name, f.default))
        group._validate(path)
        return group


@dataclass(frozen=True)
class CollisionConfig(_Group):
    """:class:`rmp_torch.leaves.CollisionDamper` settings: the paper's eq. 6 damper (``eta``, 1/s; ``distance_floor``
    and ``length`` in m; ``metric_cap``), optionally cut off beyond ``cutoff`` m, with RMPflow's rest metric
    (``rest_speed`` m/s) and repulsion (``repulsion`` m/s²)."""

    POSITIVE: ClassVar[frozenset[str]] = frozenset({"distance_floor", "metric_cap", "cutoff", "length"})
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"cutoff"})

    eta: float = 10.0
    distance_floor: float = 1e-3
    metric_cap: float = 1e4
    cutoff: float | None = None
    curvature: bool = False
    rest_speed: float = 0.0
    repulsion: float = 0.0
    length: float = 0.02


@dataclass(frozen=True)
class CollisionOverride(_Group):
    """Fields of :class:`CollisionConfig` that replace ``collision``'s for one set of dampers; unset fields
    (:data:`INHERIT`) follow ``collision``."""

    POSITIVE: ClassVar[frozenset[str]] = CollisionConfig.POSITIVE
    OPTIONAL: ClassVar[frozenset[str]] = CollisionConfig.OPTIONAL

    eta: Any = INHERIT
    distance_floor: Any = INHERIT
    metric_cap: Any = INHERIT
    cutoff: Any = INHERIT
    curvature: Any = INHERIT
    rest_speed: Any = INHERIT
    repulsion: Any = INHERIT
    length: Any = INHERIT

    def sparse(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not INHERIT}

    def over(self, base: CollisionConfig) -> CollisionConfig:
        """``base`` with this override's set fields."""
        return dataclasses.replace(base, **self.sparse())


@dataclass(frozen=True)
class JointLimitConfig(_Group):
    """:class:`rmp_torch.leaves.JointLimit` settings (Cheng et al.'s constants by default): ``lam`` metric scale,
    ``sigma`` rad/s velocity gate, ``nu_p`` / ``nu_d`` 1/s² and 1/s gains, ``b_min``, the soft range's ``margin``
    (rad inside each limit) and the barrier gain ``nu_b`` (1/s², beyond the soft range)."""

    POSITIVE: ClassVar[frozenset[str]] = frozenset({"sigma", "b_min"})

    lam: float = 0.01
    sigma: float = 0.1
    nu_p: float = 1e-5
    nu_d: float = 1e-5
    b_min: float = 1e-3
    curvature: bool = False
    margin: float = 0.0
    nu_b: float = 0.0


@dataclass(frozen=True)
class JointDampingConfig(_Group):
    """:class:`rmp_torch.leaves.JointDamping` settings: ``a = stiffness (q₀ − q) − damping q̇`` (1/s², 1/s) with metric
    ``weight · I``."""

    damping: float = 1.0
    stiffness: float = 0.0
    weight: float = 1e-2
    posture: tuple[float, ...] | None = None  # q₀, rad per joint (None: no posture term)
    posture_key: str | None = None  # a context key with q₀ [B, n], read instead of ``posture``

    def _validate(self, path: str) -> None:
        for name in ("damping", "stiffness", "weight"):
            object.__setattr__(self, name, _check_number(f"{path}.{name}", getattr(self, name)))
        if self.posture is not None:
            angles = self.posture
            if isinstance(angles, (str, bytes)) or not hasattr(angles, "__iter__"):
                raise TreeConfigError(f"{path}.posture", f"must be a list of joint angles, got {angles!r}")
            angles = tuple(angles)
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in angles):
                raise TreeConfigError(f"{path}.posture", f"must be finite joint angles (rad), got {self.posture!r}")
            object.__setattr__(self, "posture", tuple(float(v) for v in angles))
        if self.posture_key is not None and not isinstance(self.posture_key, str):
            raise TreeConfigError(f"{path}.posture_key", f"must be a context key name, got {self.posture_key!r}")


@dataclass(frozen=True)
class ResolveConfig(_Group):
    """:func:`rmp_torch.resolve.resolve` settings: ``eps_rel`` (None: the library default), ``max_accel`` rad/s²
    (None: no cap)."""

    POSITIVE: ClassVar[frozenset[str]] = frozenset({"max_accel"})
    OPTIONAL: ClassVar[frozenset[str]] = frozenset({"eps_rel", "max_accel"})

    eps_rel: float | None = None
    eps_abs: float = 0.0
    max_accel: float | None = 1e3


_GROUPS: dict[str, type[_Group]] = {
    "collision": CollisionConfig,
    "sphere_collision": CollisionOverride,
    "contact_plane_collision": CollisionOverride,
    "joint_limit": JointLimitConfig,
    "damping": JointDampingConfig,
    "resolve": ResolveConfig,
}
_RESOLVE_KEYS = ("eps_rel", "eps_abs", "max_accel")
_FLAGS = ("spheres", "planes", "joint_limits", "joint_damping", "learned_metric", "moving_planes", "self_collision", "moving_spheres")


@dataclass(frozen=True)
class RMPVICESTreeConfig:
    """Which leaves the RMP-VICES tree has and their settings; the defaults are the paper's tree.

    Attributes:
        spheres, planes: the collision dampers against obstacle spheres and planes (paper eq. 6).
        joint_limits, joint_damping: the joint-limit leaf and a weak null-space damping leaf.
        collision: every collision damper's settings; ``sphere_collision`` overrides them for the sphere dampers.
        contact_plane_collision: ``None``: one damper for all planes; an override: the planes the env flags in
            ``plane_hand_contact`` get a damper of their own (``contact_plane_damper``) with these settings.
        joint_limit, damping: the joint leaves' settings.
        learned_metric: the attractors and dampers read learned metrics from the context (:mod:`rmp_torch.metric`).
        hand_geoms: robot geoms whose control points the flagged planes do not guard (the hand at the door).
        moving_planes: plane distances see the planes' own velocities (the opening door panel).
        moving_spheres: sphere distances see the sphere centres' velocities (obstacles that move into the arm).
        self_collision: a collision damper (``collision``'s settings) between control points of links at least two
            apart in the chain (:class:`rmp_torch.maps.SelfDistances`).
        resolve: the root solve's settings.
    """

    spheres: bool = True
    planes: bool = True
    joint_limits: bool = True
    joint_damping: bool = False
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    sphere_collision: CollisionOverride | None = None
    contact_plane_collision: CollisionOverride | None = None
    joint_limit: JointLimitConfig = field(default_factory=JointLimitConfig)
    damping: JointDampingConfig = field(default_factory=JointDampingConfig)
    learned_metric: bool = False
    hand_geoms: tuple[str, ...] = ()
    moving_planes: bool = False
    moving_spheres: bool = False
    self_collision: bool = False
    resolve: ResolveConfig = field(default_factory=ResolveConfig)

    def __post_init__(self) -> None:
        for name in _FLAGS:
            _check_bool(name, getattr(self, name))
        hand = self.hand_geoms
        if isinstance(hand, str):
            hand = (hand,)
        if not all(isinstance(name, str) for name in hand):
            raise TreeConfigError("hand_geoms", f"must be geom names, got {self.hand_geoms!r}")
        object.__setattr__(self, "hand_geoms", tuple(hand))
        for name, kind in _GROUPS.items():
            value = getattr(self, name)
            if value is None and kind is CollisionOverride:
                continue
            if not isinstance(value, kind):
                raise TreeConfigError(name, f"must be a {kind.__name__}, got {value!r}")

    # ---- the dampers' effective settings ----------------------------------------------------------
    @property
    def sphere_damper(self) -> CollisionConfig:
        """The sphere dampers' settings: ``collision`` with ``sphere_collision``'s fields."""
        return self.collision if self.sphere_collision is None else self.sphere_collision.over(self.collision)

    @property
    def contact_plane_damper(self) -> CollisionConfig | None:
        """The flagged planes' damper settings, ``None`` without a split."""
        return None if self.contact_plane_collision is None else self.contact_plane_collision.over(self.collision)

    # ---- conversion ----------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, options: Mapping[str, Any] | None = None, **more: Any) -> RMPVICESTreeConfig:
        """A config from an option dict (``build_rmp_vices_tree`` keyword arguments; module docstring) and/or
        keyword arguments.  A ``version`` key is checked and dropped; ``None`` for a leaf group means its defaults
        (``None`` for an override: no override)."""
        given = {**dict(options or {}), **more}
        version = given.pop("version", TREE_CONFIG_VERSION)
        # the resolve settings were RMPTree keyword arguments at the top level of the option dicts
        resolve_keys = {key: given.pop(key) for key in [k for k in given if k in _RESOLVE_KEYS]}
        if resolve_keys:
            given["resolve"] = {**dict(given.get("resolve") or {}), **resolve_keys}
        if version != TREE_CONFIG_VERSION:
            raise TreeConfigError("version", f"{version!r} is not a tree config version this library reads ({TREE_CONFIG_VERSION})")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(given) - names)
        if unknown:
            raise TreeConfigError(unknown[0], f"is not a tree option; options: {sorted(names)}")
        values: dict[str, Any] = {}
        for key, value in given.items():
            kind = _GROUPS.get(key)
            if kind is None:
                values[key] = tuple(value) if key == "hand_geoms" and not isinstance(value, str) else value
            elif value is None:
                values[key] = None if kind is CollisionOverride else kind()
            else:
                values[key] = kind.from_dict(key, value)
        for name in _FLAGS:
            if name in values:
                _check_bool(name, values[name])
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """The sparse option dict (what differs from the paper's tree, groups sparse too) with ``version``."""
        out: dict[str, Any] = {"version": TREE_CONFIG_VERSION}
        default = RMPVICESTreeConfig()
        for f in fields(self):
            value, base = getattr(self, f.name), getattr(default, f.name)
            if value == base:
                continue
            if isinstance(value, _Group):
                out[f.name] = value.sparse()
            else:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    def flat(self) -> dict[str, Any]:
        """Every effective setting as ``{"joint_limit.nu_b": 6000.0, ...}``: the sphere dampers' own settings under
        ``sphere_collision.*`` (``collision`` with the override applied), the flagged planes' under
        ``contact_plane_collision.*`` (one ``None`` entry without a split)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "sphere_collision":
                value = self.sphere_damper
            elif f.name == "contact_plane_collision":
                value = self.contact_plane_damper
            if isinstance(value, _Group):
                out.update({f"{f.name}.{key}": item for key, item in value.kwargs().items()})
            else:
                out[f.name] = value
        return out

    def diff(self, other: RMPVICESTreeConfig | None = None) -> dict[str, tuple[Any, Any]]:
        """``{dotted field: (mine, other's)}`` where the two differ (``other``: :data:`DEFAULT_TREE_CONFIG`)."""
        mine, theirs = self.flat(), (DEFAULT_TREE_CONFIG if other is None else other).flat()
        keys = list(dict.fromkeys([*mine, *theirs]))
        return {key: (mine.get(key), theirs.get(key)) for key in keys if mine.get(key) != theirs.get(key)}

    def replace(self, **changes: Any) -> RMPVICESTreeConfig:
        """A copy with top-level fields replaced (option-dict values accepted for the groups)."""
        return RMPVICESTreeConfig.from_dict({**self.to_dict(), **changes})


#: The paper's tree.
PAPER_TREE_CONFIG = RMPVICESTreeConfig()

#: The paper's tree as a complete option dict: every top-level option with the value that means "the paper's"
#: (``None`` for a leaf group: the leaf's own defaults).  Saved runs' options are completed and canonicalised against
#: these values, so they stay as written.
PAPER_TREE_OPTIONS: dict[str, Any] = {
    "spheres": True,
    "planes": True,
    "joint_limits": True,
    "joint_damping": False,
    "collision": None,
    "sphere_collision": None,
    "joint_limit": None,
    "damping": None,
    "learned_metric": False,
    "hand_geoms": (),
    "contact_plane_collision": None,
    "moving_planes": False,
    "moving_spheres": False,
    "self_collision": False,
}

#: The default tree of the controllers, as an option dict (the form run configs store; Table I labels each tree by
#: how its options differ from this dict, so its keys stay as written): the paper's tree with a tuned joint-limit
#: leaf (a soft range 0.15 rad inside each limit, a velocity gate, damping and a barrier beyond the soft range), a
#: weak null-space damping leaf, and sphere dampers with a rest metric and repulsion within 10 cm.  Why each, with
#: the measurements that chose the numbers: docs/tree_defaults.md.  Runs record their resolved options, so changing
#: this dict does not change how an existing checkpoint evaluates.
DEFAULT_TREE_OPTIONS: dict[str, Any] = {
    "joint_limit": {"margin": 0.15, "lam": 0.03, "sigma": 0.02, "nu_d": 20.0, "nu_b": 6000.0},
    "joint_damping": True,
    "damping": {"damping": 2.0, "weight": 0.01},
    "sphere_collision": {"rest_speed": 0.02, "repulsion": 2.0, "length": 0.02, "cutoff": 0.1},
}

#: :data:`DEFAULT_TREE_OPTIONS` as a typed config.
DEFAULT_TREE_CONFIG = RMPVICESTreeConfig.from_dict(DEFAULT_TREE_OPTIONS)


def default_tree_config(options: RMPVICESTreeConfig | Mapping[str, Any] | None = None) -> RMPVICESTreeConfig:
    """``options`` as a config: a typed config as it is, an option dict over :data:`DEFAULT_TREE_OPTIONS` (per
    top-level option: a given ``joint_limit`` dict replaces the default's whole), ``None`` the default tree."""
    if isinstance(options, RMPVICESTreeConfig):
        return options
    return RMPVICESTreeConfig.from_dict({**DEFAULT_TREE_OPTIONS, **dict(options or {})})
