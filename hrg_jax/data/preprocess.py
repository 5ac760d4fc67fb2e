"""Input preprocessing shared by training, evaluation and the simulator (docs/FACTS.md §4).

Depth: fill holes, subtract the image's mean, clip to [-1, 1]. RGB: /255 minus the image's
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

log = logging.getLogger("hrg_jax.data")
INPUT_MODES: dict[str, int] = {"d": 1, "rgb": 3, "rgbd": 4}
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

    Cornell: a window of ``image_size`` pixels at the image's native resolution, not resized
    (how GG-CNN, GR-ConvNet and HRG-Net evaluate, and the scale their Cornell weights expect;
    docs/DATA.md). Jacquard and the built-in data: the whole image (its shorter side), resized
    to ``image_size``. An explicit ``crop_size`` (> 0) wins: that window, resized.
    """
    if crop_size:
        return int(crop_size)
    return int(image_size) if dataset == "cornell" else None  # Cornell crops: the whole crop


# Pixel scales of the real datasets at their objects (m per native pixel), so a model trained on
# other data (built-in) sees real images at its own scale; estimates, docs/DATA.md says how:
# Cornell: a plane fitted to the real range images gives a 625-657 px focal length, and the
# grasp centres lie about 1.0 m from the camera. Jacquard: the jaw sizes of the sample labels
# cluster at 12.7 px x (1, 2, 3, 4, 6); the 1 cm unit is an assumption (docs/DATA.md).
# Cornell crops: a 321 px window of a Cornell frame resized to 224 px (docs/DATA.md).
REAL_M_PER_PX = {"cornell": 1.6e-3, "jacquard": 0.79e-3, "cornell_crops": 1.6e-3 * 321 / 224}


def matched_crop_size(dataset: str, image_size: int, m_per_px: float | None) -> int | None:
    """The window of a real dataset whose pixel scale, resized to ``image_size``, matches a
    model trained at ``m_per_px`` (metres per input pixel); None where no scale is known."""
    if m_per_px is None or dataset not in REAL_M_PER_PX:
        return None
    return int(round(image_size * m_per_px / REAL_M_PER_PX[dataset]))


def preprocess_spec(dataset: str, input_mode: str, image_size: int, crop: str = "center",
                    crop_size: int | None = None, m_per_px: float | None = None) -> dict:
    """What a model's inputs were made with, recorded in model.json as ``preprocess``, so that
    evaluation and prediction on a new image apply the same window, scale and channels.
    ``m_per_px``: the training images' median metres per input pixel, when known (built-in data)."""
    spec = {"dataset": dataset, "input": input_mode, "image_size": int(image_size), "crop": crop,
            "crop_size": protocol_crop_size(dataset, image_size, crop_size)}
    if m_per_px is not None:
        spec["m_per_px"] = float(m_per_px)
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
            crop_size: int | None = None, aug: Augmentation = IDENTITY) -> tuple[np.ndarray, np.ndarray]:
    """Network input [S,S,C] float32 and rectangles [G,5] in its pixels, after augmentation."""
    input_channels(input_mode)
    src = depth if depth is not None else rgb
    window = zoom_window(crop_window(src.shape[:2], crop, crop_size, rects), aug.zoom)
    chans = []
    if input_mode in ("d", "rgbd"):
        d = warp_image(crop_resize(fill_depth_holes(np.asarray(depth, np.float32)), window, output_size), aug)
        chans.append(normalise_depth(d)[..., None])
    if input_mode in ("rgb", "rgbd"):
        c = warp_image(crop_resize(rgb, window, output_size), aug)
        chans.append(normalise_rgb(jitter_colour(c, aug.colour)))
    image = rot90_image(np.concatenate(chans, axis=-1), aug.k_rot)
    out_rects = warp_rects(window_rects(rects, window, output_size), aug, output_size)
    out_rects = rot90_rects(out_rects, aug.k_rot, output_size)
    return image.astype(np.float32, copy=False), out_rects
