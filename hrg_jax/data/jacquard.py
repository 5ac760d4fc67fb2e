"""Jacquard reader and writer (docs/FACTS.md §3): one folder per object, five files per view."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from hrg_jax.data.base import (BadLog, DatasetError, RawSample, check_image_file, parse_numbers, read_depth, read_gray, read_rgb,
                               skip_or_raise, write_depth, write_mask, write_rgb)
from hrg_jax.data.registry import Dataset, register

DEPTH_SUFFIX = {"perfect": "_perfect_depth.tiff", "stereo": "_stereo_depth.tiff"}


def _wrap(a: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi/2, pi/2)."""
    return (a + np.pi / 2) % np.pi - np.pi / 2


def parse_grasps(path: Path, skip_bad: bool = False, bad: BadLog | None = None) -> np.ndarray:
    """Rectangles [G,5] (row, col, angle, length, width) from a ``*_grasps.txt`` file.

    docs/FACTS.md §3: lines ``x;y;theta_deg;w;h`` (CRLF), x = column, y = row, the angle's sign is
    flipped relative to image rows (so angle = -theta), w = opening (length), h = jaw size.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing grasp file")
    try:
        text = path.read_text(encoding="ascii", errors="strict")
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(path, f"unreadable grasp file ({e})") from e
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            x, y, theta, w, h = parse_numbers(path, line, lineno, 5, "x;y;theta_deg;w;h", sep=";")
            if not np.all(np.isfinite([x, y, theta, w, h])):
                raise DatasetError(path, f"NaN or infinite value in {line.strip()!r}", lineno)
            if w <= 0 or h <= 0:
                raise DatasetError(path, f"opening w={w} and jaw h={h} must be positive", lineno)
        except DatasetError as err:
            skip_or_raise(err, skip_bad, bad)
            continue
        rows.append((y, x, -np.deg2rad(theta), w, h))
    if not rows:
        raise DatasetError(path, "no grasp rectangles (expected lines x;y;theta_deg;w;h)")
    g = np.array(rows, dtype=np.float32)
    g[:, 2] = _wrap(g[:, 2])
    return g


def format_grasps(rects: np.ndarray) -> str:
    """Jacquard grasp-file text (CRLF) for rectangles [G,5]; ``parse_grasps`` inverts it."""
    lines = [f"{c:.4f};{r:.4f};{-np.rad2deg(a):.4f};{length:.4f};{width:.4f}"
             for r, c, a, length, width in np.asarray(rects, np.float64)]
    return "".join(line + "\r\n" for line in lines)


class JacquardSource:
    """The samples of a Jacquard-format folder, sorted by object folder then view."""

    def __init__(self, root: str | Path, depth: str = "perfect", skip_bad: bool = False) -> None:
        """Find every ``{view}_{id}_grasps.txt`` under ``root`` (one folder per object)."""
        if depth not in DEPTH_SUFFIX:
            raise ValueError(f"depth must be one of {sorted(DEPTH_SUFFIX)}, got {depth!r}")
        self.root, self.depth_kind, self.skip_bad = Path(root), depth, skip_bad
        self.bad = BadLog()
        if not self.root.is_dir():
            raise DatasetError(self.root, "dataset folder does not exist")
        files = sorted(self.root.rglob("*_grasps.txt"), key=lambda p: (str(p.parent), _view_key(p)))
        self.prefixes = [p.with_name(p.name[: -len("_grasps.txt")]) for p in files]
        self.names = [p.name for p in self.prefixes]
        self.objects = [str(p.parent.relative_to(self.root)) for p in self.prefixes]
        if not self.prefixes:
            raise DatasetError(self.root, "no Jacquard samples found (expected "
                                          "OBJECT/{view}_{id}_grasps.txt with _RGB.png and _perfect_depth.tiff)")

    def __len__(self) -> int:
        """Number of views."""
        return len(self.prefixes)

    def paths(self, i: int) -> dict[str, Path]:
        """The files of sample ``i``."""
        p = self.prefixes[i]
        return {"rgb": Path(f"{p}_RGB.png"), "depth": Path(f"{p}{DEPTH_SUFFIX[self.depth_kind]}"),
                "mask": Path(f"{p}_mask.png"), "grasps": Path(f"{p}_grasps.txt")}

    def check(self, i: int, rgb: bool = True, depth: bool = True) -> None:
        """Fast check of sample ``i`` for the start-up scan: grasps parse, images present and whole."""
        f = self.paths(i)
        parse_grasps(f["grasps"], self.skip_bad, self.bad)
        if rgb:
            check_image_file(f["rgb"], "image")
        if depth:
            check_image_file(f["depth"], "depth")

    def load(self, i: int, rgb: bool = True, depth: bool = True) -> RawSample:
        """Read sample ``i``; DatasetError names the file (bad lines skipped when skip_bad)."""
        f = self.paths(i)
        grasps = parse_grasps(f["grasps"], self.skip_bad, self.bad)
        img = read_rgb(f["rgb"]) if rgb else None
        shape = img.shape[:2] if img is not None else None
        dep = read_depth(f["depth"], shape) if depth else None
        mask = read_gray(f["mask"], shape) if f["mask"].is_file() else None
        return RawSample(self.names[i], img, dep, grasps, mask)


def _view_key(p: Path) -> tuple[int, str]:
    """Sort views numerically (2 before 10)."""
    head = p.name.split("_", 1)[0]
    return (int(head) if head.isdigit() else 1 << 30, p.name)


def split_by_object(objects: list[str], train_fraction: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic split: the first ``train_fraction`` of sorted object folders train.

    docs/FACTS.md §3 (90/10). At least one object goes to each side when there are two or more.
    """
    uniq = sorted(set(objects))
    n_train = int(np.floor(train_fraction * len(uniq)))
    if len(uniq) >= 2:
        n_train = min(max(n_train, 1), len(uniq) - 1)
    train_objs = set(uniq[:n_train])
    idx = np.arange(len(objects))
    is_train = np.array([o in train_objs for o in objects], dtype=bool)
    return idx[is_train], idx[~is_train]


def write_sample(folder: Path, name: str, rgb: np.ndarray | None, depth: np.ndarray,
                 rects: np.ndarray, mask: np.ndarray | None = None,
                 stereo_depth: np.ndarray | None = None) -> None:
    """Write one view in Jacquard format: ``{name}_RGB.png``, depths, mask, grasps."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if rgb is not None:
        write_rgb(folder / f"{name}_RGB.png", rgb)
    write_depth(folder / f"{name}_perfect_depth.tiff", depth)
    write_depth(folder / f"{name}_stereo_depth.tiff", depth if stereo_depth is None else stereo_depth)
    if mask is not None:
        write_mask(folder / f"{name}_mask.png", mask)
    (folder / f"{name}_grasps.txt").write_bytes(format_grasps(rects).encode("ascii"))



def _split(source: JacquardSource, split: str, fold: int, n_folds: int, seed: int) -> tuple[np.ndarray, np.ndarray, dict]:
    train, val = split_by_object(source.objects)
    return train, val, {"split": "object folders 90/10", "depth": source.depth_kind}


# Jacquard: one fixed 90/10 split by object folder, the whole image resized. Scale: the jaw
# sizes of the sample labels cluster at 12.7 px x (1, 2, 3, 4, 6); the 1 cm unit is an
# assumption (docs/DATA.md).
JACQUARD = register(Dataset("jacquard", open=JacquardSource, split=_split, m_per_px=0.79e-3))
# The built-in data: written in Jacquard's format by hrg_jax.data.synthetic (its own module
# imports MuJoCo, so it registers here); its pixel scale is recorded per generated set.
SYNTHETIC = register(Dataset("synthetic", open=JacquardSource, split=_split, builtin=True,
                             missing_hint="generate one with python -m hrg_jax.data.synthetic --out DIR"))
