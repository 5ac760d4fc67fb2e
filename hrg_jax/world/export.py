"""Built-in objects written out as mesh files: a folder of OBJ objects that `sim.sweep
--objects-dir` grasps like the YCB set, drawn from the scene world's own kinds by a seed.

Each object is one OBJ whose groups are its convex parts (the layout V-HACD writes, which
hrg_jax.world.meshes keeps part for part), at its own size in metres, its lowest point at z = 0
on the flat base it rests on as generated. Boxes, spheres and capsules become hulls of their
corners or of points on their surface. Used for a validation set of objects no reported figure
uses (docs/SIM_TASKS.md "A validation set of objects"):

    python -m hrg_jax.world.export --out runs/val_objects --kinds irregular --per-kind 2 --seed 5
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from hrg_jax.world.geometry import Part, quat_to_mat
from hrg_jax.world.scene_config import SceneConfig, kinds_from_spec
from hrg_jax.world.scenes import make_object


def _ring(n: int, polar: float, phase: float = 0.0) -> np.ndarray:
    """n unit vectors at a polar angle from +z, evenly spread in azimuth from phase."""
    az = phase + 2.0 * np.pi * np.arange(n) / n
    return np.c_[np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az), np.full(n, np.cos(polar))]


def part_points(part: Part) -> np.ndarray:
    """Points [N <= 32, 3] in the object frame whose hull is the part (MJX collides meshes of at
    most 32 vertices). A sphere or capsule becomes a faceted hull through its poles and its
    equators at every quarter turn, so its extents along its axes stay exact."""
    if part.type == "mesh":
        local = np.asarray(part.vertices, dtype=np.float64)
    elif part.type == "box":
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * part.size
    elif part.type == "sphere":  # poles, the equator and two rings at 45 degrees: 26 points
        local = part.size[0] * np.concatenate([[[0, 0, 1], [0, 0, -1]], _ring(8, np.pi / 2),
                                               _ring(8, np.pi / 4, np.pi / 8), _ring(8, 3 * np.pi / 4, np.pi / 8)])
    elif part.type == "capsule":  # along z: poles, an equator at each end, a 45-degree ring each: 30
        r, half = part.size[0], part.size[1]
        top = np.concatenate([[[0, 0, 1]], _ring(6, np.pi / 4, np.pi / 6)]) * r
        eq = _ring(8, np.pi / 2) * r
        local = np.concatenate([top + [0, 0, half], top * [1, 1, -1] - [0, 0, half], eq + [0, 0, half],
                                eq - [0, 0, half]])
    else:
        raise ValueError(f"part type {part.type!r}: expected box, sphere, capsule or mesh")
    return local @ quat_to_mat(part.quat).T + np.asarray(part.pos, dtype=np.float64)


def obj_text(parts: tuple[Part, ...], name: str) -> str:
    """An OBJ file of one group per part: each part's hull, faces wound outward."""
    lines, base = [f"# {name}: built-in object, metres, z up, resting on z = 0"], 0
    for j, part in enumerate(parts):
        pts = part_points(part)
        hull = ConvexHull(pts)
        used = np.unique(hull.simplices)
        index = {int(v): k for k, v in enumerate(used)}
        centre = pts[used].mean(0)
        lines.append(f"o part{j}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in pts[used]]
        for tri in hull.simplices:
            a, b, c = pts[tri]
            if np.dot(np.cross(b - a, c - a), a - centre) < 0:  # outward: counter-clockwise seen from outside
                tri = tri[[0, 2, 1]]
            lines.append("f " + " ".join(str(base + index[int(v)] + 1) for v in tri))
        base += len(used)
    return "\n".join(lines) + "\n"


def export_objects(out: str | Path, kinds: tuple[str, ...], per_kind: int, seed: int,
                   config: SceneConfig = SceneConfig()) -> list[dict]:
    """Write per_kind objects of each kind to out/<kind>_<i>.obj, drawn from seed; returns and
    writes (objects.json) each object's kind, parts, height and bounding box."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rows = []
    for kind in kinds:
        for i in range(per_kind):
            _, parts, height = make_object(kind, rng, config)
            name = f"{kind}_{i}"
            (out / f"{name}.obj").write_text(obj_text(parts, name))
            pts = np.concatenate([part_points(p) for p in parts])
            rows.append({"name": name, "kind": kind, "parts": len(parts), "height_m": round(float(height), 4),
                         "extent_m": [round(float(x), 4) for x in np.ptp(pts, axis=0)]})
    (out / "objects.json").write_text(json.dumps({"seed": seed, "kinds": list(kinds), "per_kind": per_kind,
                                                  "objects": rows}, indent=2) + "\n")
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(prog="python -m hrg_jax.world.export", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, type=Path, help="folder of the OBJ files (made if missing)")
    ap.add_argument("--kinds", default="irregular",
                    help="all, primitives, irregular or a comma list of the scene world's kinds")
    ap.add_argument("--per-kind", type=int, default=2, help="objects drawn per kind")
    ap.add_argument("--seed", type=int, default=0, help="the draws' seed")
    args = ap.parse_args(argv)
    if args.per_kind < 1:
        raise SystemExit(f"--per-kind {args.per_kind}: need at least 1")
    try:
        kinds = kinds_from_spec(args.kinds)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    rows = export_objects(args.out, kinds, args.per_kind, args.seed)
    print(f"[export] {len(rows)} objects of {len(kinds)} kinds -> {args.out}")
    return rows


if __name__ == "__main__":
    main()
