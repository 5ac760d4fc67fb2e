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
- mesh:<name>: a mesh of shapes.load_mesh_library(SceneConfig.mesh_dir): its OBJ's convex groups
  as they are, else convex-decomposed
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from hrg_jax.world.scene_config import SceneConfig
from hrg_jax.world.geometry import MAX_VERTICES, Part, convex_part, hull_planes, prism_vertices

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")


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


BUILDERS = {"blob": _blob, "rock": _rock, "rock_cluster": _rock_cluster, "extrusion": _extrusion,
            "mug": _mug, "bowl": _bowl, "pan": _pan, "U": _u}


@dataclass(frozen=True)
class MeshAsset:
    """A user mesh as convex parts: vertices [V<=32, 3] each, resting on z = 0, xy-centred,
    the longest bounding-box side 1 (scaled per object by SceneConfig.mesh_size, or by `size`
    for the file's own size when mesh_size is None).

    size: the longest bounding-box side in the file's units (metres for object folders);
    mass (kg) and friction: from an object folder's URDF, else None; convex: "file" when the
    file's OBJ groups were convex and used as they are, else the decomposition method."""

    name: str
    path: str
    parts: tuple[np.ndarray, ...]
    size: float = 1.0
    mass: float | None = None
    friction: float | None = None
    convex: str = "decomposed"


def _decompose(mesh, method: str, max_parts: int) -> list[np.ndarray]:
    """Convex pieces (vertex arrays) of a trimesh: CoACD, or one hull per connected component."""
    if method in ("auto", "coacd"):
        try:
            import coacd
        except ImportError:
            if method == "coacd":
                raise ImportError("method='coacd' needs the coacd package (pip install coacd)") from None
        else:
            coacd.set_log_level("error")
            out = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
                                  max_convex_hull=max_parts, seed=0)
            return [np.asarray(v) for v, _ in out]
    elif method != "components":
        raise ValueError(f"method must be 'auto', 'coacd' or 'components', got {method!r}")
    comps = sorted(mesh.split(only_watertight=False), key=lambda m: -m.convex_hull.volume)
    pieces = [np.asarray(m.vertices) for m in comps[:max_parts - 1]]
    if len(comps) >= max_parts:  # the smallest components share one hull
        pieces.append(np.concatenate([np.asarray(m.vertices) for m in comps[max_parts - 1:]]))
    return pieces


def _cached_decompose(mesh, method: str, max_parts: int) -> list[np.ndarray]:
    """_decompose, its pieces kept on disk beside JAX's compilation cache (CoACD takes ~20 s a
    mesh here), keyed by the mesh's vertices and faces and the method; no cache without
    $JAX_COMPILATION_CACHE_DIR."""
    import hashlib
    import os

    root = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if not root:
        return _decompose(mesh, method, max_parts)
    h = hashlib.sha256(f"{method}:{max_parts}".encode())
    h.update(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    path = Path(root).parent / "meshes" / f"{h.hexdigest()[:32]}.npz"
    if path.is_file():
        with np.load(path) as z:
            return [z[k] for k in sorted(z.files, key=int)]
    pieces = _decompose(mesh, method, max_parts)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, **{str(i): p for i, p in enumerate(pieces)})
    tmp.replace(path)  # atomic: a killed run leaves no half-written file
    return pieces


def obj_groups(path: str | Path) -> list[np.ndarray]:
    """Vertices [N, 3] of each ``o``/``g`` group of an OBJ file (those its faces use), in file
    order (a file without groups is one)."""
    verts: list[list[float]] = []
    groups: list[set[int]] = []
    with open(path, errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            tok = line.split()
            if not tok:
                continue
            if tok[0] == "v":
                try:
                    verts.append([float(t) for t in tok[1:4]])
                except ValueError:
                    raise ValueError(f"{path}:{lineno}: a vertex needs three numbers, got {line.strip()!r}") from None
            elif tok[0] in ("o", "g"):
                if not groups or groups[-1]:
                    groups.append(set())
            elif tok[0] == "f":
                if not groups:
                    groups.append(set())
                for t in tok[1:]:
                    i = int(t.split("/")[0])
                    groups[-1].add(i - 1 if i > 0 else len(verts) + i)
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    return [v[sorted(g)] for g in groups if g]


def is_convex(points: np.ndarray, tol: float = 1e-3) -> bool:
    """Whether every point lies within tol (relative to the extent) of its convex hull's surface."""
    from scipy.spatial import QhullError

    try:
        normals, offsets = hull_planes(points)
    except (QhullError, ValueError):
        return False
    depth = (offsets - points @ normals.T).min(axis=1)  # distance inside the nearest face
    return bool(np.all(depth <= tol * np.ptp(points, axis=0).max()))


def load_mesh(path: str | Path, name: str | None = None, *, max_parts: int = 8,
              method: str = "auto", up: str = "z", max_vertices: int = MAX_VERTICES,
              scale: tuple[float, float, float] = (1.0, 1.0, 1.0), mass: float | None = None,
              friction: float | None = None) -> MeshAsset:
    """One mesh file (OBJ, STL, PLY, OFF, GLB) as a MeshAsset of convex parts.

    An OBJ whose groups (``o`` lines) are each convex, as V-HACD writes them, keeps its
    groups as the parts (any number); otherwise the mesh is decomposed into <= max_parts.
    scale multiplies the file's coordinates per axis (a URDF's mesh scale)."""
    import trimesh
    from scipy.spatial import QhullError

    path = Path(path)
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as e:  # trimesh raises many types on unreadable files
        raise ValueError(f"{path}: cannot read as a mesh ({type(e).__name__}: {e})") from e
    v = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if len(v) < 4 or len(getattr(mesh, "faces", ())) == 0:
        raise ValueError(f"{path}: no triangles (a mesh needs faces and at least 4 vertices)")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{path}: non-finite vertex coordinates")
    if up not in ("z", "y"):
        raise ValueError(f"up must be 'z' or 'y', got {up!r}")

    def orient(x: np.ndarray) -> np.ndarray:  # scale, then y-up files (many OBJ exports): y onto z
        x = np.asarray(x, dtype=np.float64) * np.asarray(scale, dtype=np.float64)
        return x[:, [0, 2, 1]] * np.array([1.0, -1.0, 1.0]) if up == "y" else x

    mesh.vertices = orient(v)
    extent = np.ptp(np.asarray(mesh.vertices), axis=0)
    if extent.max() <= 0 or np.sort(extent)[1] <= 1e-9 * extent.max():
        raise ValueError(f"{path}: degenerate mesh (flat or a line; extents {extent.tolist()})")
    groups = [orient(g) for g in obj_groups(path)] if path.suffix.lower() == ".obj" else []
    convex = "file" if groups and all(is_convex(g) for g in groups) else method
    pieces = groups if convex == "file" else _cached_decompose(mesh, method, max_parts)
    parts = []
    for piece in pieces:
        try:
            parts.append(convex_part(piece, max_vertices).vertices)
        except (QhullError, ValueError):
            continue  # a flat sliver piece has no volume: skip it
    if not parts:
        raise ValueError(f"{path}: no convex part with volume after decomposition")
    allv = np.concatenate(parts)
    lo, hi = allv.min(0), allv.max(0)
    size = float((hi - lo).max())
    shift = np.r_[(lo[:2] + hi[:2]) / 2, lo[2]]
    return MeshAsset(name or path.stem, str(path), tuple((p - shift) / size for p in parts), size, mass,
                     friction, convex)


def _urdf_float(el, path: Path, what: str) -> float | None:
    """The float value="..." of a URDF element, or None if absent; a clear error if malformed."""
    if el is None or el.get("value") is None:
        return None
    try:
        return float(el.get("value"))
    except ValueError:
        raise ValueError(f"{path}: {what} value {el.get('value')!r} is not a number") from None


def load_object(folder: str | Path, name: str | None = None, **kw) -> MeshAsset:
    """An object folder (the layout of PyBullet's YCB objects): a URDF whose link names its
    collision mesh (with scale) and gives mass and lateral friction; coordinates in metres."""
    import xml.etree.ElementTree as ET

    folder = Path(folder)
    urdfs = sorted(folder.glob("*.urdf"))
    if not urdfs:
        raise ValueError(f"{folder}: no .urdf file (an object folder holds model.urdf beside its mesh)")
    path = urdfs[0]
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"{path}: not valid URDF XML ({e})") from None
    mesh_el = root.find(".//collision/geometry/mesh")
    if mesh_el is None or not mesh_el.get("filename"):
        raise ValueError(f"{path}: no <collision><geometry><mesh filename=...> element")
    mass = _urdf_float(root.find(".//inertial/mass"), path, "mass")
    friction = _urdf_float(root.find(".//contact/lateral_friction"), path, "lateral_friction")
    if mass is not None and not mass > 0:
        raise ValueError(f"{path}: mass {mass} must be > 0 kg")
    mesh_file = folder / mesh_el.get("filename").replace("package://", "")
    if not mesh_file.is_file():
        raise ValueError(f"{path}: collision mesh {mesh_el.get('filename')!r} not found in {folder}")
    try:
        scale = tuple(float(x) for x in (mesh_el.get("scale") or "1 1 1").split())
        assert len(scale) == 3
    except (ValueError, AssertionError):
        raise ValueError(f"{path}: mesh scale {mesh_el.get('scale')!r} is not three numbers") from None
    return load_mesh(mesh_file, name or folder.name, scale=scale, mass=mass, friction=friction, **kw)


def load_mesh_library(directory: str | Path, *, max_parts: int = 8, method: str = "auto",
                      up: str = "z") -> tuple[MeshAsset, ...]:
    """Every object under directory, sorted by name: each folder with a URDF (load_object) is
    one object named by its path relative to directory; every other mesh file is one, named by
    its path without the suffix ("002_master_chef_can/google_16k/textured")."""
    root = Path(directory)
    if not root.is_dir():
        raise ValueError(f"mesh directory {root} does not exist")
    objects = sorted({p.parent for p in root.rglob("*.urdf")})
    inside = lambda f: any(o == f.parent or o in f.parents for o in objects)  # noqa: E731
    files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES
                   and not inside(p))
    if not files and not objects:
        raise ValueError(f"{root}: no mesh files ({', '.join(MESH_SUFFIXES)}) or object folders (URDF)")
    kw = dict(max_parts=max_parts, method=method, up=up)
    assets = [load_object(o, o.relative_to(root).as_posix() if o != root else o.name, **kw) for o in objects]
    assets += [load_mesh(f, f.relative_to(root).with_suffix("").as_posix(), **kw) for f in files]
    return tuple(sorted(assets, key=lambda a: a.name))


@lru_cache(maxsize=4)
def _library(directory: str, max_parts: int) -> dict[str, MeshAsset]:
    """The mesh library of a SceneConfig, loaded once per process."""
    return {a.name: a for a in load_mesh_library(directory, max_parts=max_parts)}


def library_names(c: SceneConfig) -> tuple[str, ...]:
    """Names of the meshes of c.mesh_dir, sorted (the kinds 'mesh:<name>')."""
    if not c.mesh_dir:
        raise ValueError("kind 'mesh' needs SceneConfig.mesh_dir (a folder of OBJ/STL meshes)")
    return tuple(sorted(_library(str(c.mesh_dir), c.mesh_max_parts)))


def mesh_asset(c: SceneConfig, name: str) -> MeshAsset:
    """The mesh `name` of c.mesh_dir's library (its parts, size, mass and friction)."""
    lib = _library(str(c.mesh_dir), c.mesh_max_parts) if c.mesh_dir else {}
    if name not in lib:
        raise ValueError(f"no mesh {name!r} in SceneConfig.mesh_dir={c.mesh_dir!r}")
    return lib[name]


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
