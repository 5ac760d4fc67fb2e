"""Depth-sensor model of the built-in data: what a real depth camera does to perfect depth.

Real depth (Cornell's Kinect, a RealSense on a wrist) is noisy, quantised, has holes at depth
edges and in dark or shiny patches, and may be stored as range (distance along the ray)
rather than z-depth: Cornell's TIFFs are sqrt(x^2+y^2+z^2) of the point cloud, so a flat table
is a bowl. Each draw comes from the image's own generator, so an image is the same bits for
the same (seed, index). Holes are written as 0 and filled at load time by the same rule as
real data (hrg_jax.data.preprocess.fill_depth_holes), or inpainted as Cornell's are.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hrg_jax.data.cornell_depth import inpaint  # the real Cornell TIFFs' hole filling


@dataclass(frozen=True)
class SensorConfig:
    """Noise, quantisation, holes and depth convention of the simulated sensor."""

    noise_k: float = 0.0015     # Gaussian noise sigma = k * z^2 (m): structured light / stereo
    quant_k: float = 0.0028     # depth step = q * z^2 (m): disparity quantisation (Kinect ~ 1/8 px)
    edge_hole_prob: float = 0.5  # chance a pixel at a depth edge is a hole (shadows, mixed pixels)
    edge_threshold: float = 0.01  # depth jump (m) between neighbours that makes an edge
    hole_blobs: int = 3          # up to this many random hole blobs (dark or specular patches)
    range_prob: float = 0.3      # chance the image stores range (Cornell) instead of z-depth
    inpaint_prob: float = 0.8    # chance holes are inpainted as Cornell's conversion does (else left 0)


PERFECT = SensorConfig(noise_k=0.0, quant_k=0.0, edge_hole_prob=0.0, hole_blobs=0, range_prob=0.0, inpaint_prob=0.0)


def sensor_depth(z_depth: np.ndarray, ranges: np.ndarray, rng: np.random.Generator,
                 sc: SensorConfig = SensorConfig()) -> np.ndarray:
    """Sensor depth (float32 metres, holes 0) from perfect z-depth and ray ranges [H, W].

    Draws, in order: range-or-z, noise, edge holes, blobs, inpainting (Cornell's conversion
    inpaints its holes; Jacquard's stereo depth keeps them as 0, filled at load time).
    """
    use_range = rng.random() < sc.range_prob
    depth = np.where(ranges > 0, ranges, 0.0) if use_range else np.asarray(z_depth, np.float64)
    valid = depth > 0
    noise = rng.normal(0.0, 1.0, depth.shape) * sc.noise_k * depth ** 2
    out = depth + noise
    if sc.quant_k > 0:
        step = np.maximum(sc.quant_k * depth ** 2, 1e-6)
        out = np.round(out / step) * step
    gy, gx = np.gradient(np.asarray(z_depth, np.float64))
    edges = np.hypot(gx, gy) > sc.edge_threshold
    holes = edges & (rng.random(depth.shape) < sc.edge_hole_prob)
    blobs = np.zeros(depth.shape, np.uint8)
    for _ in range(int(rng.integers(0, sc.hole_blobs + 1))):
        centre = tuple(int(v) for v in rng.integers(0, depth.shape[0], 2))
        axes = tuple(int(v) for v in rng.integers(1, max(2, depth.shape[0] // 20), 2))
        cv2.ellipse(blobs, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    out = np.where(holes | (blobs > 0) | ~valid, 0.0, out).astype(np.float32)
    if rng.random() < sc.inpaint_prob and (out == 0).any() and (out > 0).any():
        out = inpaint(out).astype(np.float32)
    return out
