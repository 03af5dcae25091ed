"""Control points: spheres along a robot's collision capsules.

A capsule of radius ``r`` around the segment ``a → b`` (length ``L``) is covered by ``n``
spheres centred on the segment at ``a + t (b − a)``, ``t = 0, 1/(n−1), …, 1``, all of radius
``sqrt(r² + (h/2)²)`` with ``h = L/(n−1)``: a surface point on the cylinder part lies at axial
distance ≤ h/2 and radial distance r from the nearest centre, and a point on a hemispherical cap
lies at distance r from an end centre.  ``n = max(2, ceil(L · density) + 1)``, so ``density``
(spheres per metre of capsule axis) bounds the spacing ``h ≤ 1/density``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class ControlPoints:
    """Spheres rigidly attached to robot links.

    Attributes:
        link_index: ``[P]`` index of the carrying link in the robot's moving-link list (0-based,
            link ``k`` is moved by joints ``0..k``).
        local_centers: ``[P, 3]`` sphere centres in the carrying link's body frame, metres.
        radii: ``[P]`` sphere radii, metres.
        geom_names: ``[P]`` name of the MuJoCo geom each sphere covers.
    """

    link_index: np.ndarray
    local_centers: np.ndarray
    radii: np.ndarray
    geom_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.link_index.shape[0])


def capsule_segments(model: mujoco.MjModel, body_ids: list[int]) -> list[tuple[int, str, np.ndarray, np.ndarray, float]]:
    """Capsule geoms of the given bodies as ``(body_position_in_list, geom_name, a, b, radius)``.

    ``a`` and ``b`` are the segment end points in the body frame (metres).
    """
    segments = []
    for slot, body_id in enumerate(body_ids):
        for geom_id in range(model.ngeom):
            if model.geom_bodyid[geom_id] != body_id or model.geom_type[geom_id] != mujoco.mjtGeom.mjGEOM_CAPSULE:
                continue
            radius, half_length = float(model.geom_size[geom_id, 0]), float(model.geom_size[geom_id, 1])
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[geom_id])
            axis = rot.reshape(3, 3)[:, 2]  # a capsule's axis is its geom frame's z
            centre = model.geom_pos[geom_id]
            segments.append((slot, model.geom(geom_id).name, centre - half_length * axis, centre + half_length * axis, radius))
    return segments


def control_points_from_capsules(model: mujoco.MjModel, body_ids: list[int], density: float = 20.0) -> ControlPoints:
    """Cover every capsule geom of ``body_ids`` with spheres (see module docstring).

    Args:
        model: compiled MuJoCo model.
        body_ids: MuJoCo body ids of the moving links, in chain order.
        density: spheres per metre of capsule axis (> 0); spacing ``h ≤ 1/density``.
    """
    if not density > 0 or not math.isfinite(density):
        raise ValueError(f"control point 'density' must be a positive finite number of spheres per metre, got {density!r}")
    links, centres, radii, names = [], [], [], []
    for slot, name, a, b, radius in capsule_segments(model, body_ids):
        length = float(np.linalg.norm(b - a))
        n = max(2, math.ceil(length * density) + 1)
        spacing = length / (n - 1)
        sphere_radius = math.sqrt(radius**2 + (spacing / 2) ** 2)
        for t in np.linspace(0.0, 1.0, n):
            links.append(slot)
            centres.append(a + t * (b - a))
            radii.append(sphere_radius)
            names.append(name)
    return ControlPoints(
        link_index=np.asarray(links, dtype=np.int64),
        local_centers=np.asarray(centres, dtype=np.float64).reshape(-1, 3),
        radii=np.asarray(radii, dtype=np.float64),
        geom_names=tuple(names),
    )
