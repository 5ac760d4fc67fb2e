"""Depth statistics of what a model sees: real against built-in views (docs/DATA.md).

    python -m hrg_jax.data.depth_stats --set cornell=cornell:../shared/data/cornell_samples:256 \
        --set built-in=synthetic:runs/quick/data --size 96 --out runs/depth_stats

Each ``--set NAME=KIND:DIR[:WINDOW]`` (KIND: cornell, jacquard or synthetic, a generated
built-in set or a cache folder holding one, such as ``WORKDIR/data``) is read through the
same loader as training and evaluation (``WINDOW``: a centred window of that many source
pixels, resized to ``--size``; without it the dataset's protocol), so the numbers describe the network's input exactly. Per image, a
plane is fitted to the depth by least squares, trimmed three times to the pixels within
1 cm of it (the table), then a quadric surface twice the same way (a range image's table is
curved), and the image is described by:

- ``slope_mm_px``: the plane's depth change per input pixel (the table's tilt as the network
  sees it), and ``curvature_mm``: the table's departure from a plane (perspective of a wide
  field of view), the spread of a quadratic fit's extra terms over the image;
- ``noise_mm``: the table's high-frequency noise, the residual minus its 3x3 mean, on table
  pixels 2 px or more from anything else;
- ``height_mm``: how far the tallest object stands out of the table along the rays (99.5th
  percentile of surface minus depth), and ``object_px``: pixels more than 1 cm above it;
- ``label_px``: the median grasp opening of the labels, in input pixels;
- ``range_m``: the 5-95th percentile spread of the depth.

Writes ``stats.csv`` (one row per image), ``summary.md`` (medians and quartiles per set) and
``stats.png`` (histograms of each statistic, the sets overlaid).
"""
from __future__ import annotations

import argparse
import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hrg_jax.runtime import configure_xla

STATS = ("slope_mm_px", "curvature_mm", "noise_mm", "height_mm", "object_px", "label_px", "range_m")
TABLE_BAND = 0.01  # m: pixels this close to the fitted plane are table


@dataclass(frozen=True)
class DepthSet:
    """A named dataset folder, its kind and the input window its images are read with."""

    name: str
    kind: str
    data_dir: str
    window: int | None = None


KINDS = ("cornell", "jacquard", "synthetic")


def parse_set(text: str) -> DepthSet:
    """``NAME=KIND:DIR[:WINDOW]`` -> DepthSet, with a clear error for a malformed value."""
    name, sep, rest = text.partition("=")
    kind, colon, rest = rest.partition(":")
    if not sep or not name or not colon or not rest or kind not in KINDS:
        raise argparse.ArgumentTypeError(f"--set expects NAME=KIND:DIR[:WINDOW] with KIND in {KINDS}, got {text!r}")
    path, colon, window = rest.rpartition(":")
    if colon and window.isdigit():
        return DepthSet(name, kind, path, int(window))
    return DepthSet(name, kind, rest, None)


def _design(shape: tuple[int, int], quadratic: bool) -> np.ndarray:
    rows, cols = np.mgrid[: shape[0], : shape[1]].astype(np.float64)
    r, c = rows.ravel() / shape[0] - 0.5, cols.ravel() / shape[1] - 0.5
    terms = [np.ones_like(r), r, c] + ([r * r, r * c, c * c] if quadratic else [])
    return np.stack(terms, axis=1)


def image_stats(depth: np.ndarray, rects: np.ndarray) -> dict[str, float]:
    """The statistics of one network input (depth in metres, any offset) and its labels."""
    from scipy.ndimage import binary_erosion, uniform_filter

    d = np.asarray(depth, np.float64)
    shape = d.shape
    z = d.ravel()
    table = np.isfinite(z)
    fits = {}
    for quadratic in (False, False, False, True, True):  # trimmed fits: a plane, then a quadric surface
        a = _design(shape, quadratic)
        coef, *_ = np.linalg.lstsq(a[table], z[table], rcond=None)
        resid = z - a @ coef
        table = np.abs(resid) < TABLE_BAND
        fits[quadratic] = coef
    plane, quad = fits[False], fits[True]
    curvature = _design(shape, True)[:, 3:] @ quad[3:]
    above = -resid.reshape(shape)  # objects are nearer the camera than the table
    table_img = binary_erosion(table.reshape(shape), iterations=2)  # away from object edges
    hf = resid.reshape(shape) - uniform_filter(resid.reshape(shape), 3, mode="nearest")
    grads = plane[1:] / np.array(shape)  # metres per pixel along rows, cols
    openings = np.asarray(rects, np.float64).reshape(-1, 5)[:, 3]
    return {
        "slope_mm_px": 1000 * float(np.hypot(*grads)),
        "curvature_mm": 1000 * float(np.std(curvature[table])),
        "noise_mm": 1000 * float(np.std(hf[table_img])) if table_img.any() else float("nan"),
        "height_mm": 1000 * float(np.percentile(above, 99.5)),
        "object_px": float(np.sum(above > TABLE_BAND)),
        "label_px": float(np.median(openings)) if len(openings) else float("nan"),
        "range_m": float(np.percentile(d, 95) - np.percentile(d, 5)),
    }


def set_stats(spec: DepthSet, size: int, limit: int) -> list[dict[str, float]]:
    """Statistics of up to ``limit`` images of a set, read as the network sees them (depth)."""
    from hrg_jax.data import build_dataset

    kind = "jacquard" if spec.kind == "synthetic" else spec.kind  # built-in data is in Jacquard format
    data_dir = Path(spec.data_dir)
    if spec.kind == "synthetic" and not (data_dir / "synthetic.json").is_file():
        cached = sorted(data_dir.glob("synthetic_*/synthetic.json"))  # a cache root such as WORKDIR/data
        if len(cached) != 1:
            raise ValueError(f"{data_dir}: expected a built-in set (synthetic.json) or a cache folder with "
                             f"exactly one, found {len(cached)}")
        data_dir = cached[0].parent
    depth = "stereo" if spec.kind in ("synthetic", "jacquard") else "perfect"  # built-in: the sensor model's
    train, val = build_dataset(kind, data_dir, input_mode="d", output_size=size, depth=depth,
                               crop_size=spec.window, split="auto")
    rows = []
    for ds in (val, train):
        for pos in range(len(ds)):
            if len(rows) >= limit:
                return rows
            image, rects = ds.example(pos, None)
            rows.append({"set": spec.name, "index": int(ds.indices[pos]), **image_stats(image[..., 0], rects)})
    return rows


def summarise(rows: list[dict], names: list[str]) -> str:
    """Markdown table: median (quartiles) of each statistic per set."""
    lines = ["| statistic | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for stat in STATS:
        cells = []
        for name in names:
            v = np.array([r[stat] for r in rows if r["set"] == name], float)
            v = v[np.isfinite(v)]
            q1, q2, q3 = np.percentile(v, [25, 50, 75]) if len(v) else (np.nan,) * 3
            cells.append(f"{q2:.3g} ({q1:.3g}-{q3:.3g})")
        lines.append(f"| {stat} | " + " | ".join(cells) + " |")
    counts = [str(sum(r["set"] == n for r in rows)) for n in names]
    lines.append("| images | " + " | ".join(counts) + " |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], names: list[str], path: Path) -> None:
    """Histograms of each statistic with the sets overlaid (density, so sizes may differ)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = (len(STATS) + 1) // 2
    fig, grid = plt.subplots(2, cols, figsize=(3.4 * cols, 5.6))
    axes = grid.ravel()
    for ax in axes[len(STATS):]:
        ax.axis("off")
    for ax, stat in zip(axes, STATS):
        values = {n: np.array([r[stat] for r in rows if r["set"] == n], float) for n in names}
        finite = np.concatenate([v[np.isfinite(v)] for v in values.values()])
        lo, hi = np.percentile(finite, [1, 99]) if len(finite) else (0, 1)
        bins = np.linspace(lo, hi if hi > lo else lo + 1, 25)
        for n, v in values.items():
            ax.hist(np.clip(v[np.isfinite(v)], lo, hi), bins=bins, density=True, alpha=0.5, label=n)
        ax.set_title(stat, fontsize=9)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--set", dest="sets", type=parse_set, action="append", required=True,
                    help="NAME=KIND:DIR[:WINDOW], repeatable")
    ap.add_argument("--size", type=int, default=96, help="network input size (px)")
    ap.add_argument("--limit", type=int, default=400, help="images per set at most")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [r for s in a.sets for r in set_stats(s, a.size, a.limit)]
    names = [s.name for s in a.sets]
    with open(out / "stats.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["set", "index", *STATS])
        w.writeheader()
        w.writerows(rows)
    table = summarise(rows, names)
    (out / "summary.md").write_text(table)
    plot(rows, names, out / "stats.png")
    print(table, end="")
    print(f"[depth_stats] {len(rows)} images -> {out}")


if __name__ == "__main__":
    main()
