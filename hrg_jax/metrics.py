"""The rectangle metric of Cornell and Jacquard, exact and batched (docs/FACTS.md §2).

``rect_iou`` computes the exact Jaccard index of two rotated rectangles with Green's
theorem over the clipped boundary: the area of A∩B is the sum of the signed areas swept by
the parts of A's edges inside B and of B's edges inside A. Each edge is clipped in the
other rectangle's own frame, where it is an axis-aligned box (slab test), so every
operation is elementwise over the broadcast pair shape: nothing is sorted or rasterised,
XLA fuses it into one loop, and it runs in float32 under ``jit`` and ``vmap``.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from hrg_jax.grasp import wrap_angle

# Tolerances in units of the pair's size (coordinates are normalised by it): an edge is
# parallel to a box side below _PARALLEL_EPS, and lies on it within _ON_LINE_EPS.
_PARALLEL_EPS = 1e-6
_ON_LINE_EPS = 1e-5


def _slab_len(px, py, dx, dy, hx, hy, nx, ny, keep_on_line: bool):
    """Length in t of the part of segment P + t d (t in [0,1]) inside the box |x|<=hx, |y|<=hy.

    Slab clipping (Kay-Kajiya). A segment lying on a box side counts only when
    ``keep_on_line`` and its polygon's outward normal (nx, ny) points the same way as the
    side's, so a shared edge of the same orientation is counted once (from one polygon) and
    rectangles that only touch add nothing.
    """
    t0 = jnp.zeros_like(px)
    t1 = jnp.ones_like(px)
    ok = jnp.ones(px.shape, bool)
    seg = jnp.sqrt(dx * dx + dy * dy)
    for p, d, h, n in ((px, dx, hx, nx), (py, dy, hy, ny)):
        parallel = jnp.abs(d) <= _PARALLEL_EPS * seg
        safe = jnp.where(parallel, 1.0, d)
        ta = (-h - p) / safe
        tb = (h - p) / safe
        t0 = jnp.where(parallel, t0, jnp.maximum(t0, jnp.minimum(ta, tb)))
        t1 = jnp.where(parallel, t1, jnp.minimum(t1, jnp.maximum(ta, tb)))
        dist = jnp.abs(p) - h  # < 0 strictly inside the slab
        on_line = jnp.abs(dist) <= _ON_LINE_EPS
        same_dir = (n * p) > 0
        inside = jnp.where(on_line, same_dir if keep_on_line else False, dist < 0)
        ok = ok & jnp.where(parallel, inside, True)
    return jnp.where(ok & (t1 > t0), t1 - t0, 0.0)


# (opening, jaw) half-extent signs of the corners, counter-clockwise in the (u, v) frame
_CORNER_SIGNS = ((-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0), (1.0, -1.0))


def _frame_edges(ox, oy, length, width, u, v):  # noqa: ANN001, ANN202  (elementwise arrays)
    """The 4 edges (start x, y, vector x, y, outward normal x, y) of a rectangle centred at
    (ox, oy) with opening axis ``u`` and jaw axis ``v``, in another rectangle's frame."""
    for k in range(4):
        (s1, s2), (e1, e2) = _CORNER_SIGNS[k], _CORNER_SIGNS[(k + 1) % 4]
        px = ox + s1 * length / 2 * u[0] + s2 * width / 2 * v[0]
        py = oy + s1 * length / 2 * u[1] + s2 * width / 2 * v[1]
        dx = (e1 - s1) * length / 2 * u[0] + (e2 - s2) * width / 2 * v[0]
        dy = (e1 - s1) * length / 2 * u[1] + (e2 - s2) * width / 2 * v[1]
        m1, m2 = (s1 + e1) / 2, (s2 + e2) / 2  # outward normal: the mean of the corners' signs
        yield px, py, dx, dy, m1 * u[0] + m2 * v[0], m1 * u[1] + m2 * v[1]


def rect_iou(a: jax.Array, b: jax.Array) -> jax.Array:
    """Exact IoU of rotated rectangles ``[..., 5]`` (broadcast); 0 for empty or bad input."""
    a = jnp.asarray(a, jnp.float32)
    b = jnp.asarray(b, jnp.float32)
    a, b = jnp.broadcast_arrays(a, b)
    finite = jnp.all(jnp.isfinite(a), -1) & jnp.all(jnp.isfinite(b), -1)
    # Units of the pair's size, origin at B's centre: float32 stays exact enough.
    la, wa = jnp.abs(a[..., 3]), jnp.abs(a[..., 4])
    lb, wb = jnp.abs(b[..., 3]), jnp.abs(b[..., 4])
    scale = jnp.maximum(jnp.maximum(jnp.maximum(la, wa), jnp.maximum(lb, wb)), 1e-12)
    la, wa, lb, wb = la / scale, wa / scale, lb / scale, wb / scale
    d_row = (a[..., 0] - b[..., 0]) / scale
    d_col = (a[..., 1] - b[..., 1]) / scale
    ta, tb = a[..., 2], b[..., 2]
    c, s = jnp.cos(ta - tb), jnp.sin(ta - tb)
    # Frames: x along a rectangle's opening (-sin t, cos t), y along its jaw (cos t, sin t).
    ox = -d_row * jnp.sin(tb) + d_col * jnp.cos(tb)  # A's centre in B's frame
    oy = d_row * jnp.cos(tb) + d_col * jnp.sin(tb)
    qx = d_row * jnp.sin(ta) - d_col * jnp.cos(ta)  # B's centre in A's frame
    qy = -d_row * jnp.cos(ta) - d_col * jnp.sin(ta)
    # A's edges in B's frame, clipped to B: u_A = (c, -s), v_A = (s, c).
    total = jnp.zeros_like(la)
    for px, py, dx, dy, nx, ny in _frame_edges(ox, oy, la, wa, (c, -s), (s, c)):
        t = _slab_len(px, py, dx, dy, lb / 2, wb / 2, nx, ny, keep_on_line=True)
        total = total + t * (px * dy - py * dx)
    # B's edges in A's frame, clipped to the interior of A: u_B = (c, s), v_B = (-s, c).
    # Their swept area is taken in B's frame, where each full edge contributes -lb*wb/2.
    for px, py, dx, dy, _, _ in _frame_edges(qx, qy, lb, wb, (c, s), (-s, c)):
        t = _slab_len(px, py, dx, dy, la / 2, wa / 2, px, py, keep_on_line=False)
        total = total - t * (lb * wb / 2)
    area_a, area_b = la * wa, lb * wb
    # The corner order is clockwise in (x, y): Green's theorem gives minus twice the area.
    inter = jnp.clip(-total / 2, 0.0, jnp.minimum(area_a, area_b))
    union = area_a + area_b - inter
    good = finite & (union > 0) & (area_a > 0) & (area_b > 0)
    return jnp.where(good, inter / jnp.where(good, union, 1.0), 0.0)


def angle_difference(a: jax.Array, b: jax.Array) -> jax.Array:
    """Absolute grasp-angle difference modulo pi, in [0, pi/2]: +89° and -89° are 2° apart."""
    return jnp.abs(wrap_angle(jnp.asarray(a) - jnp.asarray(b)))


def grasp_matches(
    pred: jax.Array,
    gt: jax.Array,
    angle_tol: float = math.pi / 6,
    iou_threshold: float = 0.25,
) -> jax.Array:
    """Whether each prediction matches each ground truth: ``[..., P, G]`` booleans."""
    p = pred[..., :, None, :]
    g = gt[..., None, :, :]
    angle_ok = angle_difference(p[..., 2], g[..., 2]) <= angle_tol
    return angle_ok & (rect_iou(p, g) > iou_threshold)


def grasp_correct(
    pred: jax.Array,
    pred_valid: jax.Array,
    gt: jax.Array,
    gt_valid: jax.Array,
    angle_tol: float = math.pi / 6,
    iou_threshold: float = 0.25,
) -> jax.Array:
    """Per image of a padded batch: does any valid prediction match any valid ground truth?

    ``pred [N, P, 5]``, ``pred_valid [N, P]``, ``gt [N, G, 5]``, ``gt_valid [N, G]`` ->
    ``[N]`` bool. docs/FACTS.md §2: wrapped angle difference <= 30° and IoU > 0.25 (strict).
    An image with no valid prediction is wrong; non-finite rectangles never match.
    """
    pred = jnp.asarray(pred, jnp.float32)
    gt = jnp.asarray(gt, jnp.float32)
    pv = jnp.asarray(pred_valid, bool) & jnp.all(jnp.isfinite(pred), -1)
    gv = jnp.asarray(gt_valid, bool) & jnp.all(jnp.isfinite(gt), -1)
    match = grasp_matches(pred, gt, angle_tol, iou_threshold)
    match = match & pv[..., :, None] & gv[..., None, :]
    return jnp.any(match, axis=(-2, -1))

