"""Datasets by name, like models (docs/DATA.md).

Each dataset module registers one ``Dataset``: how to open its folder, its splits (and what
``--split auto`` means), its input modes, its evaluation window and its pixel scale. Adding a
dataset is one module that calls ``register`` plus its import line in hrg_jax/data/__init__.py.
This module imports no dataset: it is the table they fill.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# (source, split, fold, n_folds, seed) -> (train indices, validation indices, what the split was)
SplitFn = Callable[[Any, str, int, int, int], tuple[np.ndarray, np.ndarray, dict[str, Any]]]


@dataclass(frozen=True)
class Dataset:
    """One dataset: ``open(root, depth, skip_bad)`` gives its reader, ``split`` its train and
    validation indices."""

    name: str
    open: Callable[[Path, str, bool], Any]
    split: SplitFn
    # --split values, the first the default; () for one fixed split (which takes none of them)
    splits: tuple[str, ...] = ()
    rgb_only: bool = False  # no depth images in the dataset
    # The published protocol's input: a window of image_size px at native resolution (Cornell),
    # else the whole image (its shorter side) resized to image_size.
    native_window: bool = False
    # Metres per native pixel at the objects (an estimate, docs/DATA.md), or None.
    m_per_px: float | None = None
    # For crops cut from full frames: the frames' record ({dataset, shape, window}) and the crops'
    # size in px; a crops model sees a frame through that centred window (docs/DATA.md).
    frame: dict[str, Any] | None = None
    crop_px: int | None = None
    builtin: bool = False  # generated here (the built-in data), not a real dataset
    # Where to get data when none is given (the error's hint).
    missing_hint: str = "it cannot be downloaded here; leave --dataset unset to use the built-in synthetic data"


_REGISTRY: dict[str, Dataset] = {}


def register(dataset: Dataset) -> Dataset:
    """Add a dataset under its name (once)."""
    if dataset.name in _REGISTRY:
        raise ValueError(f"dataset {dataset.name!r} is registered twice")
    _REGISTRY[dataset.name] = dataset
    return dataset


def names() -> tuple[str, ...]:
    """The registered datasets' names."""
    return tuple(_REGISTRY)


def real_names() -> tuple[str, ...]:
    """The registered real datasets (not the built-in data)."""
    return tuple(n for n, d in _REGISTRY.items() if not d.builtin)


def has_split(kind: str, split: str) -> bool:
    """Whether a dataset takes ``--split split``."""
    ds = find(kind)
    return ds is not None and split in ds.splits


def find(name: str) -> Dataset | None:
    """The dataset of that name, or None."""
    return _REGISTRY.get(name)


def get(name: str) -> Dataset:
    """The dataset of that name; a clear error naming the datasets."""
    if name not in _REGISTRY:
        raise ValueError(f"dataset must be one of the registered datasets {names()}, got {name!r}")
    return _REGISTRY[name]


def resolve_split(kind: str, split: str) -> str:
    """The split a dataset uses for ``--split`` (``auto``: its default); a clear error if it has none such."""
    ds = find(kind)
    allowed = ds.splits if ds is not None else ()
    if not allowed:
        return split
    if split == "auto":
        return allowed[0]
    if split not in allowed:
        raise ValueError(f"--dataset {kind} takes --split {' or '.join(allowed)} (or auto), got {split!r}")
    return split


def has_splits(kind: str) -> bool:
    """Whether a dataset takes --split values (folds) rather than one fixed split."""
    ds = find(kind)
    return bool(ds is not None and ds.splits)


def check_input_mode(kind: str, input_mode: str) -> None:
    """A clear error when a dataset lacks the channels an input mode reads."""
    ds = find(kind)
    if ds is not None and ds.rgb_only and input_mode != "rgb":
        raise ValueError(f"--dataset {kind} holds RGB images only: use --input rgb (got {input_mode!r})")
