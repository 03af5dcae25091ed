"""The obstacle scene of a task env, as one frozen value: :class:`SceneSpec`.

One spec decides everything about the obstacle spheres, so the physics, the samplers and the outputs the RMP
tree sees cannot disagree:

* the **model**: the number of mocap sphere slots and each slot's geom radius (``geom_size`` is model data, shared
  by the N envs of a batch, so a radius range is drawn once per slot, at model build, from ``radius_seed``);
* the **samplers**: each task's evaluation spheres are drawn in ``volume`` (``None``: the task's own) and kept
  clear of the task's keep-out volumes by each slot's radius plus ``clearance`` (``None``: the task's own);
* the **outputs**: ``("obstacles", "sphere_radii")`` are the compiled geoms' radii, ``sphere_centers`` the mocap
  positions, and ``sphere_velocities`` the exact time derivative of the motion law (zero for static spheres).

Motion (``motion``), from a sphere's sampled centre ``c₀`` and a unit direction ``d`` (``direction``, or drawn
uniformly on the unit sphere per sphere and episode from the env's stream, after the centres), at the episode's
simulated time ``t`` (s):

* ``"static"``: ``c(t) = c₀``;
* ``"constant"``: ``c(t) = c₀ + speed · t · d``, ``ċ = speed · d``;
* ``"sinusoidal"``: ``c(t) = c₀ + amplitude · sin(2π · frequency · t) · d``,
  ``ċ = 2π · frequency · amplitude · cos(2π · frequency · t) · d``.

The keep-out rules hold for ``c₀`` (so no episode starts in collision); a moving sphere may then cross them.
A moving sphere's peak speed (``speed``, or ``2π · frequency · amplitude``) must not exceed ``max_speed``.

:data:`PAPER_SCENE` is the paper's protocol (2 static spheres of radius 5 cm, the tasks' own volumes and
clearances) and every env's default: with it the envs build, draw and output exactly what they did before
scenes were configurable.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

MOTIONS = ("static", "constant", "sinusoidal")
#: Largest number of sphere slots a spec may ask for (each is a mocap body in every env's model).
MAX_SPHERES = 64


class SceneSpecError(ValueError):
    """A scene-spec value that cannot work; ``field`` names it (``radius``, ``volume``, …)."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"SceneSpec.{field} {problem}")
        self.field, self.problem = field, problem


def _number(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)


def _triple(name: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 3 or not all(_number(v) for v in value):
        raise SceneSpecError(name, f"must be 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


@dataclass(frozen=True)
class SceneSpec:
    """The obstacle spheres of a task env (module docstring).

    Attributes:
        spheres: number of sphere slots ``S`` (0 … :data:`MAX_SPHERES`).
        radius: every sphere's radius (m, > 0), or a range ``(low, high)`` from which each slot's radius is drawn
            uniformly at model build with ``radius_seed``.
        radius_seed: seed of the per-slot radii of a range (ignored for one radius).
        volume: ``((x0, y0, z0), (x1, y1, z1))`` box of the sampled centres (m; the door and block tasks: world frame;
            the trajectory task: the robot base's frame, as its via-point box), or ``None`` for the task's own.
        clearance: gap (m, >= 0) between a sphere's surface and the task's keep-out volumes (table, arm at home,
            the other spheres, the door's swing and post), or ``None`` for the task's own (work cell: 3 cm; the
            trajectory task: its ``arm_clearance`` from the arm, touching allowed between spheres).
        motion: ``"static"``, ``"constant"`` or ``"sinusoidal"`` (module docstring).
        speed: ``"constant"``'s speed, m/s (> 0).
        amplitude, frequency: ``"sinusoidal"``'s amplitude (m, > 0) and frequency (Hz, > 0).
        direction: the motion's direction (3 numbers, normalised here), or ``None``: a uniform random direction per
            sphere and episode.
        max_speed: the bound on a moving sphere's speed, m/s (> 0).
    """

    spheres: int = 2
    radius: float | tuple[float, float] = 0.05
    radius_seed: int = 0
    volume: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    clearance: float | None = None
    motion: str = "static"
    speed: float = 0.05
    amplitude: float = 0.05
    frequency: float = 0.5
    direction: tuple[float, float, float] | None = None
    max_speed: float = 0.5

    def __post_init__(self) -> None:
        if isinstance(self.spheres, bool) or not isinstance(self.spheres, int | np.integer) or not 0 <= self.spheres <= MAX_SPHERES:
            raise SceneSpecError("spheres", f"must be an integer in [0, {MAX_SPHERES}], got {self.spheres!r}")
        object.__setattr__(self, "spheres", int(self.spheres))
        radius = self.radius
        if isinstance(radius, Sequence) and not isinstance(radius, str):
            if len(radius) != 2 or not all(_number(r) for r in radius):
                raise SceneSpecError("radius", f"must be a number or a range (low, high) of 2 finite numbers, got {radius!r}")
            low, high = float(radius[0]), float(radius[1])
            if not 0.0 < low <= high:
                raise SceneSpecError("radius", f"range must satisfy 0 < low <= high, got {radius!r}")
            object.__setattr__(self, "radius", (low, high) if low < high else low)
        elif not _number(radius) or radius <= 0:
            raise SceneSpecError("radius", f"must be a finite number > 0 (m) or a range (low, high), got {radius!r}")
        else:
            object.__setattr__(self, "radius", float(radius))
        if isinstance(self.radius_seed, bool) or not isinstance(self.radius_seed, int | np.integer) or self.radius_seed < 0:
            raise SceneSpecError("radius_seed", f"must be a non-negative integer, got {self.radius_seed!r}")
        if self.volume is not None:
            if not isinstance(self.volume, Sequence) or isinstance(self.volume, str) or len(self.volume) != 2:
                raise SceneSpecError("volume", f"must be ((x0, y0, z0), (x1, y1, z1)) or None, got {self.volume!r}")
            low, high = _triple("volume", self.volume[0]), _triple("volume", self.volume[1])
            if not all(a < b for a, b in zip(low, high)):
                raise SceneSpecError("volume", f"must have low < high on every axis, got {low} … {high}")
            object.__setattr__(self, "volume", (low, high))
        if self.clearance is not None:
            if not _number(self.clearance) or self.clearance < 0:
                raise SceneSpecError("clearance", f"must be a finite number >= 0 (m) or None, got {self.clearance!r}")
            object.__setattr__(self, "clearance", float(self.clearance))
        if self.motion not in MOTIONS:
            raise SceneSpecError("motion", f"must be one of {list(MOTIONS)}, got {self.motion!r}")
        for name in ("speed", "amplitude", "frequency", "max_speed"):
            value = getattr(self, name)
            if not _number(value) or value <= 0:
                raise SceneSpecError(name, f"must be a finite number > 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.direction is not None:
            d = np.asarray(_triple("direction", self.direction))
            norm = float(np.linalg.norm(d))
            if norm < 1e-9:
                raise SceneSpecError("direction", f"must be a non-zero vector or None, got {self.direction!r}")
            object.__setattr__(self, "direction", tuple(float(v) for v in d / norm))
        if self.moving and self.peak_speed > self.max_speed:
            what = "speed" if self.motion == "constant" else "amplitude"
            formula = "speed" if self.motion == "constant" else "2π · frequency · amplitude"
            raise SceneSpecError(what, f"gives a peak speed {formula} = {self.peak_speed:.4g} m/s above max_speed = {self.max_speed:g} m/s")

    # ---- derived ---------------------------------------------------------------------------------
    @property
    def moving(self) -> bool:
        return self.motion != "static"

    @property
    def peak_speed(self) -> float:
        """The largest speed of a sphere (m/s): 0 static, ``speed``, or ``2π · frequency · amplitude``."""
        if self.motion == "constant":
            return self.speed
        if self.motion == "sinusoidal":
            return 2.0 * math.pi * self.frequency * self.amplitude
        return 0.0

    def radii(self) -> np.ndarray:
        """``[S]`` the slots' radii (m): one radius repeated, or a range drawn with ``radius_seed``."""
        if isinstance(self.radius, tuple):
            return np.random.default_rng(self.radius_seed).uniform(self.radius[0], self.radius[1], self.spheres)
        return np.full(self.spheres, self.radius)

    def volume_or(self, default: np.ndarray) -> np.ndarray:
        """``[2, 3]`` the spec's volume, or ``default``."""
        return np.asarray(default, dtype=np.float64) if self.volume is None else np.array(self.volume, dtype=np.float64)

    def clearance_or(self, default: float) -> float:
        return default if self.clearance is None else self.clearance

    def directions(self, rng: np.random.Generator) -> np.ndarray:
        """``[S, 3]`` unit directions of the spheres' motion: ``direction``, else drawn from ``rng`` (none drawn when static)."""
        if not self.moving:
            return np.zeros((self.spheres, 3))
        if self.direction is not None:
            return np.tile(np.asarray(self.direction), (self.spheres, 1))
        d = rng.normal(size=(self.spheres, 3))
        return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)

    def offsets(self, t: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Displacement and velocity ``[..., S, 3]`` of the spheres at times ``t [...]`` (s) from their centres,
        moving along ``directions [..., S, 3]`` (module docstring)."""
        t = np.asarray(t, dtype=np.float64)[..., None, None]
        if self.motion == "constant":
            return self.speed * t * directions, np.broadcast_to(self.speed * directions, np.broadcast_shapes(t.shape, directions.shape))
        if self.motion == "sinusoidal":
            omega = 2.0 * math.pi * self.frequency
            return self.amplitude * np.sin(omega * t) * directions, omega * self.amplitude * np.cos(omega * t) * directions
        zero = np.zeros(np.broadcast_shapes(t.shape, directions.shape))
        return zero, zero

    # ---- conversion ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """All fields, tuples as lists (JSON / OmegaConf friendly)."""
        out = asdict(self)
        for key in ("radius", "volume", "direction"):
            if isinstance(out[key], tuple):
                out[key] = json.loads(json.dumps(out[key]))
        return out

    def canonical(self) -> dict[str, Any]:
        """The fields that change the scene (a static spec drops its motion parameters; one radius drops its seed):
        equal scenes give equal dicts (cache keys)."""
        out = self.to_dict()
        if not isinstance(self.radius, tuple):
            out.pop("radius_seed")
        unused = {"static": ("speed", "amplitude", "frequency", "direction", "max_speed"), "constant": ("amplitude", "frequency")}
        unused["sinusoidal"] = ("speed",)
        for key in unused[self.motion]:
            out.pop(key)
        return out

    def key(self) -> str:
        """:meth:`canonical` as sorted JSON."""
        return json.dumps(self.canonical(), sort_keys=True)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> SceneSpec:
        """A spec from a mapping of fields (e.g. a config group); an unknown key raises :class:`SceneSpecError` naming it."""
        known = {f.name for f in fields(cls)}
        for key in values:
            if key not in known:
                raise SceneSpecError(str(key), f"is not a scene field; fields: {sorted(known)}")
        kwargs = dict(values)
        if isinstance(kwargs.get("radius"), list):
            kwargs["radius"] = tuple(kwargs["radius"])
        return cls(**kwargs)


#: The paper's evaluation scene: "two spherical obstacles with a radius of 5 cm", static, the tasks' own rules.
PAPER_SCENE = SceneSpec()


def resolve_scene(scene: SceneSpec | Mapping[str, Any] | None) -> SceneSpec:
    """``scene`` as a :class:`SceneSpec` (``None``: :data:`PAPER_SCENE`; a mapping: :meth:`SceneSpec.from_dict`)."""
    if scene is None:
        return PAPER_SCENE
    if isinstance(scene, SceneSpec):
        return scene
    if isinstance(scene, Mapping):
        return SceneSpec.from_dict(scene)
    raise TypeError(f"'scene' must be a SceneSpec, a mapping of its fields or None, got {type(scene).__name__}")
