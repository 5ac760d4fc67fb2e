"""Start-up scan of a dataset split: every label file parsed, every image file present and whole.

Training on a real dataset of 54k scenes should not die hours into an epoch on the first bad
file. The scan runs before the first step (a few seconds per 10k samples: labels are parsed,
images only checked for their signature and end marker). Without ``skip_bad`` any bad sample
stops the run at once with the list of bad files; with it they are dropped from the split,
counted and named (the source's BadLog, written to the workdir by training and evaluation).
"""
from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from hrg_jax.data.base import DatasetError

log = logging.getLogger("hrg_jax.data")
MAX_LISTED = 20  # bad files named in the error message (all are in the BadLog)


def scan_indices(source: Any, indices: np.ndarray, *, rgb: bool, depth: bool, workers: int = 4) -> set[int]:
    """Source indices among ``indices`` whose files are bad; raises unless ``source.skip_bad``.

    ``source.check(i, rgb=, depth=)`` raises DatasetError for a bad sample (and, under
    skip_bad, records bad label lines itself while keeping the sample).
    """
    indices = [int(i) for i in np.unique(np.asarray(indices, np.int64))]

    def one(i: int) -> DatasetError | None:
        try:
            source.check(i, rgb=rgb, depth=depth)
        except DatasetError as err:
            return err
        return None

    with ThreadPoolExecutor(max(1, workers), thread_name_prefix="hrg-scan") as pool:
        errors = {i: e for i, e in zip(indices, pool.map(one, indices)) if e is not None}
    if errors and not source.skip_bad:
        listed = "\n".join(f"  {e}" for e in list(errors.values())[:MAX_LISTED])
        more = f"\n  ... and {len(errors) - MAX_LISTED} more" if len(errors) > MAX_LISTED else ""
        raise DatasetError(getattr(source, "root", "dataset"),
                           f"{len(errors)} of {len(indices)} samples are unusable (start-up scan):\n{listed}{more}\n"
                           "fix or remove them, or rerun with --skip-bad to skip and count them")
    for err in errors.values():
        source.bad.add(err)
    if errors:
        log.warning("start-up scan: skipping %d of %d samples (skip_bad=True)", len(errors), len(indices))
    return set(errors)


def drop(indices: np.ndarray, bad: set[int]) -> np.ndarray:
    """``indices`` without the bad ones, order kept."""
    indices = np.asarray(indices, np.int64)
    return indices[~np.isin(indices, np.fromiter(bad, np.int64, len(bad)))] if bad else indices
