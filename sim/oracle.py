"""The oracle: the grasp a perfect perception would choose for an object, from the scene
world's labeller (its collision-free antipodal grasps), and whether the Franka hand can hold
an object of a kind at all. Used by the simulator's oracle mode and the sweep's per-object
report; it reads geometry only (no physics)."""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hrg_jax.world import antipodal, scenes
from hrg_jax.world.geometry import hull_mass, hull_planes
from hrg_jax.world.scene_config import MESH_KIND
from sim import robot

MESH_PREFIX = MESH_KIND + ":"  # "mesh:<name>": an object of SimConfig.mesh_dir at its own size


def oracle_grasp(obj: Any, cfg: Any) -> np.ndarray:
    """(x, y, z, yaw, opening) in the object frame: of the generator's collision-free antipodal
    grasps of this object alone, the widest jaw nearest its footprint centre (a mesh object:
    nearest its centre of mass); NaN if none.
    A mesh object (the same parts in every env) is labelled once, unrotated, at the origin."""
    if not obj.kind.startswith(MESH_PREFIX):
        return _best_grasp(obj, cfg, mesh=False)
    key = (obj.kind, cfg)
    if key not in _MESH_GRASPS:
        _MESH_GRASPS[key] = _best_grasp(dataclasses.replace(obj, pos=(0.0, 0.0, obj.pos[2]), yaw=0.0), cfg, mesh=True)
    return _MESH_GRASPS[key].copy()


def _best_grasp(obj: Any, cfg: Any, mesh: bool) -> np.ndarray:
    """oracle_grasp's choice among the labeller's grasps of obj alone, in obj's frame."""
    g = antipodal.grasp_candidates(scenes.Scene((obj,), cfg))
    if len(g) == 0:
        return np.full(5, np.nan)
    c, s = np.cos(obj.yaw), np.sin(obj.yaw)
    rel = g.center[:, :2] - np.asarray(obj.pos[:2])
    local = np.c_[c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]]
    z = g.center[:, 2] - obj.pos[2]
    if mesh:  # nearest the centre of mass (5 mm bins), in 3-D, then the widest jaw: a ball
        # at its equator, a hammer at its balance point (a long lever twists out of the pads); jaws
        # at least the pads' width first (the labeller checks the fingers' path over the jaw only)
        masses = [hull_mass(p.vertices) for p in obj.parts]  # one density: volume-weighted centroids
        com = np.average([c for _, c in masses], axis=0, weights=[m for m, _ in masses])
        dist = np.linalg.norm(np.c_[local, z] - com, axis=1)
        best = int(np.lexsort((dist, -g.jaw, np.floor(dist / 0.005), g.jaw < robot.PAD_WIDTH - 1e-9))[0])
    else:
        dist = np.linalg.norm(local - np.mean([p.pos[:2] for p in obj.parts], axis=0), axis=1)
        best = int(np.lexsort((dist, -g.jaw))[0])
    return np.array([*local[best], z[best], g.yaw[best] - obj.yaw, g.opening[best]])


def holdability(kind: str, cfg: Any) -> dict[str, Any]:
    """Whether the Franka hand can hold an object of `kind` in its rest pose, and the measured
    reason if not: the oracle's grasp (the labeller's collision-free antipodal grasps), the
    object's narrowest horizontal width (a top-down grasp closes horizontally) and its narrowest
    width in any direction (over its hull's face normals: the narrowest any rest pose offers)."""
    sc = cfg.scene_config()
    _, parts, height = scenes.make_object(kind, np.random.default_rng(0), sc)
    v = np.concatenate([p.vertices if p.type == "mesh" else np.asarray([p.pos]) for p in parts])
    yaw = np.linspace(0, np.pi, 181)
    narrow_h = float(np.min(np.ptp(v[:, :2] @ np.stack([np.cos(yaw), np.sin(yaw)]), axis=0)))
    normals, _ = hull_planes(v)
    narrow = float(np.min(np.ptp(v @ normals.T, axis=0)))
    obj = scenes.ObjectSpec(kind, (), (0.0, 0.0, 0.0), 0.0, (1, 1, 1, 1), 1.0, parts, height, 0.0)
    ok = bool(np.all(np.isfinite(oracle_grasp(obj, sc))))
    usable = sc.gripper_max_opening - sc.opening_margin
    if ok:
        reason = ""
    elif narrow > usable:
        reason = (f"wider than the hand's {100 * usable:.1f} cm usable opening in every direction (narrowest "
                  f"width {100 * narrow:.1f} cm): no pose can be held")
    elif narrow_h > usable:
        reason = (f"in its rest pose wider than the {100 * usable:.1f} cm usable opening in every horizontal "
                  f"direction (narrowest {100 * narrow_h:.1f} cm); another face down would give "
                  f"{100 * narrow:.1f} cm, but objects rest only as their file stands")
    else:
        reason = (f"no collision-free antipodal grasp from the labeller (narrowest horizontal width "
                  f"{100 * narrow_h:.1f} cm, height {100 * height:.1f} cm)")
    return {"holdable": ok, "reason": reason, "narrowest_horizontal_m": narrow_h, "narrowest_m": narrow,
            "height_m": float(height)}


_MESH_GRASPS: dict[tuple, np.ndarray] = {}  # oracle grasps of mesh objects, per (kind, scene config)
