"""Batched, seeded, resumable loader (docs/CONTRACTS.md batches).

Determinism: the epoch's order comes from ``default_rng([seed, 0, epoch])`` and each sample's
augmentation from ``default_rng([seed, 1, epoch, sample_index])`` (sample_index = the
source's index), so batches depend only on (seed, epoch, position): the same for any worker
count, and a run restored from ``state()`` yields the batches it would have had.

Workers are threads: decoding (cv2), resizing and warping release the GIL, nothing is pickled,
and no process is forked from a JAX program (fork after JAX starts its threads can deadlock).
On 2 cores 2 threads give most of the speed-up (benchmarks/data.py measures it).
"""
from __future__ import annotations

import logging
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Iterator

import numpy as np

from hrg_jax.data.base import DatasetError
from hrg_jax.data.dataset import GraspDataset
from hrg_jax.grasp import WIDTH_SCALE, draw_targets

log = logging.getLogger("hrg_jax.data")


def pad_grasps(rects: np.ndarray, max_grasps: int) -> tuple[np.ndarray, np.ndarray]:
    """Rectangles padded to [max_grasps,5] and their validity mask.

    A sample with more rectangles keeps an evenly spaced, deterministic subset of them (for
    the metric only; target maps are drawn from all of them).
    """
    rects = np.asarray(rects, np.float32).reshape(-1, 5)
    if len(rects) > max_grasps:
        rects = rects[(np.arange(max_grasps) * len(rects)) // max_grasps]
    out = np.zeros((max_grasps, 5), np.float32)
    out[: len(rects)] = rects
    valid = np.zeros(max_grasps, bool)
    valid[: len(rects)] = True
    return out, valid


class Loader:
    """Iterates batches of a GraspDataset; one ``iter()`` is the rest of the current epoch."""

    def __init__(self, dataset: GraspDataset, batch_size: int, seed: int = 0, train: bool = True,
                 num_workers: int = 2, drop_last: bool | None = None, max_grasps: int = 256,
                 prefetch: int = 2, width_scale: float = WIDTH_SCALE, q_target: str = "third") -> None:
        """Training: per-epoch shuffle and augmentation; validation: fixed order, none."""
        if len(dataset) == 0:
            raise ValueError("empty dataset split: no samples to load")
        self.dataset, self.batch_size, self.seed, self.train = dataset, int(batch_size), int(seed), train
        self.num_workers, self.max_grasps, self.prefetch = int(num_workers), int(max_grasps), int(prefetch)
        self.drop_last = train if drop_last is None else drop_last
        self.width_scale, self.q_target = width_scale, q_target
        self.skipped = 0
        self._epoch, self._batch = 0, 0
        if self.drop_last and len(dataset) < self.batch_size:
            raise ValueError(f"batch_size {batch_size} exceeds the {len(dataset)} samples with drop_last")

    def __len__(self) -> int:
        """Batches per epoch."""
        n, b = len(self.dataset), self.batch_size
        return n // b if self.drop_last else -(-n // b)

    def state(self) -> dict:
        """Position of the next batch: {'epoch', 'batch'} (store it in checkpoints)."""
        return {"epoch": self._epoch, "batch": self._batch}

    def restore(self, state: dict) -> None:
        """Continue from a ``state()``: the next batch is the one that would have come next."""
        self._epoch, self._batch = int(state["epoch"]), int(state["batch"])

    def order(self, epoch: int) -> np.ndarray:
        """Dataset positions in the order of ``epoch``."""
        n = len(self.dataset)
        return np.random.default_rng([self.seed, 0, epoch]).permutation(n) if self.train else np.arange(n)

    def sample(self, pos: int, epoch: int) -> dict:
        """One processed sample; under skip_bad a bad one is replaced by the next good one."""
        src = self.dataset.source
        for attempt in range(len(self.dataset)):
            p = (pos + attempt) % len(self.dataset)
            index = int(self.dataset.indices[p])
            rng = np.random.default_rng([self.seed, 1, epoch, index]) if self.train else None
            try:
                image, rects = self.dataset.example(p, rng)
                break
            except DatasetError as err:
                if not src.skip_bad:
                    raise
                src.bad.add(err)
                self.skipped += 1
        else:
            raise DatasetError(getattr(src, "root", "dataset"), "every sample is bad")
        size = self.dataset.output_size
        maps = draw_targets(rects, (size, size), width_scale=self.width_scale, q_target=self.q_target)
        inside = (rects[:, 0] >= 0) & (rects[:, 0] <= size - 1) & (rects[:, 1] >= 0) & (rects[:, 1] <= size - 1)
        grasps, valid = pad_grasps(rects[inside], self.max_grasps)
        return {"image": image, **maps, "grasps": grasps, "grasps_valid": valid, "index": np.int64(index)}

    @staticmethod
    def collate(samples: list[dict]) -> dict[str, np.ndarray]:
        """Stack samples into a batch of numpy arrays."""
        return {k: np.stack([s[k] for s in samples]) for k in samples[0]}

    def _positions(self, epoch: int, batch: int) -> np.ndarray:
        """Dataset positions of one batch."""
        b = self.batch_size
        return self.order(epoch)[batch * b:(batch + 1) * b]

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        """Yield the remaining batches of the current epoch, then move to the next epoch."""
        epoch, n_batches = self._epoch, len(self)
        if self.num_workers <= 0:
            for b in range(self._batch, n_batches):
                batch = self.collate([self.sample(int(p), epoch) for p in self._positions(epoch, b)])
                self._batch = b + 1
                yield batch
        else:
            with ThreadPoolExecutor(self.num_workers, thread_name_prefix="hrg-data") as pool:
                queue: deque[list[Future]] = deque()
                nxt = self._batch
                for b in range(self._batch, n_batches):
                    while nxt < n_batches and len(queue) <= self.prefetch:
                        queue.append([pool.submit(self.sample, int(p), epoch) for p in self._positions(epoch, nxt)])
                        nxt += 1
                    batch = self.collate([f.result() for f in queue.popleft()])
                    self._batch = b + 1
                    yield batch
        self._epoch, self._batch = epoch + 1, 0
        if self.skipped:
            log.warning("skipped %d bad samples so far (skip_bad=True)", self.skipped)

    def forever(self) -> Iterator[dict[str, np.ndarray]]:
        """Batches across epochs without end (for step-based training loops)."""
        while True:
            yield from self
