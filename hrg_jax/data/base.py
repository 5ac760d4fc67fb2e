"""Shared pieces of the dataset readers: the error type, a raw sample, checked file readers."""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger("hrg_jax.data")


class DatasetError(ValueError):
    """A dataset file that cannot be used: names the file, the line and what was expected."""

    def __init__(self, path: str | Path, reason: str, line: int | None = None) -> None:
        self.path, self.line, self.reason = str(path), line, reason
        where = f"{path}" + (f", line {line}" if line is not None else "")
        super().__init__(f"{where}: {reason}")


@dataclass
class RawSample:
    """One image as stored: RGB uint8 [H,W,3], depth float32 [H,W] (m), rectangles [G,5]."""

    name: str
    rgb: np.ndarray | None
    depth: np.ndarray | None
    grasps: np.ndarray            # (row, col, angle, length, width) in source pixels
    mask: np.ndarray | None = None


@dataclass
class BadLog:
    """Skipped samples and lines (skip_bad=True), with reasons, for the end-of-run report."""

    entries: dict[tuple[str, int | None], DatasetError] = field(default_factory=dict)

    def add(self, err: DatasetError) -> None:
        """Record a skipped sample or line (once, however often it is read) and log it."""
        key = (err.path, err.line)
        if key not in self.entries:
            self.entries[key] = err
            log.warning("skipped: %s", err)

    def __len__(self) -> int:
        """Number of skipped samples or lines."""
        return len(self.entries)

    def summary(self) -> list[dict]:
        """JSON-friendly list of {file, line, reason}."""
        return [{"file": e.path, "line": e.line, "reason": e.reason} for e in self.entries.values()]


def skip_or_raise(err: DatasetError, skip_bad: bool, bad: BadLog | None) -> None:
    """Under ``skip_bad`` record the bad sample or line (the caller skips it); else raise."""
    if not skip_bad:
        raise err
    if bad is not None:
        bad.add(err)


def parse_numbers(path: Path, line: str, lineno: int, count: int, layout: str, sep: str | None = None) -> list[float]:
    """The ``count`` numbers of a label line (fields split by ``sep``, else whitespace), or a
    DatasetError naming the file, the line and the expected ``layout``."""
    fields = line.strip().split(sep)
    if len(fields) != count:
        raise DatasetError(path, f"{len(fields)} fields, expected {count} ({layout})", lineno)
    try:
        return [float(f) for f in fields]
    except ValueError:
        raise DatasetError(path, f"non-numeric field in {line.strip()!r}, expected {count} numbers", lineno) from None


def read_rgb(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """RGB uint8 [H,W,3] from an image file, or DatasetError naming the file."""
    if not Path(path).is_file():
        raise DatasetError(path, "missing image file")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(path, "unreadable image (expected an 8-bit colour PNG/JPEG)")
    if shape is not None and img.shape[:2] != tuple(shape):
        raise DatasetError(path, f"image is {img.shape[1]}x{img.shape[0]}, expected {shape[1]}x{shape[0]}")
    return np.ascontiguousarray(img[..., ::-1])


def read_gray(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Single-channel uint8 [H,W] image (masks), or DatasetError naming the file."""
    if not Path(path).is_file():
        raise DatasetError(path, "missing mask file")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DatasetError(path, "unreadable mask image")
    if shape is not None and img.shape[:2] != tuple(shape):
        raise DatasetError(path, f"mask is {img.shape[1]}x{img.shape[0]}, expected {shape[1]}x{shape[0]}")
    return img


def read_depth(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Depth float32 [H,W] (metres) from a single-channel float TIFF, or DatasetError."""
    if not Path(path).is_file():
        raise DatasetError(path, "missing depth file")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(path, "unreadable depth image (expected a float32 TIFF)")
    if img.ndim != 2:
        raise DatasetError(path, f"depth has shape {img.shape}, expected a single-channel HxW image")
    if shape is not None and img.shape != tuple(shape):
        raise DatasetError(path, f"depth is {img.shape[1]}x{img.shape[0]}, expected {shape[1]}x{shape[0]} "
                                 "(the size of the matching RGB image)")
    return img.astype(np.float32, copy=False)


def write_depth(path: Path, depth: np.ndarray) -> None:
    """Write float32 depth as a TIFF, LZW-compressed when this OpenCV supports it."""
    params = []
    if hasattr(cv2, "IMWRITE_TIFF_COMPRESSION"):
        params = [cv2.IMWRITE_TIFF_COMPRESSION, getattr(cv2, "IMWRITE_TIFF_COMPRESSION_LZW", 5)]
    if not cv2.imwrite(str(path), np.asarray(depth, np.float32), params):
        raise OSError(f"could not write {path}")


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    """Write an RGB uint8 image (PNG)."""
    if not cv2.imwrite(str(path), np.ascontiguousarray(np.asarray(rgb, np.uint8)[..., ::-1])):
        raise OSError(f"could not write {path}")


def write_mask(path: Path, mask: np.ndarray) -> None:
    """Write a uint8 mask PNG (0 background, 255 object)."""
    if not cv2.imwrite(str(path), np.asarray(mask, np.uint8)):
        raise OSError(f"could not write {path}")


# Cheap integrity checks for the start-up scan: the signature at the start and, where the
# format has one, the trailer at the end (a file cut off mid-write loses its trailer).
_SIGNATURES = {".png": ((b"\x89PNG\r\n\x1a\n",), b"IEND\xaeB`\x82"),
               ".tiff": ((b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"), None),
               ".tif": ((b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"), None),
               ".jpg": ((b"\xff\xd8",), b"\xff\xd9"), ".jpeg": ((b"\xff\xd8",), b"\xff\xd9")}


def check_image_file(path: Path, what: str) -> None:
    """DatasetError unless ``path`` exists and starts (and ends) as its format must.

    Reads a few bytes only, so a scan of 50k samples takes seconds; a file whose pixel data
    is corrupt inside can still fail later, when it is decoded.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, f"missing {what} file")
    heads, tail = _SIGNATURES.get(path.suffix.lower(), ((), None))
    size = path.stat().st_size
    if size == 0:
        raise DatasetError(path, f"empty {what} file")
    with path.open("rb") as f:
        head = f.read(8)
        if heads and not any(head.startswith(h) for h in heads):
            raise DatasetError(path, f"not a {path.suffix[1:].upper()} file (bad signature {head[:4]!r})")
        if tail is not None:
            f.seek(max(size - len(tail), 0))
            if f.read() != tail:
                raise DatasetError(path, f"truncated {what} file (no {path.suffix[1:].upper()} end marker)")
