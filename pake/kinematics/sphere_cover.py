"""Spheres that stand in for a box or a cylinder in the batched arm–body check.

Sphere vs box, cylinder or sphere is exact and a few operations in a batch; box or cylinder vs
box is not. So each arm primitive becomes a shell of equal spheres of radius r ≤ ``max_radius``
whose centres lie on a grid over the core (the shape shrunk by r), at most ``spacing`` apart:
that raw union lies inside the shape. Its widest gap to the shape's surface (at corners, rims
and between neighbouring spheres) is measured on a dense sample of that surface, and the radii
are then grown by half of it, so the union is within ± ``tolerance`` of the shape everywhere.

Only the shell is kept: a body primitive can only meet an arm primitive through its surface
(body primitives are far larger than an arm primitive's interior gaps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pake.errors import PakeError

EPS = 1e-9  # [m] below this a core extent is zero: one layer of centres
MIN_RING = 3  # centres on the smallest ring that still surrounds the axis
SURFACE_SAMPLES = 24  # per face edge / per rim: enough to find the gaps of grids ≥ 1 mm apart


@dataclass(frozen=True)
class SphereSet:
    """Spheres in the shape's frame whose union is within ± ``tolerance`` [m] of the shape."""

    centres: np.ndarray  # (K, 3)
    radii: np.ndarray  # (K,)
    tolerance: float

    def __len__(self) -> int:
        return len(self.radii)


def _axis_nodes(half: float, spacing: float) -> np.ndarray:
    """Centres from -half to half at most ``spacing`` apart (one at 0 when half is ~0)."""
    if half <= EPS:
        return np.zeros(1)
    return np.linspace(-half, half, math.ceil(2 * half / spacing) + 1)


def _ring(radius: float, z: float, spacing: float, phase: float = 0.0) -> np.ndarray:
    if radius <= EPS:
        return np.array([[0.0, 0.0, z]])
    n = max(MIN_RING, math.ceil(2 * math.pi * radius / spacing))
    t = phase + np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.stack((radius * np.cos(t), radius * np.sin(t), np.full(n, z)), axis=1)


def _disc(radius: float, z: float, spacing: float) -> np.ndarray:
    """Concentric rings filling a disc of centres (the end layers of a cylinder)."""
    n = 1 if radius <= EPS else math.ceil(radius / spacing) + 1
    return np.concatenate([_ring(a, z, spacing) for a in np.linspace(radius, 0.0, n)])


def _box_core(half: np.ndarray, r: float, spacing: float) -> np.ndarray:
    axes = [_axis_nodes(h - r, spacing) for h in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    index = np.stack(np.meshgrid(*(np.arange(len(a)) for a in axes), indexing="ij"), axis=-1).reshape(-1, 3)
    last = np.array([len(a) - 1 for a in axes])
    return grid[np.any((index == 0) | (index == last), axis=1)]  # the shell of the grid


def _box_surface(half: np.ndarray) -> np.ndarray:
    u = np.linspace(-1.0, 1.0, SURFACE_SAMPLES)
    a, b = (g.ravel() for g in np.meshgrid(u, u, indexing="ij"))
    faces = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        for sign in (-1.0, 1.0):
            f = np.empty((len(a), 3))
            f[:, k], f[:, i], f[:, j] = sign, a, b
            faces.append(f * half)
    return np.concatenate(faces)


def _cylinder_core(radius: float, half: float, r: float, spacing: float) -> np.ndarray:
    zs = _axis_nodes(half - r, spacing)
    rho = radius - r
    layers = [_disc(rho, z, spacing) if k in (0, len(zs) - 1) else _ring(rho, z, spacing) for k, z in enumerate(zs)]
    return np.concatenate(layers)


def _cylinder_surface(radius: float, half: float) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, 4 * SURFACE_SAMPLES, endpoint=False)
    zs = np.linspace(-half, half, SURFACE_SAMPLES)
    side = np.stack(np.broadcast_arrays(radius * np.cos(t)[:, None], radius * np.sin(t)[:, None], zs), -1)
    rs = np.linspace(0.0, radius, SURFACE_SAMPLES)
    cap = np.stack(np.broadcast_arrays(rs[None] * np.cos(t)[:, None], rs[None] * np.sin(t)[:, None], half), -1)
    cap = cap.reshape(-1, 3)
    return np.concatenate((side.reshape(-1, 3), cap, cap * np.array([1.0, 1.0, -1.0])))


def _grown(centres: np.ndarray, r: float, surface: np.ndarray) -> SphereSet:
    """Grow the raw radius r by half the widest gap between the raw union and the surface."""
    gap = np.linalg.norm(surface[:, None, :] - centres[None, :, :], axis=-1).min(axis=1) - r
    tol = 0.5 * float(max(gap.max(), 0.0))
    return SphereSet(centres, np.full(len(centres), r + tol), tol)


def cover(kind: str, dims: tuple[float, ...], max_radius: float, spacing: float) -> SphereSet:
    """Spheres for a URDF primitive (``box`` sizes, ``cylinder`` (radius, length) along z, ``sphere``)."""
    if not (max_radius > 0 and spacing > 0):
        raise PakeError(f"sphere cover: max_radius={max_radius} and spacing={spacing} must be positive")
    if kind == "sphere":
        return SphereSet(np.zeros((1, 3)), np.array([dims[0]], dtype=np.float64), 0.0)
    if kind == "box":
        half = 0.5 * np.asarray(dims, dtype=np.float64)
        r = min(float(half.min()), max_radius)
        return _grown(_box_core(half, r, spacing), r, _box_surface(half))
    if kind == "cylinder":
        radius, half_length = float(dims[0]), 0.5 * float(dims[1])
        r = min(radius, half_length, max_radius)
        return _grown(_cylinder_core(radius, half_length, r, spacing), r, _cylinder_surface(radius, half_length))
    raise PakeError(f"sphere cover: no cover for a {kind!r} (box, cylinder and sphere only)")
