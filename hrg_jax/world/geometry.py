"""Geometry of convex parts: the bottom layer of the scene world.

A ``Part`` is one convex geom that MuJoCo and MJX collide (box, sphere, capsule, or a convex
mesh of at most MAX_VERTICES vertices) in its object's frame. This module holds what every
layer above needs of parts: quaternions, convex hulls and their face planes, extents, inside
tests, boundary points and footprints. Numpy only; no random draws.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

MAX_VERTICES = 32  # per convex mesh part: what MJX collides


@dataclass(frozen=True)
class Part:
    """One convex geom of an object, in the object's frame."""

    type: str                  # "box" | "sphere" | "capsule" | "mesh"
    size: tuple[float, ...]    # MuJoCo geom size (box half sizes; radius[, half length])
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    vertices: np.ndarray | None = None  # [V, 3] (mesh only, part frame), V <= 32

    def __eq__(self, other: object) -> bool:
        """Field-wise equality, vertex arrays compared by value."""
        if not isinstance(other, Part):
            return NotImplemented
        same_v = (self.vertices is None and other.vertices is None) or (
            self.vertices is not None and other.vertices is not None
            and np.array_equal(self.vertices, other.vertices))
        fields = lambda q: (q.type, q.size, q.pos, q.quat)  # noqa: E731
        return fields(self) == fields(other) and same_v

    __hash__ = None  # mutable vertex arrays: not hashable


def quat_to_mat(q) -> np.ndarray:
    """Rotation matrix of a MuJoCo quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quat_y90() -> tuple[float, float, float, float]:
    """Quaternion turning a part's z axis onto its x axis (capsules lying along x)."""
    return (float(np.sqrt(0.5)), 0.0, float(np.sqrt(0.5)), 0.0)


def wrap_half_pi(a: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi/2, pi/2) (grasps are symmetric under a half turn)."""
    return (a + np.pi / 2) % np.pi - np.pi / 2


def prism_vertices(poly_xy: np.ndarray, z0: float, z1: float) -> np.ndarray:
    """Vertices [2V, 3] of a vertical prism over a convex polygon."""
    n = len(poly_xy)
    return np.concatenate([np.c_[poly_xy, np.full(n, z0)], np.c_[poly_xy, np.full(n, z1)]])


def convex_part(points: np.ndarray, max_vertices: int = MAX_VERTICES) -> Part:
    """A convex mesh part: the hull of points [N,3], decimated to <= max_vertices vertices."""
    v = np.asarray(points, dtype=np.float64)
    v = v[ConvexHull(v).vertices]
    if len(v) > max_vertices:  # farthest-point subset of the hull's vertices, lowest first
        keep = [int(np.argmin(v[:, 2]))]
        dist = np.linalg.norm(v - v[keep[0]], axis=1)
        while len(keep) < max_vertices:
            keep.append(int(np.argmax(dist)))
            dist = np.minimum(dist, np.linalg.norm(v - v[keep[-1]], axis=1))
        v = v[np.sort(keep)]
        v = v[ConvexHull(v).vertices]
    return Part("mesh", (), (0.0, 0.0, 0.0), vertices=v)


_HULL_CACHE: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}


def hull_planes(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward face planes (normals [F,3], offsets [F]) of the convex hull of a few vertices:
    inside where ``normals @ x <= offsets``; one plane per distinct facet (cached per vertex set)."""
    key = np.ascontiguousarray(v, dtype=np.float64).tobytes()
    if key not in _HULL_CACHE:
        if len(_HULL_CACHE) > 512:
            _HULL_CACHE.clear()
        eq = ConvexHull(np.asarray(v, dtype=np.float64)).equations  # rows (n, d): n @ x + d <= 0 inside
        eq = np.unique(np.round(eq, 12), axis=0)                      # coplanar triangles share one plane
        _HULL_CACHE[key] = (eq[:, :3], -eq[:, 3])
    return _HULL_CACHE[key]


def hull_mass(v: np.ndarray) -> tuple[float, np.ndarray]:
    """(volume, centroid [3]) of the convex hull of vertices v [N, 3] (MuJoCo's volume of a
    convex mesh): tetrahedra from the mean vertex to each hull triangle."""
    v = np.asarray(v, dtype=np.float64)
    hull = ConvexHull(v)
    tet = v[hull.simplices]  # [F, 3, 3]
    c0 = v.mean(0)
    vol = np.abs(np.einsum("ij,ij->i", tet[:, 0] - c0, np.cross(tet[:, 1] - c0, tet[:, 2] - c0))) / 6
    return float(hull.volume), (vol[:, None] * (tet.sum(1) + c0) / 4).sum(0) / vol.sum()


def part_inside(part: Part, pts: np.ndarray) -> np.ndarray:
    """Whether points [P,3] given in the part's own frame lie inside it."""
    if part.type == "box":
        return np.all(np.abs(pts) <= np.asarray(part.size) + 1e-9, axis=1)
    if part.type == "sphere":
        return np.linalg.norm(pts, axis=1) <= part.size[0] + 1e-9
    if part.type == "capsule":
        r, hl = part.size
        nearest = np.c_[np.zeros((len(pts), 2)), np.clip(pts[:, 2], -hl, hl)]
        return np.linalg.norm(pts - nearest, axis=1) <= r + 1e-9
    normals, offsets = hull_planes(np.asarray(part.vertices))
    return np.all(pts @ normals.T <= offsets + 1e-9, axis=1)


def part_extent(part: Part) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lo, hi) of a part in its own frame."""
    if part.type == "box":
        return -np.asarray(part.size), np.asarray(part.size)
    if part.type == "sphere":
        return np.full(3, -part.size[0]), np.full(3, part.size[0])
    if part.type == "capsule":
        r, hl = part.size
        return np.array([-r, -r, -hl - r]), np.array([r, r, hl + r])
    v = np.asarray(part.vertices)
    return v.min(0), v.max(0)


def parts_bounds(parts: tuple[Part, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame axis-aligned bounds (lo, hi) of an object's parts."""
    los, his = [], []
    for p in parts:
        lo, hi = part_extent(p)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        w = corners @ quat_to_mat(p.quat).T + np.asarray(p.pos)
        los.append(w.min(0))
        his.append(w.max(0))
    return np.min(los, 0), np.max(his, 0)


def part_points(part: Part, spacing: float = 0.004) -> np.ndarray:
    """Points [P,3] on a part's boundary shell (object frame), at most ``spacing`` apart.

    A shell suffices for the jaw checks: every checked region is unbounded upwards, so it
    meets a solid only if it contains some of the solid's boundary.
    """
    lo, hi = part_extent(part)
    axes = [np.linspace(a, b, max(2, int(np.ceil((b - a) / spacing)) + 1)) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    inside = part_inside(part, grid.reshape(-1, 3)).reshape(grid.shape[:3])
    padded = np.pad(inside, 1, constant_values=False)
    interior = inside.copy()
    for ax in range(3):
        for sh in (-1, 1):
            interior &= np.roll(padded, sh, axis=ax)[1:-1, 1:-1, 1:-1]
    pts = grid[inside & ~interior]
    return pts @ quat_to_mat(part.quat).T + np.asarray(part.pos)


def footprint_radius(parts: tuple[Part, ...]) -> float:
    """Radius of a circle about the object origin containing every part's footprint."""
    radii = []
    for p in parts:
        if p.type == "mesh":
            radii.append(np.linalg.norm(np.asarray(p.vertices)[:, :2], axis=1).max())
        elif p.type == "box":
            radii.append(np.hypot(abs(p.pos[0]) + p.size[0], abs(p.pos[1]) + p.size[1]))
        else:  # sphere or capsule, its axis along x or z
            lying = p.type == "capsule" and abs(p.quat[0]) < 0.99
            reach = p.size[0] + (p.size[1] if lying else 0.0)
            radii.append(np.hypot(p.pos[0], p.pos[1]) + reach)
    return float(max(radii))
