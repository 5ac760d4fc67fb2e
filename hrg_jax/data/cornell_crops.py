"""Cornell RGB crops (the preprocessing of Chu et al.'s multi-grasp detector) and their splits.

Layout (docs/DATA.md): ``Images/pcdNNNNr_preprocessed_K.png`` (RGB, 224x224 crops of a
Cornell frame: the centre 351 px window, edge-padded, rotated by a random angle, shifted,
cropped to 321 px and resized) and ``Annotations/pcdNNNNr_preprocessed_K.txt``, one positive
rectangle per line ``cls xmin ymin xmax ymax`` in the crop's pixels. The box is the rectangle
before its rotation: its x extent is the opening (Cornell's edge 0->1), its y extent the jaw,
and ``cls`` in 1..19 is the angle quantised to 10 degree bins, (cls - 1) * 10 - 90 degrees,
counter-clockwise as displayed (tests/test_data_crops.py checks both on the real files).

Splits never put one image id on both sides: the crops of one id are views of one scene, and
consecutive ids are often the same object, so ids are split in blocks of BLOCK consecutive
ids (the way the set's own withheld ids are: every NN00-NN09 and NN50-NN59).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from hrg_jax.data.base import BadLog, DatasetError, RawSample, check_image_file, parse_numbers, read_rgb, skip_or_raise
from hrg_jax.data.registry import Dataset, register
from hrg_jax.grasp import wrap_angle

_NAME = re.compile(r"^pcd(\d+)r_preprocessed_(\d+)\.txt$")
BLOCK = 10          # consecutive image ids per split block
VAL_BLOCK = 4       # the fixed 90/10 split holds out blocks NN40-NN49 (block % 10 == VAL_BLOCK)
CV_STREAM = 2027   # the cv folds' own draw, independent of any run's seed
N_CLASSES = 19      # angle bins of 10 degrees: cls 1 = -90, cls 10 = 0, cls 19 = +90 degrees


def class_angle(cls: int) -> float:
    """The rectangle angle (radians, in [-pi/2, pi/2)) of an angle class 1..19."""
    return float(wrap_angle(math.radians((cls - 1) * 10.0 - 90.0)))


def parse_crop_rects(path: Path, skip_bad: bool = False, bad: BadLog | None = None) -> np.ndarray:
    """Rectangles [G,5] (row, col, angle, opening, jaw) from an annotation file."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing annotation file")
    rects = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        if not line.strip():
            continue
        try:
            cls, x0, y0, x1, y1 = parse_numbers(path, line, n, 5, "cls xmin ymin xmax ymax")
            if not (cls == int(cls) and 1 <= cls <= N_CLASSES):
                raise DatasetError(path, f"angle class {line.split()[0]!r}, expected an integer in 1..{N_CLASSES}", n)
            if not all(map(math.isfinite, (x0, y0, x1, y1))) or x1 <= x0 or y1 <= y0:
                raise DatasetError(path, f"box {line.split()[1:]} is empty (expected xmin < xmax, ymin < ymax)", n)
        except DatasetError as err:
            skip_or_raise(err, skip_bad, bad)
            continue
        rects.append(((y0 + y1) / 2, (x0 + x1) / 2, class_angle(int(cls)), x1 - x0, y1 - y0))
    if not rects:
        raise DatasetError(path, "no grasp rectangles (expected lines 'cls xmin ymin xmax ymax')")
    return np.asarray(rects, np.float32)


class CornellCropsSource:
    """The crops of a folder in this layout, sorted by image id, then crop number."""

    def __init__(self, root: str | Path, skip_bad: bool = False) -> None:
        """Find every ``Annotations/pcdNNNNr_preprocessed_K.txt`` under ``root``."""
        self.root, self.skip_bad, self.bad = Path(root), skip_bad, BadLog()
        ann = self.root / "Annotations"
        if not ann.is_dir():
            raise DatasetError(self.root, "no Annotations/ folder (expected Images/pcdNNNNr_preprocessed_K.png "
                                          "and Annotations/pcdNNNNr_preprocessed_K.txt)")
        found = sorted((int(m.group(1)), int(m.group(2)), p) for p in ann.iterdir() if (m := _NAME.match(p.name)))
        if not found:
            raise DatasetError(ann, "no annotation files named pcdNNNNr_preprocessed_K.txt")
        self.ids = np.array([i for i, _, _ in found], np.int64)
        self.labels = [p for _, _, p in found]
        self.images = [self.root / "Images" / (p.stem + ".png") for p in self.labels]
        self.names = [p.stem for p in self.labels]
        self.objects = [f"{i:04d}" for i in self.ids]  # the image id: its crops stay together

    def __len__(self) -> int:
        """Number of crops."""
        return len(self.labels)

    def check(self, i: int, rgb: bool = True, depth: bool = True) -> None:
        """Fast check of crop ``i`` for the start-up scan: labels parse, image present and whole."""
        if depth:
            raise DatasetError(self.root, "Cornell crops are RGB only (no depth): use --input rgb")
        parse_crop_rects(self.labels[i], self.skip_bad, self.bad)
        if rgb:
            check_image_file(self.images[i], "image")

    def load(self, i: int, rgb: bool = True, depth: bool = True) -> RawSample:
        """Read crop ``i``; DatasetError names the file (bad lines skipped when skip_bad)."""
        if depth:
            raise DatasetError(self.root, "Cornell crops are RGB only (no depth): use --input rgb")
        grasps = parse_crop_rects(self.labels[i], self.skip_bad, self.bad)
        return RawSample(self.names[i], read_rgb(self.images[i]) if rgb else None, None, grasps)


def crop_splits(ids: np.ndarray, split: str = "fixed", fold: int = 0, n_folds: int = 5,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) sample indices by blocks of BLOCK consecutive image ids.

    ``fixed``: the 90/10 default, blocks NN40-NN49 held out (one block in ten, spread over the
    whole id range, each next to one of the set's withheld blocks NN50-NN59). ``image``: the
    blocks shuffled by ``seed`` into ``n_folds`` folds, fold ``fold`` held out. ``cv``: the
    folds recipes are chosen on: the blocks of the fixed split's training side, shuffled
    into ``n_folds`` folds by a draw of its own (the same folds for every training seed); the
    fixed held-out blocks are on neither side, so a figure on them stays unchosen.
    """
    ids = np.asarray(ids, np.int64)
    blocks = ids // BLOCK
    idx = np.arange(len(ids))
    if split == "fixed":
        val = blocks % 10 == VAL_BLOCK
    elif split == "image":
        uniq = np.unique(blocks)
        folds = np.array_split(np.random.default_rng([seed, 11]).permutation(len(uniq)), n_folds)
        val = np.isin(blocks, uniq[folds[fold]])
    elif split == "cv":
        usable = blocks % 10 != VAL_BLOCK
        uniq = np.unique(blocks[usable])
        folds = np.array_split(np.random.default_rng([CV_STREAM, 11]).permutation(len(uniq)), n_folds)
        val = np.isin(blocks, uniq[folds[fold]])
        return idx[usable & ~val], idx[val]
    else:
        raise ValueError(f"Cornell crops split must be 'fixed', 'image' or 'cv', got {split!r}")
    return idx[~val], idx[val]


def _split(source: CornellCropsSource, split: str, fold: int, n_folds: int, seed: int) -> tuple[np.ndarray, np.ndarray, dict]:
    train, val = crop_splits(source.ids, split, fold, n_folds, seed)
    return train, val, {"split": f"{split} blocks of consecutive image ids", "fold": fold, "n_folds": n_folds}


# The crops are windows of full Cornell frames (docs/DATA.md "Cornell RGB crops"): the
# preprocessing takes the frame's centre, rotates and shifts it, and resizes a 321 px window to
# the crop's 224 px. A model trained on crops sees a full frame at its own scale through a
# centred window of that many frame pixels (the full-frame protocol of paper §IV-C).
CROP_PX = 224
CROP_FRAME = {"dataset": "cornell", "shape": [480, 640], "window": 321}
CORNELL_CROPS = register(Dataset(
    "cornell_crops", open=lambda root, depth, skip_bad: CornellCropsSource(root, skip_bad), split=_split,
    # blocks of consecutive image ids: 90/10, 5 folds of all, or 5 folds of the 90 (recipe choice)
    splits=("fixed", "image", "cv"), rgb_only=True,
    m_per_px=1.6e-3 * CROP_FRAME["window"] / CROP_PX, frame=CROP_FRAME, crop_px=CROP_PX))
