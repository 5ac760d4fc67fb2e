"""Cornell point clouds -> depth TIFFs: ``python -m hrg_jax.data.cornell_depth DATA_DIR``.

docs/FACTS.md §3: each point line ``x y z rgb index`` gives pixel (index // 640, index % 640) the
range sqrt(x^2+y^2+z^2)/1000; pixels without a point are inpainted (Navier-Stokes).
Files already converted are skipped unless --force.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import cv2
import numpy as np

from hrg_jax.data.base import DatasetError, write_depth
from hrg_jax.runtime import configure_xla

SHAPE = (480, 640)
_PCD = re.compile(r"pcd\d+\.txt$")


def read_pcd(path: Path, shape: tuple[int, int] = SHAPE) -> np.ndarray:
    """Range image [H,W] float32 (0 where no point) from a Cornell PCD text file."""
    path = Path(path)
    depth = np.zeros(shape, np.float32)
    in_data = False
    with open(path, "r", errors="replace") as fh:
        for n, line in enumerate(fh, 1):
            if not in_data:
                in_data = line.startswith("DATA")
                continue
            f = line.split()
            if not f:
                continue
            if len(f) != 5:
                raise DatasetError(path, f"{len(f)} fields, expected 5 ('x y z rgb index')", n)
            try:
                x, y, z, idx = float(f[0]), float(f[1]), float(f[2]), int(float(f[4]))
            except ValueError:
                raise DatasetError(path, f"non-numeric point line {line.strip()!r}", n)
            if not 0 <= idx < shape[0] * shape[1]:
                raise DatasetError(path, f"pixel index {idx} outside a {shape[1]}x{shape[0]} image", n)
            depth[idx // shape[1], idx % shape[1]] = np.sqrt(x * x + y * y + z * z) / 1000.0
    if not in_data:
        raise DatasetError(path, "no 'DATA ascii' line: not a PCD text file")
    return depth


def inpaint(depth: np.ndarray) -> np.ndarray:
    """Fill zero / non-finite pixels by OpenCV Navier-Stokes inpainting (scale-normalised)."""
    d = np.where(np.isfinite(depth), depth, 0).astype(np.float32)
    d = cv2.copyMakeBorder(d, 1, 1, 1, 1, cv2.BORDER_DEFAULT)
    mask = (d == 0).astype(np.uint8)
    scale = float(np.abs(d).max()) or 1.0
    out = cv2.inpaint(d / scale, mask, 1, cv2.INPAINT_NS)
    return (out[1:-1, 1:-1] * scale).astype(np.float32)


def convert(txt: Path, shape: tuple[int, int] = SHAPE) -> Path:
    """Write ``pcdNNNNd.tiff`` beside ``pcdNNNN.txt``; returns the TIFF's path."""
    txt = Path(txt)
    out = txt.with_name(txt.stem + "d.tiff")
    write_depth(out, inpaint(read_pcd(txt, shape)))
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI: convert every point cloud under DATA_DIR, with a progress bar."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    from tqdm import tqdm

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", type=Path)
    ap.add_argument("--force", action="store_true", help="reconvert files already converted")
    ap.add_argument("--skip-bad", action="store_true", help="skip unreadable point clouds, report them")
    a = ap.parse_args(argv)
    clouds = sorted(p for p in a.data_dir.rglob("pcd*.txt") if _PCD.search(p.name))
    if not clouds:
        raise SystemExit(f"error: no pcdNNNN.txt point clouds under {a.data_dir}")
    todo = [p for p in clouds if a.force or not p.with_name(p.stem + "d.tiff").is_file()]
    bad: list[DatasetError] = []
    for p in tqdm(todo, desc="point clouds -> depth", unit="file"):
        try:
            convert(p)
        except DatasetError as e:
            if not a.skip_bad:
                raise SystemExit(f"error: {e}")
            bad.append(e)
    print(f"converted {len(todo) - len(bad)}, already done {len(clouds) - len(todo)}, bad {len(bad)}")
    for e in bad:
        print(f"  bad: {e}")
    return 0


if __name__ == "__main__":
    main()
