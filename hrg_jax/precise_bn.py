"""Precise BatchNorm statistics: after the last step, every BatchNorm's running mean and
variance are re-estimated as the equal-weight average over whole epochs of training batches.

During training each BatchNorm keeps PyTorch's running estimate (momentum 0.1, docs/FACTS.md
§4): an exponential average dominated by the last ten or so batches, 160 images of a 16-image
batch, under the training's augmentation. The network evaluation sees is then the last
optimiser step's weights with statistics of whichever few batches came last. Re-estimating
them over every training batch of one or more extra epochs ("precise BN", Wu & Johnson 2021,
"Rethinking 'Batch' in BatchNorm") removes that part of the noise and leaves the weights
alone; on the Cornell folds it moved no count (docs/RESULTS.md "Precise BatchNorm statistics").

Each batch is run in training mode (every BatchNorm normalises with its own batch's moments,
as in training), and the moments each layer saw are read back through the ``batch_moments``
collection that ``hrg_jax.models.layers.BatchNorm`` sows; the new statistics are their
means over the images, the variance unbiased per batch as the running estimate is.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

MOMENTS = "batch_moments"  # the collection hrg_jax.models.layers.BatchNorm sows in training mode


def make_moments_fn(module: Any) -> Callable[[Mapping[str, Any], jax.Array], dict[str, Any]]:
    """The pure ``(variables, images) -> moments``: each BatchNorm's batch mean and unbiased
    variance, in the layout of ``variables["batch_stats"]``."""

    def moments(variables: Mapping[str, Any], images: jax.Array) -> dict[str, Any]:
        _, state = module.apply(dict(variables), images, train=True, mutable=["batch_stats", MOMENTS])
        sown = state.get(MOMENTS, {})

        def one(path: Any, value: tuple[jax.Array, ...]) -> jax.Array:
            if len(value) != 1:  # a BatchNorm called twice in one pass: its statistics are ambiguous
                raise ValueError(f"BatchNorm {jax.tree_util.keystr(path)} ran {len(value)} times in one pass")
            return value[0]

        return jax.tree_util.tree_map_with_path(one, sown, is_leaf=lambda v: isinstance(v, tuple))

    return moments


def recalibrate(module: Any, variables: Mapping[str, Any], batches: Iterable[Mapping[str, np.ndarray]],
                put: Callable[[np.ndarray], jax.Array] = jnp.asarray,
                jit: Callable[[Callable], Callable] = jax.jit) -> dict[str, Any]:
    """``variables`` with ``batch_stats`` replaced by the image-weighted mean of the moments of
    every batch of ``batches`` (each a dict with "image" [N, H, W, C]); ``put`` places a batch's
    images (the run's device placement), ``jit`` compiles the moments function."""
    old = variables.get("batch_stats")
    if not jax.tree_util.tree_leaves(old):
        raise ValueError("precise BatchNorm statistics: this model has no BatchNorm layers")
    moments_fn = jit(make_moments_fn(module))
    sums: Any = None
    n_images = 0
    for batch in batches:
        n = int(len(batch["image"]))
        m = moments_fn(variables, put(batch["image"]))
        scaled = jax.tree_util.tree_map(lambda v: np.asarray(v, np.float64) * n, m)
        sums = scaled if sums is None else jax.tree_util.tree_map(np.add, sums, scaled)
        n_images += n
    if sums is None:
        raise ValueError("precise BatchNorm statistics: no batches to estimate them on")
    new = jax.tree_util.tree_map(lambda s: (s / n_images).astype(np.float32), sums)
    if jax.tree_util.tree_structure(new) != jax.tree_util.tree_structure(old):
        raise ValueError("precise BatchNorm statistics: the layers sown do not match the model's batch_stats "
                         "(a BatchNorm without hrg_jax.models.layers.BatchNorm's sow?)")
    return {**variables, "batch_stats": new}
