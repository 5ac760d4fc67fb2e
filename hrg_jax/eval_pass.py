"""The evaluation pass shared by training's validation and evaluate.py: a pure step (losses and
per-image top-1 / top-n correctness by the exact metric) over fixed-shape, padded batches."""
from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

import jax
import numpy as np

from hrg_jax.grasp import Decoding, decode_batch
from hrg_jax.losses import MAPS, maps_loss
from hrg_jax.metrics import grasp_correct
from hrg_jax.placement import Placement, pad
from hrg_jax.tta import symmetric_forward

TRAIN_KEYS = ("image",) + MAPS
EVAL_KEYS = TRAIN_KEYS + ("grasps", "grasps_valid")


def make_eval_step(module: Any, loss: str, top_n: int, decoding: Decoding = Decoding(),
                   width_loss: str = "all", tta: str = "none") -> Callable:
    """The pure evaluation step: losses and per-image top-1 / top-n correctness (``tta``: the
    test-time symmetry group the maps are averaged over, hrg_jax.tta; ``decoding``: how the
    maps are read, grasp.Decoding)."""

    def step(variables: Mapping[str, Any], batch: Mapping[str, jax.Array]) -> dict[str, jax.Array]:
        out = symmetric_forward(lambda x: module.apply(variables, x, train=False), batch["image"], tta)
        dec = decode_batch(out, max_grasps=top_n, **decoding._asdict())
        gt, gv = batch["grasps"], batch["grasps_valid"]
        top1 = grasp_correct(dec.rects[:, :1], dec.valid[:, :1], gt, gv)
        topn = grasp_correct(dec.rects, dec.valid, gt, gv)
        # the training loss, one value an image
        per_image = jax.vmap(lambda o, b: sum(maps_loss(o, b, loss, width_loss).values()))
        losses = per_image({k: out[k] for k in MAPS}, {k: batch[k] for k in MAPS})
        return {"top1": top1, "topn": topn, "loss": losses}

    return step


def eval_batches(loader: Iterable[Mapping[str, np.ndarray]], placement: Placement,
                 batch_size: int) -> Iterator[tuple[Mapping[str, np.ndarray], int, dict[str, jax.Array]]]:
    """(host batch, real count, device batch padded to batch_size) for each batch of an
    evaluation loader: fixed shapes, so the last short batch does not recompile."""
    seen = False
    for batch in loader:
        seen = True
        count = len(batch["image"])
        padded = {k: pad(np.asarray(batch[k]), batch_size) for k in EVAL_KEYS}
        yield batch, count, placement.put_batch(padded, EVAL_KEYS)
    if not seen:
        raise ValueError("the evaluation split is empty")


def evaluate_loader(eval_step: Callable, variables: Any, loader: Iterable[Mapping[str, np.ndarray]],
                    placement: Placement, batch_size: int) -> dict[str, float]:
    """Top-1 / top-n accuracy and loss over an unaugmented loader (last batch padded, masked)."""
    top1, topn, losses, n = 0, 0, 0.0, 0
    for _, count, dev in eval_batches(loader, placement, batch_size):
        out = jax.tree_util.tree_map(lambda a: np.asarray(a)[:count], eval_step(variables, dev))
        top1 += int(out["top1"].sum())
        topn += int(out["topn"].sum())
        losses += float(out["loss"].sum())
        n += count
    return {"accuracy": top1 / n, "accuracy_topn": topn / n, "loss": losses / n, "n_images": n}
