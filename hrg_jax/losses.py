"""The training loss of the four maps (paper eq. 2): squared error per pixel, or the authors'
code's smooth-L1, and where (and in which units) the width map is regressed."""
from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from hrg_jax.models.layers import LOG_WIDTH_UNITS

MAPS = ("pos", "cos", "sin", "width")
# Where the width map is regressed: every pixel (paper eq. 2), the pixels whose Q target is
# positive, or those in log units (the model's "log" width map, hrg_jax.models.layers).
WIDTH_LOSSES = ("all", "grasp", "grasp_log")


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
    pixel, where the background's zeros pull the openings of a grasp region's edge down.
    ``"grasp_log"`` does so on ln(map) / LOG_WIDTH_UNITS (the model must give a "log" width
    map, whose log is its head's output): an opening's error counts by its ratio to the label's,
    as the rectangle metric counts it, instead of in pixels, where small openings regress to the
    mean."""
    parts = {k: map_loss(out[k], batch[k], kind) for k in MAPS if k != "width"}
    mask = batch["pos"] > 0 if width_loss in ("grasp", "grasp_log") else None
    if width_loss == "grasp_log":
        # Off the grasp pixels the targets are 0: their logs stay finite, and the mask drops them.
        log = lambda m: jnp.log(jnp.maximum(m.astype(jnp.float32), 1e-30)) / LOG_WIDTH_UNITS  # noqa: E731
        parts["width"] = map_loss(log(out["width"]), log(batch["width"]), kind, mask)
    else:
        parts["width"] = map_loss(out["width"], batch["width"], kind, mask)
    return parts
