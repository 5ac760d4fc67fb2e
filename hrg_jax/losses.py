"""The training loss of the four maps (paper eq. 2): squared error per pixel, or the authors'
code's smooth-L1, and where the width map is regressed."""
from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

MAPS = ("pos", "cos", "sin", "width")


def _pixel_loss(diff: jax.Array, kind: str) -> jax.Array:
    if kind == "mse":
        return diff**2
    absd = jnp.abs(diff)
    return jnp.where(absd < 1.0, 0.5 * diff**2, absd - 0.5)


def map_loss(pred: jax.Array, target: jax.Array, kind: str, mask: jax.Array | None = None) -> jax.Array:
    """Mean per-pixel loss of one map: squared error (paper eq. 2) or smooth-L1 (authors' code);
    with ``mask``, the mean over the masked pixels only (0 where none is)."""
    per_pixel = _pixel_loss(pred - target, kind)
    if mask is None:
        return jnp.mean(per_pixel)
    mask = mask.astype(per_pixel.dtype)
    return jnp.sum(per_pixel * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def maps_loss(out: Mapping[str, jax.Array], batch: Mapping[str, jax.Array], kind: str,
              width_loss: str = "all") -> dict[str, jax.Array]:
    """The loss of each map. ``width_loss="grasp"`` regresses the opening only on the pixels
    whose Q target is positive (the only ones the decoder reads it at), instead of on every
    pixel, where the background's zeros pull the openings of a grasp region's edge down."""
    parts = {k: map_loss(out[k], batch[k], kind) for k in MAPS if k != "width"}
    mask = batch["pos"] > 0 if width_loss == "grasp" else None
    parts["width"] = map_loss(out["width"], batch["width"], kind, mask)
    return parts
