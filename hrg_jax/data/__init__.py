"""Datasets for hrg-jax: Jacquard, Cornell, Cornell RGB crops and the built-in synthetic set, one loader for all.

Entry points: ``build_dataset`` (what training calls) and ``Loader``; CLIs
``hrg_jax.data.synthetic``, ``hrg_jax.data.cornell_depth`` and ``hrg_jax.data.check``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hrg_jax.data.base import DatasetError, RawSample
from hrg_jax.data.cornell import CornellSource, cornell_folds
from hrg_jax.data.cornell_crops import CornellCropsSource, crop_splits
from hrg_jax.data.dataset import GraspDataset
from hrg_jax.data.jacquard import JacquardSource, split_by_object
from hrg_jax.data.loader import Loader
from hrg_jax.data.preprocess import input_channels, normalise_depth, normalise_rgb, protocol_crop_size
from hrg_jax.data.scan import drop, scan_indices
from hrg_jax.data import registry
from hrg_jax.data.registry import check_input_mode, has_splits, resolve_split

# Every registered dataset (each module above registers its own: hrg_jax.data.registry).
KINDS = registry.names()
__all__ = ["DatasetError", "RawSample", "CornellSource", "CornellCropsSource", "JacquardSource", "GraspDataset", "Loader",
           "build_dataset", "open_source", "cornell_folds", "split_by_object", "input_channels",
           "normalise_depth", "normalise_rgb", "resolve_split", "has_splits", "registry", "KINDS"]


def open_source(kind: str, data_dir: str | Path | None, *, depth: str = "perfect",
                skip_bad: bool = False) -> JacquardSource | CornellSource | CornellCropsSource:
    """A dataset reader (hrg_jax.data.registry); ``synthetic`` reads a generated set
    (hrg_jax.data.synthetic, Jacquard format)."""
    ds = registry.get(kind)
    if data_dir is None:
        raise ValueError(f"--dataset {kind} needs a data folder ({ds.missing_hint})")
    return ds.open(Path(data_dir), depth, skip_bad)


def build_dataset(kind: str = "synthetic", data_dir: str | Path | None = None, *, input_mode: str = "rgbd",
                  output_size: int = 224, depth: str = "perfect", crop: str = "center",
                  crop_size: int | None = None, split: str = "auto", fold: int = 0, n_folds: int = 5,
                  seed: int = 0, skip_bad: bool = False, zoom_range: tuple[float, float] = (0.5, 1.0),
                  augment: str = "quarter_zoom", scan: bool = True,
                  level_depth: bool = False) -> tuple[GraspDataset, GraspDataset]:
    """(train, validation) datasets with the published split and input protocol (docs/DATA.md).

    Jacquard / synthetic: 90/10 by sorted object folder, the whole image resized to
    ``output_size``. Cornell: fold ``fold`` of ``n_folds``-fold cross-validation, ``split`` =
    ``image`` or ``object``, seeded by ``seed``, a window of ``output_size`` px at native
    resolution, centred on the image (``crop='label_center'``: on the labels, which leaks).
    Cornell crops (RGB only): blocks of consecutive image ids, ``split`` = ``fixed`` (90/10) or
    ``image`` (fold ``fold`` of ``n_folds``, seeded), the whole crop resized. ``split='auto'``:
    the dataset's default (hrg_jax.data.registry). ``crop_size`` > 0 takes that window
    instead, resized to ``output_size``. ``scan``: check every
    sample's files first (hrg_jax.data.scan): bad ones raise, or are dropped under ``skip_bad``.
    ``level_depth``: the depth's table plane removed (hrg_jax.data.preprocess.level_depth).
    """
    split = resolve_split(kind, split)
    check_input_mode(kind, input_mode)
    src = open_source(kind, data_dir, depth=depth, skip_bad=skip_bad)
    meta = {"dataset": kind, "data_dir": str(getattr(src, "root", data_dir))}
    train_idx, val_idx, how = registry.get(kind).split(src, split, fold, n_folds, seed)
    meta.update(how)
    if scan:
        bad = scan_indices(src, np.concatenate([train_idx, val_idx]), rgb=input_mode != "d", depth=input_mode != "rgb")
        train_idx, val_idx = drop(train_idx, bad), drop(val_idx, bad)
    crop_size = protocol_crop_size(kind, output_size, crop_size)
    common = dict(output_size=output_size, input_mode=input_mode, crop=crop, crop_size=crop_size,
                  zoom_range=zoom_range, augment=augment, level=level_depth)
    return (GraspDataset(src, train_idx, meta=dict(meta), **common),
            GraspDataset(src, val_idx, meta=dict(meta), **common))
