"""Seeded augmentation: the public code's policy (docs/FACTS.md §4: rotations by k*90 deg and a
zoom about the centre) and the "affine" policy for real RGB crops (any rotation, a mirror,
scale, shift and colour; docs/DATA.md).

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


POLICIES: tuple[str, ...] = ("quarter_zoom", "affine")


@dataclass(frozen=True)
class Augmentation:
    """One sample's transform: ``k_rot`` quarter turns counter-clockwise and a zoom factor of the
    source window; then, in the resized window (the "affine" policy), a left-right mirror, a
    rotation by ``angle`` (radians, counter-clockwise as displayed) and a ``scale`` about the
    centre, a ``shift`` (rows, cols in output pixels) and a colour change of RGB."""

    k_rot: int = 0
    zoom: float = 1.0
    flip: bool = False
    angle: float = 0.0
    scale: float = 1.0
    shift: tuple[float, float] = (0.0, 0.0)
    colour: "ColourJitter | None" = None

    @property
    def is_affine(self) -> bool:
        """Whether the output-grid transform differs from the identity."""
        return self.flip or self.angle != 0.0 or self.scale != 1.0 or self.shift != (0.0, 0.0)


@dataclass(frozen=True)
class ColourJitter:
    """A colour change of an RGB image (values 0-255): contrast and saturation about the image's
    own mean and grey, per-channel gains (white balance), brightness, and Gaussian pixel noise
    drawn from ``noise_seed``."""

    contrast: float = 1.0
    saturation: float = 1.0
    gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    brightness: float = 0.0
    noise: float = 0.0
    noise_seed: int = 0


@dataclass(frozen=True)
class AffineRanges:
    """Ranges of the "affine" policy. The Cornell crops are real views at one camera height,
    already rotated by a random angle and shifted (docs/DATA.md): any rotation, a mirror, a
    mild scale and shift, and the colour of other lights and cameras."""

    scale: tuple[float, float] = (0.9, 1.1)
    shift: float = 0.08            # of the output size, each axis
    contrast: tuple[float, float] = (0.7, 1.3)
    saturation: tuple[float, float] = (0.6, 1.4)
    gain: tuple[float, float] = (0.9, 1.1)
    brightness: tuple[float, float] = (-25.0, 25.0)
    noise: tuple[float, float] = (0.0, 4.0)


IDENTITY = Augmentation()


def sample_augmentation(rng: np.random.Generator, zoom_range: tuple[float, float] = (0.5, 1.0),
                        rotate: bool = True) -> Augmentation:
    """Draw a rotation from {0, 90, 180, 270} deg and a zoom uniform in ``zoom_range``."""
    k = int(rng.integers(0, 4)) if rotate else 0
    zoom = float(rng.uniform(*zoom_range)) if zoom_range[0] < zoom_range[1] else float(zoom_range[0])
    return Augmentation(k, zoom)


def sample_affine(rng: np.random.Generator, size: int, ranges: AffineRanges = AffineRanges()) -> Augmentation:
    """Draw the "affine" policy's transform for an output of ``size`` px."""
    flip = bool(rng.integers(0, 2))
    angle = float(rng.uniform(-np.pi, np.pi))
    scale = float(rng.uniform(*ranges.scale))
    shift = tuple(float(v) for v in rng.uniform(-ranges.shift, ranges.shift, 2) * size)
    colour = ColourJitter(float(rng.uniform(*ranges.contrast)), float(rng.uniform(*ranges.saturation)),
                          tuple(float(v) for v in rng.uniform(*ranges.gain, 3)),
                          float(rng.uniform(*ranges.brightness)), float(rng.uniform(*ranges.noise)),
                          int(rng.integers(0, 2**31 - 1)))
    return Augmentation(flip=flip, angle=angle, scale=scale, shift=shift, colour=colour)


def output_affine(aug: Augmentation, size: int) -> np.ndarray:
    """The 2x3 matrix (cv2.warpAffine's, pixel-index (col, row) coordinates) of ``aug``'s mirror,
    rotation, scale and shift of a ``size`` px image."""
    c = (size - 1) / 2.0
    flip = np.array([[-1.0, 0.0, size - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) if aug.flip else np.eye(3)
    rot = np.vstack([cv2.getRotationMatrix2D((c, c), float(np.degrees(aug.angle)), aug.scale), [0.0, 0.0, 1.0]])
    m = rot @ flip
    m[0, 2] += aug.shift[1]
    m[1, 2] += aug.shift[0]
    return m[:2]


def warp_image(img: np.ndarray, aug: Augmentation) -> np.ndarray:
    """``img`` [S,S,...] under ``output_affine`` (bilinear, edges repeated like the crops' own
    padding); ``img`` itself when ``aug`` moves nothing."""
    if not aug.is_affine:
        return img
    size = img.shape[0]
    out = cv2.warpAffine(np.ascontiguousarray(img), output_affine(aug, size), (size, size),
                         flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(img.shape)


def warp_rects(rects: np.ndarray, aug: Augmentation, size: int) -> np.ndarray:
    """Rectangles [G,5] after ``warp_image``: centres moved, angle mirrored then turned, sizes scaled."""
    if not aug.is_affine:
        return rects
    r = np.array(rects, np.float64, copy=True).reshape(-1, 5)
    m = output_affine(aug, size)
    x, y = r[:, 1].copy(), r[:, 0].copy()
    r[:, 1] = m[0, 0] * x + m[0, 1] * y + m[0, 2]
    r[:, 0] = m[1, 0] * x + m[1, 1] * y + m[1, 2]
    angle = -r[:, 2] if aug.flip else r[:, 2]  # a mirror reverses the angle; the turn adds to it
    r[:, 2] = (angle + aug.angle + np.pi / 2) % np.pi - np.pi / 2
    r[:, 3:5] *= aug.scale
    return r.astype(np.float32)


def jitter_colour(rgb: np.ndarray, jit: ColourJitter | None) -> np.ndarray:
    """An RGB image [H,W,3] (0-255) with ``jit``'s colour change, float32 clipped to 0-255
    (``rgb`` itself without one)."""
    if jit is None:
        return rgb
    x = np.asarray(rgb, np.float32)
    grey = x @ np.array([0.299, 0.587, 0.114], np.float32)
    x = grey[..., None] + jit.saturation * (x - grey[..., None])
    x = (x - grey.mean()) * jit.contrast + grey.mean() + jit.brightness
    x = x * np.asarray(jit.gains, np.float32)
    if jit.noise > 0:
        x = x + np.random.default_rng(jit.noise_seed).normal(0.0, jit.noise, x.shape).astype(np.float32)
    return np.clip(x, 0.0, 255.0)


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
