"""Seeded geometric augmentation (docs/FACTS.md §4): rotations by k*90 deg and zoom about the centre.

Every draw comes from a ``np.random.Generator`` the loader builds from (seed, epoch, sample
index), never from global state. Images and rectangles go through the same transform, and
target maps are drawn afterwards from the transformed rectangles.
Pixel convention: integer (row, col) is a pixel centre (docs/CONTRACTS.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np


@dataclass(frozen=True)
class Augmentation:
    """One sample's transform: ``k_rot`` quarter turns counter-clockwise and a zoom factor."""

    k_rot: int = 0
    zoom: float = 1.0


IDENTITY = Augmentation()


def sample_augmentation(rng: np.random.Generator, zoom_range: tuple[float, float] = (0.5, 1.0),
                        rotate: bool = True) -> Augmentation:
    """Draw a rotation from {0, 90, 180, 270} deg and a zoom uniform in ``zoom_range``."""
    k = int(rng.integers(0, 4)) if rotate else 0
    zoom = float(rng.uniform(*zoom_range)) if zoom_range[0] < zoom_range[1] else float(zoom_range[0])
    return Augmentation(k, zoom)


def zoom_window(window: tuple[int, int, int], zoom: float) -> tuple[int, int, int]:
    """Centred sub-window (top, left, size) covering ``zoom`` of a square window."""
    top, left, size = window
    sub = max(1, int(round(size * zoom)))
    return top + (size - sub) // 2, left + (size - sub) // 2, sub


def crop_resize(img: np.ndarray, window: tuple[int, int, int], out: int) -> np.ndarray:
    """Crop a square window (padding with edge values if it leaves the image) and resize."""
    top, left, size = window
    h, w = img.shape[:2]
    pad = max(0, -top, -left, top + size - h, left + size - w)
    if pad:
        widths = [(pad, pad), (pad, pad)] + [(0, 0)] * (img.ndim - 2)
        img, top, left = np.pad(img, widths, mode="edge"), top + pad, left + pad
    crop = img[top:top + size, left:left + size]
    interp = cv2.INTER_AREA if size > out else cv2.INTER_LINEAR
    res = cv2.resize(np.ascontiguousarray(crop), (out, out), interpolation=interp)
    return res.reshape(out, out, *img.shape[2:])


def resize_weights(n_src: int, start: int, size: int, out: int) -> np.ndarray:
    """Weights [out, n_src] (float64) of ``crop_resize`` along one axis, as a matrix.

    Source samples ``start .. start+size-1`` (indices outside 0..n_src-1 clamp to the edge,
    i.e. ``crop_resize``'s edge padding) are resized to ``out`` samples with cv2's rules:
    INTER_AREA (area overlap, overlaps under 1e-3 px dropped) when shrinking, INTER_LINEAR
    (half-pixel centres, float32 positions, edge clamp) otherwise. ``R_h @ img @ R_w.T``
    then equals ``crop_resize`` on float images (tests/test_predict.py measures it).
    """
    w = np.zeros((out, size), np.float64)
    scale = size / out
    if size > out:  # INTER_AREA: destination cell [i*scale, (i+1)*scale) of the source
        for i in range(out):
            lo, hi = i * scale, (i + 1) * scale
            a, b = int(np.ceil(lo)), int(np.floor(hi))
            if a - lo > 1e-3:
                w[i, a - 1] = a - lo
            w[i, a:min(b, size)] = 1.0
            if hi - b > 1e-3 and b < size:
                w[i, b] = hi - b
            w[i] /= min(scale, size - lo)
    else:  # INTER_LINEAR with half-pixel centres (cv2 computes the position in float32)
        for i in range(out):
            f = float(np.float32((i + 0.5) * scale - 0.5))
            s0 = int(np.floor(f))
            f -= s0
            if s0 < 0:
                s0, f = 0, 0.0
            if s0 >= size - 1:
                s0, f = size - 1, 0.0
            w[i, s0] += 1.0 - f
            if f:
                w[i, s0 + 1] += f
    full = np.zeros((out, n_src), np.float64)
    np.add.at(full, (slice(None), np.clip(np.arange(start, start + size), 0, n_src - 1)), w)
    return full


def window_rects(rects: np.ndarray, window: tuple[int, int, int], out: int) -> np.ndarray:
    """Rectangles [G,5] from source pixels to the resized window's pixels."""
    top, left, size = window
    s = out / size
    r = np.array(rects, np.float32, copy=True).reshape(-1, 5)
    r[:, 0] = (r[:, 0] + 0.5 - top) * s - 0.5  # pixel centres sit at +0.5 in both grids
    r[:, 1] = (r[:, 1] + 0.5 - left) * s - 0.5
    r[:, 3:5] *= s
    return r


def unwindow_rects(rects: Any, window: tuple[int, int, int], out: int) -> Any:
    """Inverse of ``window_rects``: rectangles [..., 5] from window pixels to source pixels (np or jnp)."""
    top, left, size = window
    s = out / size
    row = (rects[..., 0] + 0.5) / s - 0.5 + top
    col = (rects[..., 1] + 0.5) / s - 0.5 + left
    xp = np if isinstance(rects, np.ndarray) else _jnp()
    return xp.stack([row, col, rects[..., 2], rects[..., 3] / s, rects[..., 4] / s], axis=-1)


def _jnp() -> Any:
    """jax.numpy, imported on use (the data pipeline itself does not need jax)."""
    import jax.numpy as jnp

    return jnp


def rot90_image(img: np.ndarray, k: int) -> np.ndarray:
    """Rotate an image [H,W,...] by k quarter turns counter-clockwise (as displayed)."""
    return np.ascontiguousarray(np.rot90(img, k % 4, axes=(0, 1)))


def rot90_rects(rects: np.ndarray, k: int, size: int) -> np.ndarray:
    """Rectangles after ``rot90_image`` of a square image of side ``size``."""
    r = np.array(rects, np.float32, copy=True).reshape(-1, 5)
    for _ in range(k % 4):  # np.rot90: pixel (row, col) -> (size-1-col, row); angle + pi/2
        r[:, 0], r[:, 1] = size - 1 - r[:, 1], r[:, 0].copy()
        r[:, 2] = (r[:, 2] + np.pi) % np.pi - np.pi / 2  # a + pi/2 wrapped into [-pi/2, pi/2)
    return r
