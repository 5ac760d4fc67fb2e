"""Cornell reader and honest 5-fold splits (docs/FACTS.md §3).

Files per image: ``pcdNNNNr.png`` (RGB 640x480), ``pcdNNNNd.tiff`` (float32 depth made by
``python -m hrg_jax.data.cornell_depth``), ``pcdNNNNcpos.txt`` (positive rectangles: 4 lines
``x y`` per rectangle, x = column, y = row; edge 0->1 is the opening, edge 1->2 a jaw, as the
field reads them, see hrg_jax.grasp.corners_to_rect; NaN rectangles skipped). ``cneg`` files
(negative rectangles) are not read: the metric and the targets use positives only.
"""
from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from hrg_jax.data.base import BadLog, DatasetError, RawSample, check_image_file, read_depth, read_rgb, skip_or_raise
from hrg_jax.data.registry import Dataset, register
from hrg_jax.grasp import corners_to_rect

log = logging.getLogger("hrg_jax.data")
CORNELL_SHAPE = (480, 640)
_NAME = re.compile(r"pcd(\d+)cpos\.txt$")


def parse_rects(path: Path, skip_bad: bool = False, bad: BadLog | None = None) -> np.ndarray:
    """Rectangles [G,5] from a ``cpos``/``cneg`` file; rectangles with NaN are skipped."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing rectangle file")
    lines = [(n, ln.split()) for n, ln in enumerate(path.read_text(errors="replace").splitlines(), 1)
             if ln.strip()]
    rects = []
    for k in range(0, len(lines), 4):
        group = lines[k:k + 4]
        try:
            if len(group) < 4:
                raise DatasetError(path, f"incomplete rectangle: {len(group)} corner lines, expected 4",
                                   group[0][0])
            pts = []
            for n, fields in group:
                if len(fields) != 2:
                    raise DatasetError(path, f"{len(fields)} fields, expected 2 ('x y')", n)
                try:
                    pts.append([float(fields[1]), float(fields[0])])  # (row, col)
                except ValueError:
                    raise DatasetError(path, f"non-numeric corner {' '.join(fields)!r}", n)
        except DatasetError as err:
            skip_or_raise(err, skip_bad, bad)
            continue
        if not np.all(np.isfinite(pts)):
            continue  # the dataset marks unusable rectangles with NaN: skip silently
        rects.append(np.asarray(corners_to_rect(np.asarray(pts, np.float64))))
    if not rects:
        raise DatasetError(path, "no usable grasp rectangles (expected groups of 4 'x y' lines)")
    return np.asarray(rects, np.float32)


class CornellSource:
    """The images of a Cornell folder tree, sorted by image number."""

    def __init__(self, root: str | Path, skip_bad: bool = False) -> None:
        """Find every ``pcdNNNNcpos.txt`` under ``root``."""
        self.root, self.skip_bad, self.bad = Path(root), skip_bad, BadLog()
        if not self.root.is_dir():
            raise DatasetError(self.root, "dataset folder does not exist")
        found = [(int(m.group(1)), p) for p in self.root.rglob("pcd*cpos.txt") if (m := _NAME.search(p.name))]
        found.sort()
        if not found:
            raise DatasetError(self.root, "no Cornell samples found (expected pcdNNNNcpos.txt with "
                                          "pcdNNNNr.png and pcdNNNNd.tiff)")
        self.numbers = [n for n, _ in found]
        self.prefixes = [p.with_name(p.name[: -len("cpos.txt")]) for _, p in found]
        self.names = [p.name for p in self.prefixes]
        self.objects = self._object_ids()

    def __len__(self) -> int:
        """Number of images."""
        return len(self.prefixes)

    def _object_ids(self) -> list[str]:
        """Object id per image from ``z.txt`` (image number, object id, ...) when present."""
        z = next(iter(sorted(self.root.rglob("z.txt"))), None)
        if z is None:
            self.object_source = "none"
            return [""] * len(self)
        table: dict[int, str] = {}
        for n, line in enumerate(z.read_text(errors="replace").splitlines(), 1):
            f = line.replace(",", " ").split()
            if len(f) >= 2 and f[0].isdigit():
                table[int(f[0])] = f[1]
        missing = [num for num in self.numbers if num not in table]
        if missing:
            raise DatasetError(z, f"no object id for images {missing[:5]} (expected 'image object ...')")
        self.object_source = str(z)
        return [table[num] for num in self.numbers]

    def check(self, i: int, rgb: bool = True, depth: bool = True) -> None:
        """Fast check of image ``i`` for the start-up scan: rectangles parse, images present and whole."""
        p = self.prefixes[i]
        parse_rects(Path(f"{p}cpos.txt"), self.skip_bad, self.bad)
        if rgb:
            check_image_file(Path(f"{p}r.png"), "image")
        if depth:
            dpath = Path(f"{p}d.tiff")
            if not dpath.is_file():
                raise DatasetError(dpath, "missing depth file (run: python -m hrg_jax.data.cornell_depth "
                                          f"{self.root})")
            check_image_file(dpath, "depth")

    def load(self, i: int, rgb: bool = True, depth: bool = True) -> RawSample:
        """Read image ``i``; DatasetError names the file (bad lines skipped when skip_bad)."""
        p = self.prefixes[i]
        grasps = parse_rects(Path(f"{p}cpos.txt"), self.skip_bad, self.bad)
        img = read_rgb(Path(f"{p}r.png")) if rgb else None
        dpath = Path(f"{p}d.tiff")
        if depth and not dpath.is_file():
            raise DatasetError(dpath, "missing depth file (run: python -m hrg_jax.data.cornell_depth "
                                      f"{self.root})")
        dep = read_depth(dpath, img.shape[:2] if img is not None else None) if depth else None
        return RawSample(self.names[i], img, dep, grasps)


def cornell_folds(source: CornellSource, n_folds: int = 5, mode: str = "image",
                  seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, test) index pairs of k-fold cross-validation, image-wise or object-wise.

    Image-wise: a seeded shuffle of images. Object-wise: whole objects go to one fold (ids
    from z.txt); without z.txt, consecutive images (one object's views are consecutive) form
    contiguous folds, so at most n_folds-1 objects straddle two folds (a warning says so).
    """
    n = len(source)
    if mode == "image":
        folds = np.array_split(np.random.default_rng([seed, 7]).permutation(n), n_folds)
    elif mode == "object":
        if source.object_source == "none":
            log.warning("no z.txt under %s: object-wise folds use contiguous runs of consecutive images; "
                        "up to %d objects may straddle two folds", source.root, n_folds - 1)
            folds = np.array_split(np.arange(n), n_folds)
        else:
            objs = np.array(source.objects)
            uniq = np.array(sorted(set(source.objects)))
            groups = np.array_split(np.random.default_rng([seed, 7]).permutation(len(uniq)), n_folds)
            folds = [np.flatnonzero(np.isin(objs, uniq[g])) for g in groups]
    else:
        raise ValueError(f"mode must be 'image' or 'object', got {mode!r}")
    return [(np.sort(np.concatenate([f for j, f in enumerate(folds) if j != k])), np.sort(folds[k]))
            for k in range(n_folds)]


def _split(source: CornellSource, split: str, fold: int, n_folds: int, seed: int) -> tuple[np.ndarray, np.ndarray, dict]:
    train, val = cornell_folds(source, n_folds, split, seed)[fold]
    return train, val, {"split": f"{split}-wise", "fold": fold, "n_folds": n_folds}


# Cornell: 5 folds, seeded, of shuffled images or whole objects; a window of image_size px at
# native resolution (docs/DATA.md). Scale: a plane fitted to the real range images gives a
# 625-657 px focal length, and the grasp centres lie about 1.0 m from the camera.
CORNELL = register(Dataset("cornell", open=lambda root, depth, skip_bad: CornellSource(root, skip_bad), split=_split,
                           splits=("image", "object"), native_window=True, m_per_px=1.6e-3))
