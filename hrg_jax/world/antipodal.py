"""Top-down antipodal grasps of a scene for a parallel-jaw gripper (Franka hand, docs/FACTS.md §8).

Per object: analytic grasps for primitives (hrg_jax.world.primitives) or the geometric
labeller's (hrg_jax.world.labeller; for every kind with ``SceneConfig.labeller="geometric"``),
then one gripper collision filter for all: open fingers, palm and the gap between the fingers
free of every object's shell points and above the table, one height per grasp line.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrg_jax.world import labeller
from hrg_jax.world.scene_config import PRIMITIVE_KINDS, TABLE_TOP_Z, SceneConfig
from hrg_jax.world.geometry import part_points, quat_to_mat, wrap_half_pi
from hrg_jax.world.primitives import primitive_grasps
from hrg_jax.world.scenes import ObjectSpec, Scene


@dataclass(frozen=True)
class GraspSet:
    """World-frame top-down grasps: centre [G,3], yaw, opening, jaw [G], object, height [G]."""

    center: np.ndarray
    yaw: np.ndarray      # angle of the opening direction about world z, in [-pi/2, pi/2)
    opening: np.ndarray  # distance between the contact faces (m)
    jaw: np.ndarray      # finger (jaw) size along the contact face (m)
    obj: np.ndarray      # object index (int32)
    height: np.ndarray   # top z of that object above the table

    def __len__(self) -> int:
        """Number of grasps."""
        return len(self.yaw)


def _object_rows(o: ObjectSpec, c: SceneConfig) -> np.ndarray:
    """Object-frame grasp rows (x, y, z, yaw, opening, jaw, line, position, rank) of one object:
    analytic for primitives (each its own line, rank 0) or from hrg_jax.world.labeller."""
    if c.labeller not in ("auto", "geometric"):
        raise ValueError(f"SceneConfig.labeller must be 'auto' or 'geometric', got {c.labeller!r}")
    if c.labeller == "auto" and o.kind in PRIMITIVE_KINDS:
        rows = np.array(primitive_grasps(o.kind, o.size, o.parts, c), dtype=np.float64).reshape(-1, 6)
        rows = rows[rows[:, 4] <= c.gripper_max_opening - c.opening_margin]
        return np.c_[rows, np.arange(len(rows)), np.zeros((len(rows), 2))]
    return labeller.label_object(o.parts, c)


def object_grasps(o: ObjectSpec, c: SceneConfig) -> np.ndarray:
    """Antipodal grasps of one object alone (before collision checks), object frame: rows
    (x, y, z, yaw, opening, jaw), the preferred height of each only."""
    rows = _object_rows(o, c)
    return rows[rows[:, 8] == 0, :6]


def _best_per_line(g: np.ndarray) -> np.ndarray:
    """Mask keeping, per (object, line) and cluster of positions within 1 cm, the lowest rank."""
    order = np.lexsort((g[:, 10], g[:, 9], g[:, 8], g[:, 6]))
    s = g[order]
    new = np.r_[True, (np.diff(s[:, 6]) != 0) | (np.diff(s[:, 8]) != 0) | (np.diff(s[:, 9]) > 0.01)]
    cluster = np.cumsum(new) - 1
    best = np.full(cluster[-1] + 1, np.inf)
    np.minimum.at(best, cluster, s[:, 10])
    first = np.zeros(len(s), bool)
    pick = s[:, 10] == best[cluster]
    _, idx = np.unique(cluster[pick], return_index=True)
    first[np.nonzero(pick)[0][idx]] = True
    keep = np.zeros(len(g), bool)
    keep[order] = first
    return keep


def _jaws_clear(g: np.ndarray, q: np.ndarray, own: np.ndarray, c: SceneConfig) -> np.ndarray:
    """Whether each grasp row's open fingers, palm and the gap between the fingers are free of
    the scene's shell points q [P,3] (owner object own [P]); points that cannot be in any of
    these regions (too far or too low for a whole object's grasps) are dropped first."""
    cl, ft, half_open = c.clearance, c.finger_thickness, c.gripper_max_opening / 2
    ok = np.ones(len(g), bool)
    r_fingers = np.hypot(half_open + ft + cl, max(c.jaw_sizes, default=0.0) / 2 + cl) + 1e-6
    r_palm = np.hypot(c.hand_half_extent[0] + cl, c.hand_half_extent[1] + cl) + 1e-6
    for i in np.unique(g[:, 6]):
        sel = np.nonzero(g[:, 6] == i)[0]
        gi = g[sel]
        lo, hi, z0 = gi[:, :2].min(0), gi[:, :2].max(0), gi[:, 2].min()
        near = lambda r: np.all((q[:, :2] >= lo - r) & (q[:, :2] <= hi + r), axis=1)  # noqa: E731
        keep = ((near(r_fingers) & (q[:, 2] >= z0 - c.finger_tip_below - cl - 1e-6))
                | (near(r_palm) & (q[:, 2] >= z0 + c.finger_length - c.finger_tip_below - cl - 1e-6)))
        qs, os_ = q[keep], own[keep]
        for k0 in range(0, len(gi), 256):  # bounded [G,P] temporaries
            gk = gi[k0:k0 + 256]
            rel = qs[None, :, :] - gk[:, None, :3]                                    # [G,P,3]
            a = rel[..., 0] * np.cos(gk[:, 3:4]) + rel[..., 1] * np.sin(gk[:, 3:4])   # along opening
            b = -rel[..., 0] * np.sin(gk[:, 3:4]) + rel[..., 1] * np.cos(gk[:, 3:4])  # along jaw
            h = rel[..., 2]
            below = h >= -c.finger_tip_below - cl
            in_jaw = np.abs(b) <= gk[:, 5:6] / 2 + cl
            finger = in_jaw & below & (np.abs(np.abs(a) - half_open - ft / 2) <= ft / 2 + cl)
            palm = ((np.abs(a) <= c.hand_half_extent[0] + cl) & (np.abs(b) <= c.hand_half_extent[1] + cl)
                    & (h >= c.finger_length - c.finger_tip_below - cl))
            # Nothing may lie between the open fingers except the grasped object within its opening.
            beyond_faces = (os_[None, :] != gk[:, 6:7]) | (np.abs(a) > gk[:, 4:5] / 2 + cl)
            between = in_jaw & below & (np.abs(a) <= half_open) & beyond_faces
            ok[sel[k0:k0 + 256]] = ~np.any(finger | palm | between, axis=1)
    return ok


def grasp_candidates(scene: Scene, spacing: float = 0.004) -> GraspSet:
    """Antipodal top-down grasps of every object whose open jaws and palm hit nothing."""
    c = scene.config
    rows, pts, owner = [], [], []
    for i, o in enumerate(scene.objects):
        rot = quat_to_mat(o.quat)
        for p in o.parts:
            q = part_points(p, spacing) @ rot.T + np.asarray(o.pos)
            pts.append(q)
            owner.append(np.full(len(q), i))
        local = _object_rows(o, c)
        if len(local):
            xy = local[:, :2] @ rot[:2, :2].T + np.asarray(o.pos[:2])
            n = len(local)
            rows.append(np.c_[xy, o.pos[2] + local[:, 2], o.yaw + local[:, 3], local[:, 4:6],
                              np.full(n, i), np.full(n, o.height), local[:, 6:9]])
    if not rows:
        e = np.zeros((0,))
        return GraspSet(np.zeros((0, 3)), e, e, e, e.astype(np.int32), e)
    g = np.concatenate(rows)
    ok = _jaws_clear(g, np.concatenate(pts), np.concatenate(owner), c)
    ok &= g[:, 2] - c.finger_tip_below >= TABLE_TOP_Z + c.clearance - 1e-9  # fingers above table
    g = g[ok]
    if len(g):  # one height per grasp: the preferred one that is clear
        g = g[_best_per_line(g)]
    return GraspSet(g[:, :3].copy(), wrap_half_pi(g[:, 3]), g[:, 4].copy(), g[:, 5].copy(),
                    g[:, 6].astype(np.int32), g[:, 7].copy())
