"""General top-down grasp labeller for any object made of convex parts (geometry.Part).

Method: exact ray casting in numpy against each part's own geometry (half-space planes of
boxes and convex meshes from qhull, spheres, capsules), which gives every entry AND exit
point of a ray with its surface normal; MuJoCo's mj_ray gives only the first hit, and
would need a compiled model per object. Per object, in its own frame:

1. Opening lines: ``label_yaws`` directions over a half turn, offsets ``label_spacing``
   apart across the footprint, at heights ``label_level_step`` apart above the table plus
   finger clearance. Each line meets the object in a few disjoint intervals.
2. A candidate grasps a contiguous run of intervals: contacts at the run's two ends, the
   run no wider than the open gripper minus the margin and nothing else of the object within
   the open fingers' span on that line (the fingers open fully before descending).
3. Antipodal: the line makes at most atan(mu) with each inward contact normal (3-D normals,
   so sloped faces count).
4. Height: the grasp sits ``grasp_depth`` below the run's local top (from a height map),
   but at least ``min_contact_height`` above the material's bottom under both contacts and
   below their tops; a line keeps a run at the level nearest that height and at up to
   ``label_alt_levels`` shallower ones (ranked), and grasps.grasp_candidates keeps the
   best-ranked one whose gripper is clear (a shallower grasp when the deep one collides).
5. Jaw support: for each jaw size, parallel lines at +-jaw/2 meet the object within
   ``jaw_support_tol`` of both contacts.

The gripper collision checks (fingers, palm, between the fingers) against the object, its
neighbours and the table are grasps.grasp_candidates', shared with the analytic labels.
Deterministic: no random draws.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrg_jax.world.scene_config import TABLE_TOP_Z, SceneConfig
from hrg_jax.world.geometry import Part, hull_planes, parts_bounds, quat_to_mat

_BIG = 1e9


@dataclass(frozen=True)
class Convex:
    """One convex part in the object frame, ready for ray casting."""

    kind: str                          # "planes" | "sphere" | "capsule"
    normals: np.ndarray | None = None  # [F,3] outward unit normals (planes)
    offsets: np.ndarray | None = None  # [F]: inside where normals @ x <= offsets
    a: np.ndarray | None = None        # sphere centre / capsule end
    b: np.ndarray | None = None        # capsule other end
    radius: float = 0.0


def convexes(parts: tuple[Part, ...]) -> list[Convex]:
    """Object-frame ray-casting geometry of an object's parts."""
    out = []
    for p in parts:
        rot, pos = quat_to_mat(p.quat), np.asarray(p.pos, dtype=np.float64)
        if p.type == "box":
            n = np.concatenate([rot.T, -rot.T])                    # rows: +-local axes, world frame
            out.append(Convex("planes", n, n @ pos + np.tile(np.asarray(p.size, float), 2)))
        elif p.type == "mesh":
            n, d = hull_planes(np.asarray(p.vertices))
            n = n @ rot.T
            out.append(Convex("planes", n, d + n @ pos))
        elif p.type == "sphere":
            out.append(Convex("sphere", a=pos, radius=float(p.size[0])))
        elif p.type == "capsule":
            axis = rot[:, 2] * p.size[1]
            out.append(Convex("capsule", a=pos - axis, b=pos + axis, radius=float(p.size[0])))
        else:
            raise ValueError(f"part type {p.type!r} cannot be labelled")
    return out


def _sphere(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: float) -> tuple:
    """Entry/exit distances [R] and points' outward normals of rays against a sphere."""
    oc = o - c
    bq = np.einsum("ij,ij->i", oc, d)
    disc = bq * bq - (np.einsum("ij,ij->i", oc, oc) - r * r)
    ok = disc >= 0
    s = np.sqrt(np.where(ok, disc, 0.0))
    t0, t1 = np.where(ok, -bq - s, _BIG), np.where(ok, -bq + s, -_BIG)
    n0 = (oc + np.where(ok, t0, 0)[:, None] * d) / r
    n1 = (oc + np.where(ok, t1, 0)[:, None] * d) / r
    return t0, t1, n0, n1


def _capsule(o: np.ndarray, d: np.ndarray, cv: Convex) -> tuple:
    """Entry/exit of rays against a capsule: the union of its cylinder and end spheres."""
    length = np.linalg.norm(cv.b - cv.a)
    w = (cv.b - cv.a) / max(length, 1e-12)
    oc = o - cv.a
    op, dp = oc - np.outer(oc @ w, w), d - np.outer(d @ w, w)
    A, B = np.einsum("ij,ij->i", dp, dp), np.einsum("ij,ij->i", op, dp)
    C = np.einsum("ij,ij->i", op, op) - cv.radius ** 2
    disc = B * B - A * C
    ok = (disc >= 0) & (A > 1e-12)
    s = np.sqrt(np.where(ok, disc, 0.0))
    A_ = np.where(ok, A, 1.0)
    pieces = []
    for sign in (-1.0, 1.0):
        t = (-B + sign * s) / A_
        along = (oc + t[:, None] * d) @ w
        good = ok & (along >= 0) & (along <= length)
        p = op + t[:, None] * dp
        pieces.append((np.where(good, t, _BIG if sign < 0 else -_BIG), p / cv.radius))
    (c0, cn0), (c1, cn1) = pieces
    s0 = _sphere(o, d, cv.a, cv.radius)
    s1 = _sphere(o, d, cv.b, cv.radius)
    ins = np.stack([c0, s0[0], s1[0]], 1)
    outs = np.stack([c1, s0[1], s1[1]], 1)
    ki, ko = np.argmin(ins, 1), np.argmax(outs, 1)
    r = np.arange(len(o))
    n_in = np.stack([cn0, s0[2], s1[2]], 1)[r, ki]
    n_out = np.stack([cn1, s0[3], s1[3]], 1)[r, ko]
    return ins[r, ki], outs[r, ko], n_in, n_out


def _planes(o: np.ndarray, d: np.ndarray, cv: Convex) -> tuple:
    """Entry/exit of rays against a convex polytope given by half-spaces."""
    num = cv.offsets[None, :] - o @ cv.normals.T      # [R,F]
    den = d @ cv.normals.T
    par = np.abs(den) < 1e-12
    t = num / np.where(par, 1.0, den)
    t_in = np.where(den < -1e-12, t, -_BIG)
    t_out = np.where(den > 1e-12, t, _BIG)
    ki, ko = np.argmax(t_in, 1), np.argmin(t_out, 1)
    r = np.arange(len(o))
    lo, hi = t_in[r, ki], t_out[r, ko]
    hit = (lo <= hi) & ~np.any(par & (num < 0), axis=1)
    return (np.where(hit, lo, _BIG), np.where(hit, hi, -_BIG), cv.normals[ki], cv.normals[ko])


def cast(cvs: list[Convex], o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, ...]:
    """Rays (origins, unit directions [R,3]) against every part: t_in, t_out [R,P] (miss:
    +BIG / -BIG) and outward normals at entry and exit [R,P,3]."""
    res = [(_planes if cv.kind == "planes" else _capsule if cv.kind == "capsule"
            else lambda o_, d_, c_: _sphere(o_, d_, c_.a, c_.radius))(o, d, cv) for cv in cvs]
    return tuple(np.stack([r[k] for r in res], 1) for k in range(4))


def _merge(t_in: np.ndarray, t_out: np.ndarray, n_in: np.ndarray, n_out: np.ndarray) -> tuple:
    """Disjoint intervals of each ray's union of parts, sorted: starts, ends [R,K], normals [R,K,3]."""
    R, P = t_in.shape
    order = np.argsort(t_in, axis=1, kind="stable")
    ti, to = np.take_along_axis(t_in, order, 1), np.take_along_axis(t_out, order, 1)
    ni = np.take_along_axis(n_in, order[..., None], 1)
    no = np.take_along_axis(n_out, order[..., None], 1)
    starts, ends = np.full((R, P), _BIG), np.full((R, P), -_BIG)
    ns, ne = np.zeros((R, P, 3)), np.zeros((R, P, 3))
    r = np.arange(R)
    cur = np.full(R, -1)
    for k in range(P):
        valid = ti[:, k] < _BIG / 2
        new = valid & ((cur < 0) | (ti[:, k] > ends[r, np.maximum(cur, 0)] + 1e-9))
        cur = np.where(new, cur + 1, cur)
        rows, cols = r[new], cur[new]
        starts[rows, cols], ns[rows, cols] = ti[new, k], ni[new, k]
        grow = valid & (to[:, k] > ends[r, np.maximum(cur, 0)])
        rows, cols = r[grow], cur[grow]
        ends[rows, cols], ne[rows, cols] = to[grow, k], no[grow, k]
    return starts, ends, ns, ne


def _height_maps(cvs: list[Convex], lo: np.ndarray, hi: np.ndarray, cell: float, top: float) -> tuple:
    """Top and bottom height maps of the object over an xy grid (cells ``cell`` wide)."""
    xs = np.arange(lo[0], hi[0] + cell, cell)
    ys = np.arange(lo[1], hi[1] + cell, cell)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    n = gx.size
    o = np.c_[gx.ravel(), gy.ravel(), np.full(n, top + 0.01)]
    t_in, _, _, _ = cast(cvs, o, np.tile([0.0, 0.0, -1.0], (n, 1)))
    t_min = t_in.min(1)
    tops = np.where(t_min < _BIG / 2, top + 0.01 - t_min, -np.inf)
    o[:, 2] = -0.01
    t_in, _, _, _ = cast(cvs, o, np.tile([0.0, 0.0, 1.0], (n, 1)))
    t_min = t_in.min(1)
    bots = np.where(t_min < _BIG / 2, -0.01 + t_min, np.inf)
    return tops.reshape(gx.shape), bots.reshape(gx.shape), lo[:2], cell


def _lookup(hmap: np.ndarray, origin: np.ndarray, cell: float, xy: np.ndarray) -> np.ndarray:
    """Nearest-cell values of a height map at points [...,2]."""
    ij = np.round((xy - origin) / cell).astype(int)
    i = np.clip(ij[..., 0], 0, hmap.shape[0] - 1)
    j = np.clip(ij[..., 1], 0, hmap.shape[1] - 1)
    return hmap[i, j]


def label_object(parts: tuple[Part, ...], c: SceneConfig) -> np.ndarray:
    """Antipodal top-down grasps of one object alone, object frame: rows (x, y, z, yaw,
    opening, jaw, line, position along the line, rank). A line (with its jaw) holds a grasp
    at several heights (rank 0: the preferred one, then shallower): keep the best clear one
    per line and position (grasps.grasp_candidates does)."""
    cvs = convexes(parts)
    lo_b, hi_b = parts_bounds(parts)
    top = float(hi_b[2])
    min_z = TABLE_TOP_Z + c.finger_tip_below + c.clearance
    step, sp = c.label_level_step, c.label_spacing
    levels = min_z + step * np.arange(max(0, int(np.floor((top - c.min_contact_height - min_z) / step)) + 1))
    if not len(levels):
        return np.zeros((0, 9))
    centre = (lo_b[:2] + hi_b[:2]) / 2
    reach = float(np.linalg.norm(hi_b[:2] - lo_b[:2]) / 2) + sp
    yaws = np.arange(c.label_yaws) * np.pi / c.label_yaws
    offs = sp * np.arange(-np.ceil(reach / sp), np.ceil(reach / sp) + 1)
    Y, T, L = np.meshgrid(yaws, offs, levels, indexing="ij")
    Y, T, L = Y.ravel(), T.ravel(), L.ravel()
    u = np.c_[np.cos(Y), np.sin(Y), np.zeros_like(Y)]
    v = np.c_[-np.sin(Y), np.cos(Y), np.zeros_like(Y)]
    o = np.r_[centre, 0.0] + T[:, None] * v - (reach + 0.01) * u
    o[:, 2] = L
    starts, ends, ns, ne = _merge(*cast(cvs, o, u))
    K = int(np.max(np.sum(starts < _BIG / 2, 1), initial=0))
    half_open, max_open = c.gripper_max_opening / 2, c.gripper_max_opening - c.opening_margin
    cos_cone = np.cos(np.arctan(c.label_friction))
    cand = []  # (ray, lo, hi)
    for i in range(K):
        for j in range(i, K):
            lo, hi = starts[:, i], ends[:, j]
            m = (lo + hi) / 2
            ok = (hi > -_BIG / 2) & (lo < _BIG / 2) & (hi - lo <= max_open) & (hi - lo > 1e-4)
            if i > 0:
                ok &= ends[:, i - 1] < m - half_open
            if j + 1 < starts.shape[1]:
                ok &= starts[:, j + 1] > m + half_open
            ok &= np.einsum("ij,ij->i", -ns[:, i], u) >= cos_cone   # inward normal at lo vs +u
            ok &= np.einsum("ij,ij->i", ne[:, j], u) >= cos_cone    # inward normal at hi vs -u
            idx = np.nonzero(ok)[0]
            cand.append(np.c_[idx, lo[idx], hi[idx]])
    cand = np.concatenate(cand) if cand else np.zeros((0, 3))
    if not len(cand):
        return np.zeros((0, 9))
    ray, lo, hi = cand[:, 0].astype(int), cand[:, 1], cand[:, 2]
    # Height rule from the object's top/bottom height maps at the contact columns and along the run.
    tops, bots, origin, cell = _height_maps(cvs, lo_b - sp, hi_b + sp, c.label_spacing / 2, top)
    inset = np.minimum(1.5 * cell, (hi - lo) / 4)
    fr = np.linspace(0, 1, 5)
    s_cols = lo[:, None] + inset[:, None] + fr[None, :] * (hi - lo - 2 * inset)[:, None]   # [C,5]
    xy = o[ray, None, :2] + s_cols[..., None] * u[ray, None, :2]
    t_run = _lookup(tops, origin, cell, xy)
    t_lo, t_hi = t_run[:, 0], t_run[:, -1]
    b_lo, b_hi = _lookup(bots, origin, cell, xy[:, 0]), _lookup(bots, origin, cell, xy[:, -1])
    # allowed band: min_contact_height of material above and below the grasp height at both
    # contacts, fingertips above the table; preferred: grasp_depth below the run's top
    z_lo = np.maximum(min_z, np.maximum(b_lo, b_hi) + c.min_contact_height)
    z_hi = np.minimum(t_lo, t_hi) - c.min_contact_height
    z_star = np.clip(t_run.max(1) - c.grasp_depth, z_lo, z_hi)
    k_lo, k_hi = np.ceil((z_lo - min_z) / step - 1e-9), np.floor((z_hi - min_z) / step + 1e-9)
    k = np.clip(np.round((z_star - min_z) / step), k_lo, k_hi)
    lev = np.round((L[ray] - min_z) / step)
    # the preferred level and up to label_alt_levels shallower ones, for when the preferred
    # one's fingers hit something (grasps.grasp_candidates keeps the best clear one)
    ok = (k_lo <= k_hi) & (lev >= k) & (lev <= np.minimum(k + c.label_alt_levels, k_hi))
    rank = (lev - k)[ok]
    ray, lo, hi, z = ray[ok], lo[ok], hi[ok], L[ray][ok]
    if not len(ray):
        return np.zeros((0, 9))
    # Jaw support: parallel lines at +-jaw/2 meet the object near both contacts.
    rows = []
    tol, cl = c.jaw_support_tol, c.clearance
    for jn, jaw in enumerate(c.jaw_sizes):
        good = np.ones(len(ray), bool)
        for side in (-1.0, 1.0):
            os_ = o[ray] + side * jaw / 2 * v[ray]
            t_in, t_out, _, _ = cast(cvs, os_, u[ray])
            near_lo = np.any((t_in >= lo[:, None] - cl) & (t_in <= lo[:, None] + tol), axis=1)
            near_hi = np.any((t_out <= hi[:, None] + cl) & (t_out >= hi[:, None] - tol), axis=1)
            good &= near_lo & near_hi
        k = np.nonzero(good)[0]
        m = (lo[k] + hi[k]) / 2
        p = o[ray[k], :2] + m[:, None] * u[ray[k], :2]
        line = (ray[k] // len(levels)) * len(c.jaw_sizes) + jn
        rows.append(np.c_[p, z[k], Y[ray[k]], hi[k] - lo[k], np.full(len(k), jaw), line, m, rank[k]])
    return np.concatenate(rows)
