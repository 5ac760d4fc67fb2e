"""A split of a source (Jacquard, Cornell, synthetic) turned into training examples."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from hrg_jax.data.augment import IDENTITY, POLICIES, Augmentation, sample_affine, sample_augmentation
from hrg_jax.data.base import BadLog, RawSample
from hrg_jax.data.preprocess import crop_window, input_channels, prepare, warn_label_crop


class Source(Protocol):
    """What a dataset reader provides: names, object ids, ``load(i)`` and a bad-input log."""

    names: list[str]
    objects: list[str]
    skip_bad: bool
    bad: BadLog

    def __len__(self) -> int: ...

    def check(self, i: int, rgb: bool = True, depth: bool = True) -> None: ...

    def load(self, i: int, rgb: bool = True, depth: bool = True) -> RawSample: ...


@dataclass
class GraspDataset:
    """Samples ``indices`` of ``source`` as network inputs and rectangles at ``output_size``."""

    source: Source
    indices: np.ndarray
    output_size: int = 224
    input_mode: str = "rgbd"
    crop: str = "center"
    crop_size: int | None = None
    zoom_range: tuple[float, float] = (0.5, 1.0)
    rotate: bool = True
    augment: str = "quarter_zoom"  # quarter_zoom (the public code's) | affine (real RGB crops)
    level: bool = False  # depth with its table plane removed (preprocess.level_depth)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Validate options and record the crop (and whether it leaks labels) in ``meta``."""
        self.indices = np.asarray(self.indices, dtype=np.int64)
        self.channels = input_channels(self.input_mode)
        if self.augment not in POLICIES:
            raise ValueError(f"augment must be one of {POLICIES}, got {self.augment!r}")
        self.meta.update(crop=self.crop, crop_size=self.crop_size, label_leak=warn_label_crop(self.crop),
                         input_mode=self.input_mode, output_size=self.output_size, augment=self.augment,
                         level_depth=self.level)

    def __len__(self) -> int:
        """Number of samples in this split."""
        return len(self.indices)

    def augmentation(self, rng: np.random.Generator | None) -> Augmentation:
        """The sample's transform: identity without an rng (evaluation)."""
        if rng is None:
            return IDENTITY
        if self.augment == "affine":
            return sample_affine(rng, self.output_size)
        return sample_augmentation(rng, self.zoom_range, self.rotate)

    def example(self, pos: int, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Input [S,S,C] and rectangles [G,5] (output pixels) of the ``pos``-th sample."""
        s = self.source.load(int(self.indices[pos]), rgb=self.input_mode != "d",
                             depth=self.input_mode != "rgb")
        return prepare(s.rgb, s.depth, s.grasps, output_size=self.output_size,
                       input_mode=self.input_mode, crop=self.crop, crop_size=self.crop_size,
                       aug=self.augmentation(rng), level=self.level)

    def source_window(self, pos: int) -> tuple[int, int, int]:
        """The un-augmented crop window (top, left, size) of a sample in source pixels."""
        s = self.source.load(int(self.indices[pos]), rgb=False)
        return crop_window(s.depth.shape, self.crop, self.crop_size, s.grasps)
