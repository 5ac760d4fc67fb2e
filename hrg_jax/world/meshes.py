"""User meshes of the scene world: OBJ/STL/PLY files and object folders (YCB, EGAD) read as
unions of convex parts that MuJoCo and MJX collide (convex meshes of <= 32 vertices): an OBJ's
own convex groups as they are, else a convex decomposition (CoACD or connected components),
cached; and the library of a folder (SceneConfig.mesh_dir) the "mesh:<name>" kinds draw from.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from hrg_jax.world.geometry import MAX_VERTICES, convex_part, hull_planes
from hrg_jax.world.scene_config import SceneConfig

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")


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
    """_decompose, its pieces kept on disk beside JAX's compilation cache (CoACD takes seconds
    a mesh), keyed by the mesh's vertices and faces and the method; no cache without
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
