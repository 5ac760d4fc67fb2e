"""Input preprocessing shared by training, evaluation and the simulator (docs/FACTS.md §4).

Depth: fill holes, optionally level the table (``level_depth``), subtract the image's mean,
clip to [-1, 1]. RGB: /255 minus the image's
mean. Channel order for rgbd: depth, R, G, B. The crop is a square centred on the image
centre unless the user asks for the public code's label-centred crop, which leaks the label
position into the input (docs/FACTS.md §3) and is therefore logged and recorded.
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from hrg_jax.data.augment import IDENTITY, Augmentation, crop_resize, jitter_colour, rot90_image, rot90_rects, \
    warp_image, warp_rects, window_rects, zoom_window
from hrg_jax.data import registry
from hrg_jax.inputs import INPUT_MODES

log = logging.getLogger("hrg_jax.data")
CROPS: tuple[str, ...] = ("center", "label_center")


def input_channels(mode: str) -> int:
    """Number of input channels of an input mode (d, rgb, rgbd)."""
    if mode not in INPUT_MODES:
        raise ValueError(f"input mode must be one of {sorted(INPUT_MODES)}, got {mode!r}")
    return INPUT_MODES[mode]


def normalise_depth(depth: Any, xp: Any = np) -> Any:
    """docs/FACTS.md §4: depth minus its per-image mean, clipped to [-1, 1]; works on [...,H,W]."""
    depth = xp.asarray(depth, dtype=xp.float32)
    return xp.clip(depth - xp.mean(depth, axis=(-2, -1), keepdims=True), -1.0, 1.0)


# Table levelling (docs/DATA.md "Levelled depth"): the table is fitted by a quadric in the
# pixel coordinates (a plane seen as z-depth or as range, as Cornell's TIFFs are, curves in the
# image: a plane alone leaves 5.6 mm of median residual on Cornell's board, the quadric 0.5 mm)
# to the pixels between these quantiles of the residual, so the nearest 30% (objects stand
# nearer the camera than the table) and the farthest 5% (filled holes, the floor past the
# table's edge) do not pull it; a few refits let it settle on the table.
LEVEL_KEEP: tuple[float, float] = (0.3, 0.95)
LEVEL_ITERATIONS = 4


def level_depth(depth: Any, xp: Any = np) -> Any:
    """[H, W] depth minus the table surface fitted to it (trimmed least squares, a quadric in
    the pixel coordinates).

    The table then lies at 0 whatever the camera's tilt, and objects stand out by their height
    along the rays: a steep real view (Cornell's, ≈55° off the table's normal) looks like a
    top-down one. ``xp`` is numpy or jax.numpy (the predictor applies it under jit).
    """
    d = xp.asarray(depth, dtype=xp.float32)
    h, w = d.shape[-2:]
    rows = xp.broadcast_to(((xp.arange(h, dtype=xp.float32) - (h - 1) / 2) / h)[:, None], (h, w)).reshape(-1)
    cols = xp.broadcast_to(((xp.arange(w, dtype=xp.float32) - (w - 1) / 2) / h)[None, :], (h, w)).reshape(-1)
    terms = [xp.ones_like(rows), cols, rows, cols * cols, cols * rows, rows * rows]
    basis = xp.stack([t - xp.mean(t) if i >= 3 else t for i, t in enumerate(terms)])  # [6, N], near-orthogonal
    y = d.reshape(-1) - xp.mean(d)
    keep = xp.ones(h * w, xp.float32)
    for _ in range(LEVEL_ITERATIONS):
        coef = _solve_spd((basis * keep) @ basis.T, (basis * keep) @ y, xp)
        resid = y - coef @ basis
        lo, hi = xp.quantile(resid, xp.asarray(LEVEL_KEEP, xp.float32))
        keep = ((resid >= lo) & (resid <= hi)).astype(xp.float32)
    return resid.reshape(h, w).astype(xp.float32)


def _solve_spd(a: Any, b: Any, xp: Any) -> Any:
    """x with a x = b for a small symmetric positive definite ``a`` (Gaussian elimination, no
    pivoting): the same arithmetic in numpy and jax, and no LAPACK call in an exported program."""
    n = a.shape[0]
    m = [[a[i, j] for j in range(n)] + [b[i]] for i in range(n)]
    for i in range(n):
        for k in range(i + 1, n):
            f = m[k][i] / m[i][i]
            m[k] = [m[k][j] - f * m[i][j] for j in range(n + 1)]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (m[i][n] - sum(m[i][j] * x[j] for j in range(i + 1, n))) / m[i][i]
    return xp.stack(x)


def normalise_rgb(rgb: Any, xp: Any = np) -> Any:
    """docs/FACTS.md §4: RGB [...,H,W,3] / 255 minus the per-image mean."""
    x = xp.asarray(rgb, dtype=xp.float32) / 255.0
    return x - xp.mean(x, axis=(-3, -2, -1), keepdims=True)


def fill_depth_holes(depth: Any, xp: Any = np) -> Any:
    """Replace invalid depth (<= 0 or non-finite, e.g. stereo holes) by the farthest valid depth.

    ``xp`` is numpy or jax.numpy: the simulator applies the same rule to its JAX depth.
    """
    depth = xp.asarray(depth, dtype=xp.float32)
    bad = ~xp.isfinite(depth) | (depth <= 0)
    far = xp.max(xp.where(bad, 0.0, depth))
    return xp.where(bad, far, depth).astype(xp.float32)


def protocol_crop_size(dataset: str, image_size: int, crop_size: int | None = None) -> int | None:
    """The input window (px of the source image) of a dataset's published protocol.

    Cornell (``native_window`` in hrg_jax.data.registry): a window of ``image_size`` pixels at
    the image's native resolution, not resized (how GG-CNN, GR-ConvNet and HRG-Net evaluate,
    and the scale their Cornell weights expect; docs/DATA.md). Jacquard, the Cornell crops and
    the built-in data: the whole image (its shorter side), resized to ``image_size``. An
    explicit ``crop_size`` (> 0) wins: that window, resized.
    """
    if crop_size:
        return int(crop_size)
    ds = registry.find(dataset)
    return int(image_size) if ds is not None and ds.native_window else None


def scale_window(image_size: int, m_per_px: float, source_m_per_px: float) -> int:
    """The window (source px) that, resized to ``image_size``, shows a source of
    ``source_m_per_px`` metres a pixel at a model's training scale of ``m_per_px``."""
    return max(1, int(round(image_size * m_per_px / source_m_per_px)))


def matched_crop_size(dataset: str, image_size: int, m_per_px: float | None,
                      frame: dict | None = None) -> int | None:
    """The window of a real dataset whose pixel scale (the registry's estimate, docs/DATA.md),
    resized to ``image_size``, matches a model trained at ``m_per_px`` (metres per input pixel);
    None where no scale is known. ``frame`` (model.json ``preprocess.frame``): the exact window
    of that dataset's frames (a model trained on the Cornell crops, shown Cornell frames), which
    wins over the scale."""
    if frame is not None and frame.get("dataset") == dataset:
        return int(frame["window"])
    ds = registry.find(dataset)
    if m_per_px is None or ds is None or ds.m_per_px is None:
        return None
    return scale_window(image_size, m_per_px, ds.m_per_px)


def frame_of_crops(dataset: str, image_size: int, crop_size: int | None = None) -> tuple[dict, float] | None:
    """(the frame record, metres per input pixel) of a model trained on a dataset of crops cut
    from full frames (the registry's ``frame``: the Cornell crops) whose input is a
    ``crop_size`` window of the crop (None: the whole crop) resized to ``image_size``: the
    centred window of a frame that shows the same pixel scale. None for other datasets."""
    ds = registry.find(dataset)
    if ds is None or ds.frame is None:
        return None
    window = crop_size or ds.crop_px
    frame = {**ds.frame, "window": int(round(ds.frame["window"] * window / ds.crop_px))}
    return frame, ds.m_per_px * window / image_size


def frame_record(pre: dict | None) -> dict | None:
    """The full-frame window of a model's ``preprocess`` record: its ``frame``, or for a
    crops model exported before the record existed, the one its input implies."""
    pre = pre or {}
    if pre.get("frame") is not None:
        return pre["frame"]
    found = frame_of_crops(str(pre.get("dataset")), int(pre.get("image_size") or 1), pre.get("crop_size"))
    return None if found is None else found[0]


def preprocess_spec(dataset: str, input_mode: str, image_size: int, crop: str = "center",
                    crop_size: int | None = None, m_per_px: float | None = None,
                    level: bool = False) -> dict:
    """What a model's inputs were made with, recorded in model.json as ``preprocess``, so that
    evaluation and prediction on a new image apply the same window, scale and channels.
    ``m_per_px``: the training images' median metres per input pixel, when known (built-in data;
    the Cornell crops: from Cornell's estimated scale, with ``frame``, the full-frame window
    that shows a Cornell frame at the crops' scale).
    ``level``: the depth had its table plane removed (``level_depth``), recorded as
    ``level_depth: true``; absent means not (every model before the option)."""
    spec = {"dataset": dataset, "input": input_mode, "image_size": int(image_size), "crop": crop,
            "crop_size": protocol_crop_size(dataset, image_size, crop_size)}
    crops = frame_of_crops(dataset, image_size, crop_size or None) if m_per_px is None else None
    if crops is not None:
        spec["frame"], m_per_px = crops
    if m_per_px is not None:
        spec["m_per_px"] = float(m_per_px)
    if level:
        spec["level_depth"] = True
    return spec


def crop_window(shape: tuple[int, int], crop: str = "center", crop_size: int | None = None,
                rects: np.ndarray | None = None) -> tuple[int, int, int]:
    """Square window (top, left, size): centred on the image, or on the labels' mean if asked."""
    h, w = shape
    size = min(h, w) if crop_size is None else int(crop_size)
    if crop == "center":
        return (h - size) // 2, (w - size) // 2, size
    if crop == "label_center":  # public-code behaviour; leaks the label position (docs/FACTS.md §3)
        cy, cx = np.asarray(rects)[:, :2].mean(axis=0) if rects is not None and len(rects) else (h / 2, w / 2)
        top = int(np.clip(round(cy - size / 2), 0, max(h - size, 0)))
        left = int(np.clip(round(cx - size / 2), 0, max(w - size, 0)))
        return top, left, size
    raise ValueError(f"crop must be one of {CROPS}, got {crop!r}")


def warn_label_crop(crop: str) -> bool:
    """Log a warning when the crop leaks label positions; returns whether it does."""
    if crop == "label_center":
        log.warning("crop='label_center' centres each input on its labels' mean (the public code's "
                    "crop): test inputs leak the label position; results are flagged label_leak=True")
        return True
    return False


def prepare(rgb: np.ndarray | None, depth: np.ndarray | None, rects: np.ndarray, *,
            output_size: int = 224, input_mode: str = "rgbd", crop: str = "center",
            crop_size: int | None = None, aug: Augmentation = IDENTITY,
            level: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Network input [S,S,C] float32 and rectangles [G,5] in its pixels, after augmentation;
    ``level``: the depth channel's table plane removed (``level_depth``) before normalising."""
    input_channels(input_mode)
    src = depth if depth is not None else rgb
    window = zoom_window(crop_window(src.shape[:2], crop, crop_size, rects), aug.zoom)
    chans = []
    if input_mode in ("d", "rgbd"):
        d = warp_image(crop_resize(fill_depth_holes(np.asarray(depth, np.float32)), window, output_size), aug)
        chans.append(normalise_depth(level_depth(d) if level else d)[..., None])
    if input_mode in ("rgb", "rgbd"):
        c = warp_image(crop_resize(rgb, window, output_size), aug)
        chans.append(normalise_rgb(jitter_colour(c, aug.colour)))
    image = rot90_image(np.concatenate(chans, axis=-1), aug.k_rot)
    out_rects = warp_rects(window_rects(rects, window, output_size), aug, output_size)
    out_rects = rot90_rects(out_rects, aug.k_rot, output_size)
    return image.astype(np.float32, copy=False), out_rects
