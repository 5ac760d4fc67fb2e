"""The pure JAX image-to-grasps core: preprocessing, decoding, camera frame (jit, vmap, export).

One code path for the predictor, its exported program and the simulator's perception:
``network_input`` reproduces the training pipeline (hrg_jax.data.preprocess.prepare: fill
holes on the full image, centred window, cv2-exact resize as two weight matrices, normalise)
and ``decode`` turns the network maps into ranked rectangles in the *source* image's pixels.
Camera frame (OpenCV): x right, y down, z forward along the optical axis, metres.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from hrg_jax import grasp as hgrasp
from hrg_jax.data import preprocess
from hrg_jax.data.augment import resize_weights, unwindow_rects
from hrg_jax.predict import exported

MAPS = ("pos", "cos", "sin", "width")
HOLE_WINDOW = 3  # a grasp centre on a depth hole takes the nearest surface within +-3 px


@dataclass(frozen=True)
class Protocol:
    """How a model's inputs are made (model.json "preprocess"): window, scale and channels."""

    input: str = "d"
    image_size: int = 224
    crop_size: int | None = None  # source-pixel side of the centred window; None: the shorter side
    dataset: str = "unknown"
    level: bool = False  # depth with its table plane removed (model.json "level_depth")

    @property
    def needs_depth(self) -> bool:
        """Whether the network reads the depth channel."""
        return exported.reads_depth(self.input)

    @property
    def needs_rgb(self) -> bool:
        """Whether the network reads RGB channels."""
        return exported.reads_rgb(self.input)

    def window(self, shape: tuple[int, int]) -> tuple[int, int, int]:
        """The (top, left, size) source window of an image of this shape (training's crop_window)."""
        return preprocess.crop_window(tuple(shape), "center", self.crop_size)


def min_distance_for(image_size: int, at_224: int = hgrasp.MIN_DISTANCE) -> int:
    """Peak separation at the network's resolution: ``at_224`` px (20, docs/FACTS.md §1) at 224, scaled."""
    return max(1, round(at_224 * image_size / 224))


def _resize(img: jax.Array, shape: tuple[int, int], window: tuple[int, int, int], out: int) -> jax.Array:
    """``crop_resize`` of an [H, W] or [H, W, C] array in JAX (a slice when no resize is needed)."""
    top, left, size = window
    h, w = shape
    if size == out and top >= 0 and left >= 0 and top + size <= h and left + size <= w:
        return img[top:top + size, left:left + size]  # cv2 INTER_LINEAR at scale 1 is the identity
    rh = jnp.asarray(resize_weights(h, top, size, out), jnp.float32)
    rw = jnp.asarray(resize_weights(w, left, size, out), jnp.float32)
    hi = jax.lax.Precision.HIGHEST  # no TF32 on accelerators: the weights must match cv2
    rows = jnp.tensordot(rh, img.astype(jnp.float32), axes=(1, 0), precision=hi)  # [out, W, ...]
    return jnp.moveaxis(jnp.tensordot(rw, rows, axes=(1, 1), precision=hi), 0, 1)  # [out, out, ...]


def network_input(depth: jax.Array | None, rgb: jax.Array | None, protocol: Protocol) -> jax.Array:
    """One raw image (depth [H,W] metres, holes 0/NaN; rgb [H,W,3] uint8) -> input [S,S,C]."""
    src = depth if depth is not None else rgb
    shape = tuple(src.shape[:2])
    window, out = protocol.window(shape), protocol.image_size
    chans = []
    if protocol.needs_depth:  # prepare(): holes filled on the full image, then the window
        d = _resize(preprocess.fill_depth_holes(depth, xp=jnp), shape, window, out)
        d = preprocess.level_depth(d, xp=jnp) if protocol.level else d
        chans.append(preprocess.normalise_depth(d, xp=jnp)[..., None])
    if protocol.needs_rgb:
        c = _resize(rgb, shape, window, out)
        if rgb.dtype == jnp.uint8:  # training resizes uint8 with cv2, which rounds to uint8
            c = jnp.clip(jnp.round(c), 0, 255)
        chans.append(preprocess.normalise_rgb(c, xp=jnp))
    return jnp.concatenate(chans, axis=-1)


def decode(maps: dict[str, jax.Array], shape: tuple[int, int], protocol: Protocol, *, top_k: int,
           threshold: float = hgrasp.THRESHOLD, min_distance: int | None = None,
           decoding: hgrasp.Decoding = hgrasp.Decoding()) -> hgrasp.Decoded:
    """One image's maps [S,S] -> top_k rectangles in the source image's pixels (paper §II-A),
    read as ``decoding`` says (the model's model.json, grasp.spec_decoding)."""
    md = min_distance_for(protocol.image_size) if min_distance is None else min_distance
    dec = hgrasp.decode_with_scores(*(maps[k] for k in MAPS), max_grasps=top_k, min_distance=md,
                                    threshold=threshold, **decoding._asdict())
    rects = unwindow_rects(dec.rects, protocol.window(shape), protocol.image_size)
    return hgrasp.Decoded(jnp.where(dec.valid[:, None], rects, 0.0), dec.valid, dec.scores)


def surface_depth(depth: jax.Array, row: jax.Array, col: jax.Array) -> jax.Array:
    """z at pixel (row, col) of a raw depth image; on a hole the nearest surface nearby, else NaN."""
    h, w = depth.shape
    r = jnp.clip(jnp.round(row).astype(jnp.int32), 0, h - 1)
    c = jnp.clip(jnp.round(col).astype(jnp.int32), 0, w - 1)
    k = HOLE_WINDOW
    padded = jnp.pad(depth.astype(jnp.float32), k, constant_values=jnp.nan)
    patch = jax.lax.dynamic_slice(padded, (r, c), (2 * k + 1, 2 * k + 1))
    ok = jnp.isfinite(patch) & (patch > 0)
    nearest = jnp.min(jnp.where(ok, patch, jnp.inf))
    return jnp.where(ok[k, k], patch[k, k], jnp.where(jnp.isfinite(nearest), nearest, jnp.nan))


def camera_grasps(rects: jax.Array, depth: jax.Array, intr: jax.Array) -> dict[str, jax.Array]:
    """Rectangles [K,5] (source pixels) + raw depth + (fx, fy, cx, cy) -> OpenCV camera-frame grasps.

    cx, cy in pixel-index units (a pixel's centre is an integer, OpenCV/ROS ``K``). The centre
    is on the visible surface; the approach is +z (into the scene, a top-down planar grasp as
    in paper §II-A); yaw is the opening axis' angle from +x towards +y about +z.
    """
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    row, col, angle, length, jaw = (rects[:, i] for i in range(5))
    z = jax.vmap(surface_depth, in_axes=(None, 0, 0))(depth, row, col)
    centre = jnp.stack([(col - cx) / fx * z, (row - cy) / fy * z, z], axis=-1)
    # image opening direction (d_row, d_col) = (-sin a, cos a) -> camera (dx, dy) ∝ (cos a/fx, -sin a/fy)
    ox, oy = jnp.cos(angle) / fx, -jnp.sin(angle) / fy
    jx, jy = jnp.sin(angle) / fx, jnp.cos(angle) / fy  # jaw direction (d_row, d_col) = (cos a, sin a)
    on, jn = jnp.hypot(ox, oy), jnp.hypot(jx, jy)
    axis = jnp.stack([ox / on, oy / on, jnp.zeros_like(ox)], axis=-1)
    yaw = hgrasp.wrap_angle(jnp.arctan2(oy, ox))
    approach = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], jnp.float32), centre.shape)
    return {"centre": centre, "approach": approach, "opening_axis": axis, "yaw": yaw,
            "opening_m": length * z * on, "jaw_m": jaw * z * jn}


def image_to_grasps(apply: Any, variables: Any, depth: jax.Array, rgb: jax.Array | None,
                    intrinsics: jax.Array, protocol: Protocol, *, top_k: int,
                    threshold: float = hgrasp.THRESHOLD, min_distance: int | None = None,
                    decoding: hgrasp.Decoding = hgrasp.Decoding(), with_maps: bool = False) -> dict[str, jax.Array]:
    """Batched raw images (depth [B,H,W], rgb [B,H,W,3] or None, intrinsics [B,4]) -> grasp arrays.

    ``apply(variables, x_nhwc) -> {pos, cos, sin, width}`` is the network in evaluation mode.
    Intrinsics of NaN give NaN camera fields. Pure: jit, vmap and jax.export trace it whole.
    """
    shape = tuple(depth.shape[1:3])
    prep = lambda d, c: network_input(d, c, protocol)
    x = jax.vmap(prep)(depth, rgb) if rgb is not None else jax.vmap(lambda d: prep(d, None))(depth)
    out = apply(variables, x)
    dec = jax.vmap(lambda *m: decode(dict(zip(MAPS, m)), shape, protocol, top_k=top_k, threshold=threshold,
                                     min_distance=min_distance, decoding=decoding))(*(out[k] for k in MAPS))
    res = {"rects": dec.rects, "quality": dec.scores, "valid": dec.valid}
    res.update(jax.vmap(camera_grasps)(dec.rects, depth, intrinsics))
    if with_maps:
        res.update({f"map_{k}": out[k] for k in MAPS})
    return res
