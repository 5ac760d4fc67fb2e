"""Grasp rectangles, training target maps and decoding of network maps (paper §II-A).

A rectangle is a float array whose last axis holds ``(row, col, angle, length, width)``:
centre in pixels, angle in radians in [-pi/2, pi/2), ``length`` the gripper opening and
``width`` the jaw size, both in pixels. The angle is counter-clockwise on the image as
displayed (rows grow downward), so the opening direction is
``(d_row, d_col) = (-sin angle, cos angle)``: the convention of GG-CNN and the Jacquard
loaders. Pixel ``(i, j)`` has its centre at coordinates ``(i, j)``.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# docs/FACTS.md §1: width target = opening in pixels, clipped to [0, 150], divided by 150
# (GG-CNN, HRG-Net). Recorded with each checkpoint so a model is decoded with its own scale.
WIDTH_SCALE = 150.0

# docs/FACTS.md §1: post-processing of the network maps.
Q_SIGMA = 2.0
WIDTH_SIGMA = 1.0
MIN_DISTANCE = 20
THRESHOLD = 0.2
# docs/FACTS.md §1: a decoded rectangle's jaw is half its opening (GG-CNN's and GR-ConvNet's
# decoders, hence every published Cornell figure); hrg_jax.cv --decodings jaw=... tries others,
# and a model records its own (model.json "jaw_ratio", TrainConfig.jaw_ratio).
JAW_RATIO = 0.5
# The field ranks peaks by Q alone (docs/FACTS.md §1). angle_power p > 0 ranks them by
# Q x rho^p, rho the length of the smoothed (cos 2a, sin 2a) vector: 1 where the angle maps
# agree on one angle, towards 0 where they cancel (a network unsure between angles regresses
# their mean); recorded as model.json "angle_power" (TrainConfig.angle_power).
ANGLE_POWER = 0.0

Array = Any  # numpy or jax array


def _xp(x: Array) -> Any:
    """numpy for numpy inputs, jax.numpy for jax arrays and tracers."""
    return jnp if isinstance(x, jax.Array) else np


def wrap_angle(angle: Array) -> Array:
    """Wrap angles (radians) into [-pi/2, pi/2): a grasp is symmetric under a half turn."""
    xp = _xp(angle)
    return xp.mod(angle + math.pi / 2, math.pi) - math.pi / 2


def rect_to_corners(rect: Array) -> Array:
    """Corners ``[..., 4, 2]`` as (row, col) in Cornell order: edge 0->1 runs along the
    opening (its length is the opening, its direction the angle), edge 1->2 is a jaw."""
    xp = _xp(rect)
    rect = xp.asarray(rect)
    row, col, angle, length, width = (rect[..., i] for i in range(5))
    open_dir = xp.stack([-xp.sin(angle), xp.cos(angle)], axis=-1)  # along the opening
    jaw_dir = xp.stack([xp.cos(angle), xp.sin(angle)], axis=-1)  # along a jaw
    centre = xp.stack([row, col], axis=-1)
    half_l = (length / 2)[..., None] * open_dir
    half_w = (width / 2)[..., None] * jaw_dir
    corners = [
        centre - half_l - half_w,
        centre + half_l - half_w,
        centre + half_l + half_w,
        centre - half_l + half_w,
    ]
    return xp.stack(corners, axis=-2)


def corners_to_rect(corners: Array) -> Array:
    """Rectangles ``[..., 5]`` from (row, col) corners in Cornell order.

    The field's reading of Cornell's ``cpos`` files (GG-CNN, GR-ConvNet and HRG-Net loaders,
    hence every published Cornell figure and the released weights): edge 0->1 is the
    opening, so angle and opening come from p1 - p0, and edge 1->2 is the jaw
    (docs/DATA.md shows it on a real file).
    """
    xp = _xp(corners)
    corners = xp.asarray(corners)
    centre = corners.mean(axis=-2)
    opening = corners[..., 1, :] - corners[..., 0, :]
    jaw = corners[..., 2, :] - corners[..., 1, :]
    length = xp.sqrt((opening**2).sum(-1))
    width = xp.sqrt((jaw**2).sum(-1))
    # Opening direction (d_row, d_col) = (-sin a, cos a)  =>  a = atan2(-d_row, d_col).
    angle = wrap_angle(xp.arctan2(-opening[..., 0], opening[..., 1]))
    return xp.stack([centre[..., 0], centre[..., 1], angle, length, width], axis=-1)


def _cover(owner: np.ndarray, first: int, row: np.ndarray, col: np.ndarray, angle: np.ndarray,
           length: np.ndarray, jaw: np.ndarray, height: int, width: int,
           peak: np.ndarray | None = None) -> None:
    """Raise ``owner`` (flat [H*W]) to rectangle number ``first + g`` wherever rectangle g covers;
    with ``peak`` (flat [H*W]), also raise it to each covering rectangle's Gaussian bump
    (``draw_targets``' q_target "gaussian")."""
    open_dir = np.stack([-np.sin(angle), np.cos(angle)], axis=1)
    jaw_dir = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    half = np.abs(open_dir) * (length / 6)[:, None] + np.abs(jaw_dir) * (jaw / 2)[:, None]  # bbox half-extent
    r0 = np.maximum(np.ceil(row - half[:, 0] - 1e-9), 0).astype(np.int64)
    r1 = np.minimum(np.floor(row + half[:, 0] + 1e-9), height - 1).astype(np.int64)
    c0 = np.maximum(np.ceil(col - half[:, 1] - 1e-9), 0).astype(np.int64)
    c1 = np.minimum(np.floor(col + half[:, 1] + 1e-9), width - 1).astype(np.int64)
    n_rows = int(max((r1 - r0 + 1).max(), 1))
    n_cols = int(max((c1 - c0 + 1).max(), 1))
    rr = r0[:, None] + np.arange(n_rows)  # [G, R] pixel rows of each box
    cc = c0[:, None] + np.arange(n_cols)  # [G, C]
    dr = (rr - row[:, None])[:, :, None]
    dc = (cc - col[:, None])[:, None, :]
    along = dr * open_dir[:, 0, None, None] + dc * open_dir[:, 1, None, None]
    across = dr * jaw_dir[:, 0, None, None] + dc * jaw_dir[:, 1, None, None]
    inside = ((np.abs(along) <= (length / 6 + 1e-9)[:, None, None])
              & (np.abs(across) <= (jaw / 2 + 1e-9)[:, None, None])
              & (rr <= r1[:, None])[:, :, None] & (cc <= c1[:, None])[:, None, :])
    g, i, j = np.nonzero(inside)
    np.maximum.at(owner, rr[g, i] * width + cc[g, j], first + g)
    ri, ci = np.round(row).astype(np.int64), np.round(col).astype(np.int64)
    centre = np.flatnonzero((ri >= 0) & (ri < height) & (ci >= 0) & (ci < width))
    np.maximum.at(owner, ri[centre] * width + ci[centre], first + centre)
    if peak is not None:
        # sigma: half the filled extent each way, so Q falls to exp(-2) at the third's edges
        s_along, s_across = np.maximum(length / 12, 0.5), np.maximum(jaw / 4, 0.5)
        bump = lambda a, c, k: np.exp(-0.5 * ((a / s_along[k]) ** 2 + (c / s_across[k]) ** 2))
        np.maximum.at(peak, rr[g, i] * width + cc[g, j], bump(along[g, i, j], across[g, i, j], g))
        dr0, dc0 = ri[centre] - row[centre], ci[centre] - col[centre]
        a0 = dr0 * open_dir[centre, 0] + dc0 * open_dir[centre, 1]
        c0 = dr0 * jaw_dir[centre, 0] + dc0 * jaw_dir[centre, 1]
        np.maximum.at(peak, ri[centre] * width + ci[centre], bump(a0, c0, centre))


Q_TARGETS = ("third", "gaussian")


def draw_targets(
    rects: np.ndarray, shape: tuple[int, int], width_scale: float = WIDTH_SCALE, q_target: str = "third"
) -> dict[str, np.ndarray]:
    """Target maps ``pos, cos, sin, width`` (float32 [H, W]) from rectangles ``[G, 5]``.

    docs/FACTS.md §1: each rectangle fills its centre third (same centre and angle, length/3,
    same jaw width) with Q=1, cos 2θ, sin 2θ and length/width_scale clipped to [0, 1]; later
    rectangles overwrite earlier ones. A pixel is filled when its centre lies inside (edges
    included); the centre pixel is always filled, so even a tiny rectangle leaves a peak.
    Non-finite or non-positive rectangles are ignored.

    ``q_target`` "gaussian" (not the paper's): the same pixels filled with the same angle and
    opening, but Q a Gaussian bump about each rectangle's centre (sigma half the filled extent
    along and across, so exp(-2) at the third's edges), the largest bump where rectangles
    overlap: Q peaks where the labels' centres are, not anywhere in the third.

    All rectangles at once: each pixel takes the values of the last rectangle that covers it,
    tested over every rectangle's bounding box padded to the largest (a per-rectangle loop
    was most of the data loader's time).
    """
    height, width = shape
    maps = {k: np.zeros((height, width), np.float32) for k in ("pos", "cos", "sin", "width")}
    rects = np.asarray(rects, np.float64).reshape(-1, 5)
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(rects).all(axis=1) & (rects[:, 3] > 0) & (rects[:, 4] > 0)
    order = np.flatnonzero(keep)
    if order.size == 0:
        return maps
    if q_target not in Q_TARGETS:
        raise ValueError(f"q_target {q_target!r}: expected one of {', '.join(Q_TARGETS)}")
    row, col, angle, length, jaw = rects[order].T
    owner = np.full(height * width, -1, np.int64)  # the last rectangle covering each pixel
    peak = np.zeros(height * width, np.float64) if q_target == "gaussian" else None
    for start in range(0, order.size, 64):  # chunks bound the padded boxes' memory
        part = slice(start, start + 64)
        _cover(owner, start, row[part], col[part], angle[part], length[part], jaw[part], height, width, peak)
    filled = owner >= 0
    who = owner[filled]
    values = {"pos": np.ones_like(angle), "cos": np.cos(2 * angle), "sin": np.sin(2 * angle),
              "width": np.clip(length / width_scale, 0.0, 1.0)}
    for key, value in values.items():
        maps[key].reshape(-1)[filled] = value[who]
    if peak is not None:
        maps["pos"].reshape(-1)[filled] = peak[filled]
    return maps


def _gaussian_kernel(sigma: float) -> np.ndarray:
    """1-D Gaussian taps, truncated at 4 sigma (as scikit-image's `gaussian`)."""
    radius = int(4.0 * sigma + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return (k / k.sum()).astype(np.float32)


def gaussian_blur(image: jax.Array, sigma: float) -> jax.Array:
    """Separable Gaussian smoothing of an [H, W] map, edges replicated ('nearest')."""
    taps = _gaussian_kernel(sigma)
    radius = len(taps) // 2
    out = image.astype(jnp.float32)
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (radius, radius)
        padded = jnp.pad(out, pad, mode="edge")
        n = out.shape[axis]
        out = sum(
            float(t) * jax.lax.slice_in_dim(padded, i, i + n, axis=axis) for i, t in enumerate(taps)
        )
    return out


class Decoded(NamedTuple):
    """Top-n grasps of one image: rectangles [P, 5], validity [P], smoothed quality [P]."""

    rects: jax.Array
    valid: jax.Array
    scores: jax.Array


def decode_with_scores(
    pos: jax.Array,
    cos: jax.Array,
    sin: jax.Array,
    width: jax.Array,
    *,
    max_grasps: int = 1,
    min_distance: int = MIN_DISTANCE,
    threshold: float = THRESHOLD,
    width_scale: float = WIDTH_SCALE,
    q_sigma: float = Q_SIGMA,
    jaw_ratio: float = JAW_RATIO,
    angle_power: float | jax.Array = ANGLE_POWER,
) -> Decoded:
    """Decode one image's maps [H, W] into its best ``max_grasps`` rectangles (pure, jit/vmap).

    docs/FACTS.md §1: smooth Q (sigma 2), cos/sin (sigma 2) and width (sigma 1); angle =
    atan2(sin, cos)/2 of the smoothed maps (smoothing the angle itself breaks at the wrap);
    peaks are local maxima of Q over a (2d+1)^2 window above ``threshold``, taken greedily in
    order of Q with no two closer than ``min_distance`` (Chebyshev). Rectangle length = width
    map x width_scale, jaw = length x ``jaw_ratio`` (1/2). Slots without a peak have
    ``valid=False``. ``q_sigma``: the Q and angle maps' smoothing (0: none). ``angle_power``
    p > 0: peaks are the local maxima of Q x rho^p (rho the smoothed angle vector's length,
    ANGLE_POWER), taken in that order; the scores returned are still Q's.
    """
    blur = (lambda m: gaussian_blur(m, q_sigma)) if q_sigma > 0 else (lambda m: m.astype(jnp.float32))
    q = blur(pos)
    cos_s, sin_s = blur(cos), blur(sin)
    angle_map = jnp.arctan2(sin_s, cos_s) / 2
    length_map = gaussian_blur(width, WIDTH_SIGMA) * width_scale
    height, wid = q.shape
    q_safe = jnp.where(jnp.isfinite(q), q, -jnp.inf)
    rank = q_safe
    if not (isinstance(angle_power, (int, float)) and angle_power == 0):
        rho = jnp.maximum(jnp.sqrt(cos_s**2 + sin_s**2), 1e-6)
        weighted = q_safe * rho**angle_power
        # positive Q only (a factor under 1 would raise a negative one); p = 0 is Q exactly
        rank = jnp.where((q_safe > 0) & jnp.isfinite(weighted), weighted, q_safe)
    # The (2d+1)^2 window's max as a row max then a column max: the same values, and
    # 2(2d+1) comparisons a pixel instead of (2d+1)^2 (docs/PERFORMANCE.md, "The decoder").
    window = 2 * min_distance + 1
    local_max = jax.lax.reduce_window(rank, -jnp.inf, jax.lax.max, (1, window), (1, 1), "SAME")
    local_max = jax.lax.reduce_window(local_max, -jnp.inf, jax.lax.max, (window, 1), (1, 1), "SAME")
    candidates = (rank >= local_max) & (q_safe > threshold)
    score = jnp.where(candidates, rank, -jnp.inf).reshape(-1)
    rows = jnp.arange(height)[:, None]
    cols = jnp.arange(wid)[None, :]

    def pick(score: jax.Array, _: None) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
        idx = jnp.argmax(score)
        best = score[idx]
        r, c = idx // wid, idx % wid
        near = (jnp.abs(rows - r) <= min_distance) & (jnp.abs(cols - c) <= min_distance)
        score = jnp.where(near.reshape(-1), -jnp.inf, score)
        return score, (idx, best)

    _, (idxs, best) = jax.lax.scan(pick, score, None, length=max_grasps)
    r, c = idxs // wid, idxs % wid
    length = length_map.reshape(-1)[idxs]
    angle = wrap_angle(angle_map.reshape(-1)[idxs])
    valid = jnp.isfinite(best) & jnp.isfinite(length) & jnp.isfinite(angle)
    rects = jnp.stack(
        [r.astype(jnp.float32), c.astype(jnp.float32), angle, length, length * jaw_ratio], axis=-1
    )
    rects = jnp.where(valid[:, None], rects, 0.0)
    return Decoded(rects, valid, jnp.where(valid, q_safe.reshape(-1)[idxs], 0.0))


class Decoding(NamedTuple):
    """How a model's maps are read into rectangles, as its model.json records it: the opening's
    scale (``width_scale``), the jaw as a share of the opening (``jaw_ratio``) and the peaks'
    ranking (``angle_power``); ``decode_with_scores(..., **decoding._asdict())``. One value
    travels from model.json to every decoder (evaluation, predictor, simulator) instead of
    three arguments each."""

    width_scale: float = WIDTH_SCALE
    jaw_ratio: float = JAW_RATIO
    angle_power: float = ANGLE_POWER


def spec_decoding(spec: Any) -> Decoding:
    """How a model's maps are read, from its model.json (models that do not record them: the
    field's 150, 1/2 and Q alone)."""
    return Decoding(float(spec.get("width_scale", WIDTH_SCALE)), float(spec.get("jaw_ratio", JAW_RATIO)),
                    float(spec.get("angle_power", ANGLE_POWER)))


def decode(
    pos: jax.Array,
    cos: jax.Array,
    sin: jax.Array,
    width: jax.Array,
    **kwargs: Any,
) -> tuple[jax.Array, jax.Array]:
    """Top-n rectangles ``[P, 5]`` and validity ``[P]`` of one image (see decode_with_scores)."""
    out = decode_with_scores(pos, cos, sin, width, **kwargs)
    return out.rects, out.valid


def decode_batch(outputs: dict[str, jax.Array], **kwargs: Any) -> Decoded:
    """Decode a batch of network outputs ``{pos, cos, sin, width}`` of shape [N, H, W]."""
    fn = lambda p, c, s, w: decode_with_scores(p, c, s, w, **kwargs)
    return jax.vmap(fn)(outputs["pos"], outputs["cos"], outputs["sin"], outputs["width"])
