"""Irregular objects of the scene world: procedural kinds and user meshes, all unions of
convex parts that MuJoCo and MJX collide (boxes and convex meshes of <= 32 vertices).

Every builder returns (size, parts, height) in the object frame: z = 0 is the table top,
the object's lowest point lies on it and each object rests on a flat base (or on several),
so it stays put when dropped. Kinds (config.IRREGULAR_KINDS):

- blob: a superellipsoid (rounded box to ellipsoid) with a flat base, one convex mesh
- rock: the convex hull of random points over a random flat base, one convex mesh
- rock_cluster: 2-4 overlapping rocks in a chain, a non-convex union of hulls
- extrusion: a random star-shaped polygon extruded, split into convex prisms
- mug: a (slightly tapered) hollow cup of wall segments on a base, a C handle of boxes
- bowl: a wide, shallow, slightly flared hollow bowl
- pan: a shallow dish with a long box handle at rim height
- U: a U-shaped channel of three boxes
- tool (config.EXTRA_KINDS: not in "all", drawn only when named): a flat hand tool, a thin
  bar ending in two rings (scissors), one ring (a wrench) or a V of two arms (a clamp)
- mesh:<name>: a mesh of meshes.load_mesh_library(SceneConfig.mesh_dir): its OBJ's convex
  groups as they are, else convex-decomposed (hrg_jax.world.meshes)
"""
from __future__ import annotations

import numpy as np

from hrg_jax.world.geometry import Part, convex_part, prism_vertices
from hrg_jax.world.meshes import mesh_asset
from hrg_jax.world.scene_config import SceneConfig



def _prism(poly_xy: np.ndarray, z0: float, z1: float) -> Part:
    """A vertical convex prism over a convex polygon (<= 16 corners)."""
    return convex_part(prism_vertices(np.asarray(poly_xy), z0, z1))


def _spow(x: np.ndarray, e: float) -> np.ndarray:
    """Signed power (superquadric exponent)."""
    return np.sign(x) * np.abs(x) ** e


def _blob(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (semi-axis x, semi-axis y, height, vertical exponent, horizontal exponent)."""
    ax, ay = rng.uniform(*c.irregular_half_size, 2)
    h = rng.uniform(*c.irregular_height)
    e1, e2 = rng.uniform(0.3, 1.0, 2)
    cut = rng.uniform(0.25, 0.4) * np.pi            # the flat base: the surface below is cut off
    lon = 2 * np.pi * (np.arange(7) + rng.uniform()) / 7
    lat = np.array([-cut, 0.0, 0.2 * np.pi, 0.4 * np.pi])
    E, W = np.meshgrid(lat, lon, indexing="ij")
    x, y = _spow(np.cos(E), e1) * _spow(np.cos(W), e2), _spow(np.cos(E), e1) * _spow(np.sin(W), e2)
    z = _spow(np.sin(E), e1)
    pts = np.c_[np.r_[ax * x.ravel(), 0.0], np.r_[ay * y.ravel(), 0.0], np.r_[z.ravel(), 1.0]]
    pts[:, 2] = (pts[:, 2] - pts[:, 2].min()) / (1.0 - pts[:, 2].min()) * h
    return (ax, ay, h, e1, e2), (convex_part(pts),), h


def _rock_points(rng: np.random.Generator, rx: float, ry: float, h: float) -> np.ndarray:
    """Random points of a rock: a flat base polygon on z = 0, a band of steep sides, a top."""
    def ring(n: int, rad: tuple[float, float], z: tuple[float, float]) -> np.ndarray:
        ang = 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n  # all round: stable
        r = rng.uniform(*rad, n)
        return np.c_[rx * r * np.cos(ang), ry * r * np.sin(ang), h * rng.uniform(*z, n)]

    return np.concatenate([ring(int(rng.integers(4, 7)), (0.7, 1.0), (0.0, 0.0)),
                           ring(int(rng.integers(6, 11)), (0.85, 1.05), (0.2, 0.8)),
                           ring(int(rng.integers(3, 7)), (0.0, 0.7), (0.85, 1.0)),
                           [[0.0, 0.0, h]]])


def _rock(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (half extent x, half extent y, height) of the sampling ellipsoid."""
    rx, ry = rng.uniform(*c.irregular_half_size, 2)
    h = rng.uniform(*c.irregular_height)
    part = convex_part(_rock_points(rng, rx, ry, h))
    return (rx, ry, h), (part,), float(part.vertices[:, 2].max())


def _rock_cluster(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (number of rocks,): 2-4 smaller rocks, each overlapping the previous one."""
    n = int(rng.integers(2, 5))
    lo, hi = c.irregular_half_size
    pts, at, r_prev = [], np.zeros(2), 0.0
    for k in range(n):
        rx, ry = rng.uniform(0.6 * lo, 0.6 * hi, 2)
        h = rng.uniform(*c.irregular_height)
        if k:
            ang = rng.uniform(0, 2 * np.pi)
            at = at + 0.7 * (r_prev + min(rx, ry)) * np.array([np.cos(ang), np.sin(ang)])
        r_prev = min(rx, ry)
        pts.append(_rock_points(rng, rx, ry, h) + np.r_[at, 0.0])
    mid = (np.min([p[:, :2].min(0) for p in pts], 0) + np.max([p[:, :2].max(0) for p in pts], 0)) / 2
    parts = tuple(convex_part(p - np.r_[mid, 0.0]) for p in pts)
    return (float(n),), parts, float(max(p.vertices[:, 2].max() for p in parts))


def _convex_fan(poly: np.ndarray) -> list[np.ndarray]:
    """Split a CCW polygon star-shaped about the origin into convex pieces: the origin plus
    runs of consecutive corners, each run as long as it stays convex (<= 15 corners)."""
    def convex(pp: np.ndarray) -> bool:
        e = np.roll(pp, -1, 0) - pp
        f = np.roll(e, -1, 0)
        return bool(np.all(e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0] > 1e-12))

    n, ring, origin = len(poly), np.r_[poly, poly[:1]], np.zeros((1, 2))
    pieces, i = [], 0
    while i < n:
        j = i + 1
        while j < n and j - i < 14 and convex(np.r_[origin, ring[i:j + 2]]):
            j += 1
        pieces.append(np.r_[origin, ring[i:j + 1]])
        i = j
    return pieces


def _extrusion(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (corners, outer radius, height): a star polygon extruded, as convex prisms."""
    n = int(rng.integers(6, 11))
    r = rng.uniform(*c.irregular_half_size) * 1.2
    ang = 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    rad = r * rng.uniform(0.45, 1.0, n)
    poly = np.c_[rad * np.cos(ang), rad * np.sin(ang)]
    h = rng.uniform(c.irregular_height[0], 0.7 * c.irregular_height[1])
    parts = tuple(_prism(p, 0.0, h) for p in _convex_fan(poly))
    return (float(n), r, h), parts, h


def _ring(n: int, r0: float, r1: float, thick: float, z0: float, z1: float, phase: float) -> tuple:
    """Wall segments of a hollow n-gon frustum: outer radius r0 at z0 to r1 at z1."""
    ang = phase + 2 * np.pi * np.arange(n + 1) / n
    parts = []
    for k in range(n):
        pts = [(rr * np.cos(a), rr * np.sin(a), z) for z, ro in ((z0, r0), (z1, r1))
               for rr in (ro, ro - thick) for a in ang[k:k + 2]]
        parts.append(convex_part(np.array(pts)))
    return tuple(parts)


def _container(n: int, r: float, r_top: float, h: float, wall: float) -> tuple[Part, ...]:
    """A flat n-gon base plus tapered walls: the parts of mugs, bowls and pans."""
    ang = 2 * np.pi * np.arange(n) / n
    base = _prism(r * np.c_[np.cos(ang), np.sin(ang)], 0.0, wall)
    r_base_top = r + (r_top - r) * wall / h
    return (base,) + _ring(n, r_base_top, r_top, wall, wall, h, 0.0)


def _mug(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (base radius, top radius, height, wall, handle gap)."""
    r = rng.uniform(*c.container_radius)
    r_top = r * rng.uniform(1.0, 1.2)
    h = rng.uniform(max(0.05, c.irregular_height[0]), max(0.05, 1.4 * c.irregular_height[1]))
    wall = rng.uniform(*c.wall_thickness)
    gap, t, w = rng.uniform(0.015, 0.03), rng.uniform(0.006, 0.01), rng.uniform(0.008, 0.015)
    z_lo, z_hi = h * rng.uniform(0.15, 0.3), h * rng.uniform(0.7, 0.85)
    rad = lambda z: r + (r_top - r) * z / h  # noqa: E731
    x_out = max(rad(z_lo), rad(z_hi)) + gap
    handle = tuple(Part("box", ((x_out - rad(z) + wall) / 2, w / 2, t / 2),
                               ((x_out + rad(z) - wall) / 2, 0.0, z)) for z in (z_lo, z_hi))
    handle += (Part("box", (t / 2, w / 2, (z_hi - z_lo + t) / 2), (x_out + t / 2, 0.0, (z_lo + z_hi) / 2)),)
    return (r, r_top, h, wall, gap), _container(10, r, r_top, h, wall) + handle, h


def _bowl(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (base radius, top radius, height, wall)."""
    r = rng.uniform(*c.container_radius)
    r_top, h = r * rng.uniform(1.0, 1.15), rng.uniform(0.025, 0.05)
    wall = rng.uniform(*c.wall_thickness)
    return (r, r_top, h, wall), _container(12, r, r_top, h, wall), h


def _pan(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (base radius, top radius, height, wall, handle length)."""
    r = rng.uniform(*c.container_radius)
    r_top, h = r * rng.uniform(1.05, 1.2), rng.uniform(0.02, 0.035)
    wall = rng.uniform(*c.wall_thickness)
    length, t, w = rng.uniform(0.05, 0.09), rng.uniform(0.008, 0.015), rng.uniform(0.015, 0.025)
    handle = Part("box", ((length + wall) / 2, w / 2, t / 2),
                         (r_top - wall + (length + wall) / 2, 0.0, h - t / 2))
    return (r, r_top, h, wall, length), _container(10, r, r_top, h, wall) + (handle,), h


def _u(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (width along x, arm length along y, thickness, height): arms at +-x toward +y."""
    t, hz = rng.uniform(*c.thickness), rng.uniform(*c.half_height)
    a1, a2 = 2 * rng.uniform(*c.irregular_half_size), 2 * rng.uniform(*c.irregular_half_size)
    a1, a2 = max(a1, 2 * t + 0.02), max(a2, 2 * t)
    bar = Part("box", (a1 / 2, t / 2, hz), (0.0, t / 2 - a2 / 2, hz))
    arms = tuple(Part("box", (t / 2, a2 / 2, hz), (s * (a1 / 2 - t / 2), 0.0, hz)) for s in (-1, 1))
    return (a1, a2, t, 2 * hz), (bar,) + arms, 2 * hz


def _moved(parts: tuple[Part, ...], dx: float, dy: float) -> tuple[Part, ...]:
    """Convex mesh parts translated by (dx, dy) in the object frame."""
    return tuple(Part("mesh", (), p.pos, vertices=p.vertices + [dx, dy, 0.0]) for p in parts)


def _bar(x0: float, y0: float, x1: float, y1: float, width: float, h: float) -> Part:
    """A flat bar of ``width`` from (x0, y0) to (x1, y1), ``h`` tall, as one convex prism."""
    d = np.array([x1 - x0, y1 - y0])
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d) * width / 2
    a, b = np.array([x0, y0]), np.array([x1, y1])
    return _prism(np.array([a - n, b - n, b + n, a + n]), 0.0, h)


def _tool(rng: np.random.Generator, c: SceneConfig) -> tuple:
    """size = (variant, bar length, bar width, height): a flat hand tool lying on the table,
    1.2-2.5 cm tall: a long thin bar (a blade or a handle) ending in two rings side by side
    (variant 0, scissors), one ring (1, a wrench's eye) or a V of two arms (2, a clamp). Its
    narrow parts are what a hand can take: the whole tool is wider than the open hand or
    nearly so, and the rings' holes leave nothing between the fingers."""
    h = rng.uniform(0.012, 0.025)
    length, w = rng.uniform(0.07, 0.12), rng.uniform(0.008, 0.018)
    variant = int(rng.integers(0, 3))
    parts: tuple[Part, ...] = (_bar(0.0, 0.0, length, 0.0, w, h),)
    if variant in (0, 1):  # rings of hexagonal wall segments at the bar's -x end
        r, t = rng.uniform(0.014, 0.022), rng.uniform(0.004, 0.007)
        ys = (-(r - t / 2), r - t / 2) if variant == 0 else (0.0,)
        for y in ys:
            parts += _moved(_ring(6, r, r, t, 0.0, h, 0.0), -r + t / 2, y)
    else:  # two arms from the bar's end, spread 40-80 degrees
        arm, spread = rng.uniform(0.04, 0.07), np.radians(rng.uniform(20.0, 40.0))
        parts += tuple(_bar(0.0, 0.0, -arm * np.cos(spread), s * arm * np.sin(spread), w, h) for s in (-1, 1))
    pts = np.concatenate([p.vertices for p in parts])
    mid = (pts[:, :2].min(0) + pts[:, :2].max(0)) / 2  # the footprint's centre at the origin
    return (float(variant), length, w, h), _moved(parts, -mid[0], -mid[1]), h


BUILDERS = {"blob": _blob, "rock": _rock, "rock_cluster": _rock_cluster, "extrusion": _extrusion,
            "mug": _mug, "bowl": _bowl, "pan": _pan, "U": _u, "tool": _tool}


def make_irregular(kind: str, rng: np.random.Generator, c: SceneConfig) -> tuple:
    """Random (size, parts, height) of an irregular kind or of 'mesh:<name>' (size = (scale,))."""
    if kind in BUILDERS:
        return BUILDERS[kind](rng, c)
    name = kind.split(":", 1)[1]
    try:
        asset = mesh_asset(c, name)
    except ValueError as e:
        raise ValueError(f"kind {kind!r}: {e}") from None
    # mesh_size None: the file's own size (object folders are in metres)
    scale = asset.size if c.mesh_size is None else float(rng.uniform(*c.mesh_size))
    parts = tuple(Part("mesh", (), (0.0, 0.0, 0.0), vertices=v * scale) for v in asset.parts)
    return (scale,), parts, float(max(p.vertices[:, 2].max() for p in parts))
