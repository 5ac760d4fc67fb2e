"""Dataset check: ``python -m hrg_jax.data.check DATA_DIR --dataset {jacquard,cornell,cornell_crops}``.

Loads every sample (bad files and lines are all listed; the exit status is 1 when there are
any, unless ``--skip-bad``), summarises sizes, depth
range and rectangle counts, and measures the label round trip: each sample's targets drawn at
the training resolution, decoded back to rectangles (hrg_jax.grasp.decode) and scored with
the exact metric (hrg_jax.metrics.grasp_correct) against that sample's own rectangles.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hrg_jax.data import open_source
from hrg_jax.data.base import DatasetError
from hrg_jax.data import registry
from hrg_jax.data.preprocess import prepare, protocol_crop_size
from hrg_jax.grasp import decode_batch, draw_targets
from hrg_jax.metrics import grasp_correct
from hrg_jax.runtime import configure_xla


def _roundtrip(rect_sets: list[np.ndarray], size: int, chunk: int = 8) -> np.ndarray:
    """Per sample: does the top-1 decoded grasp of its own target maps match its rectangles?"""
    @jax.jit
    def score(maps, gt, gt_valid):
        d = decode_batch(maps, max_grasps=1)
        return grasp_correct(d.rects, d.valid, gt, gt_valid)

    out = []
    for k in range(0, len(rect_sets), chunk):
        part = rect_sets[k:k + chunk]
        g = 1 << int(np.ceil(np.log2(max(max(len(r) for r in part), 1))))  # few distinct shapes
        maps = {key: np.zeros((chunk, size, size), np.float32) for key in ("pos", "cos", "sin", "width")}
        gt, gt_valid = np.zeros((chunk, g, 5), np.float32), np.zeros((chunk, g), bool)
        for j, r in enumerate(part):
            for key, v in draw_targets(r, (size, size)).items():
                maps[key][j] = v
            gt[j, :len(r)], gt_valid[j, :len(r)] = r, True
        ok = np.asarray(score({k2: jnp.asarray(v) for k2, v in maps.items()}, gt, gt_valid))
        out.append(ok[:len(part)])
    return np.concatenate(out) if out else np.zeros(0, bool)


def inspect_dataset(data_dir: str | Path, dataset: str = "jacquard", *, depth: str = "perfect",
                    size: int = 224, crop_size: int | None = None, roundtrip: bool = True) -> dict:
    """Summary dict: n_samples, n_grasps, n_bad, bad, sizes, depth range, roundtrip_accuracy."""
    src = open_source(dataset, data_dir, depth=depth, skip_bad=True)
    crop_size = protocol_crop_size(dataset, size, crop_size)
    has_depth = not registry.get(dataset).rgb_only
    sizes: dict[str, int] = {}
    counts, dmin, dmax, rect_sets, names = [], np.inf, -np.inf, [], []
    for i in range(len(src)):
        try:
            s = src.load(i, depth=has_depth)
        except DatasetError as err:
            src.bad.add(err)
            continue
        key = f"{s.rgb.shape[1]}x{s.rgb.shape[0]}"
        sizes[key] = sizes.get(key, 0) + 1
        counts.append(len(s.grasps))
        valid = s.depth[np.isfinite(s.depth) & (s.depth > 0)] if has_depth else np.zeros(0)
        if valid.size:
            dmin, dmax = min(dmin, float(valid.min())), max(dmax, float(valid.max()))
        _, rects = prepare(s.rgb, s.depth, s.grasps, output_size=size, input_mode="d" if has_depth else "rgb",
                           crop_size=crop_size)
        inside = (rects[:, 0] >= 0) & (rects[:, 0] <= size - 1) & (rects[:, 1] >= 0) & (rects[:, 1] <= size - 1)
        rect_sets.append(rects[inside])
        names.append(s.name)
    ok = _roundtrip(rect_sets, size) if roundtrip and rect_sets else np.zeros(0, bool)
    return {
        "data_dir": str(data_dir), "dataset": dataset, "depth": depth,
        "n_samples": len(counts), "n_listed": len(src), "n_grasps": int(np.sum(counts)),
        "grasps_per_sample": {"min": int(np.min(counts)), "mean": float(np.mean(counts)),
                              "max": int(np.max(counts))} if counts else None,
        "n_bad": len(src.bad), "bad": src.bad.summary(), "image_sizes": sizes,
        "depth_range_m": [dmin, dmax] if counts and has_depth else None, "resolution": size,
        "roundtrip_accuracy": float(ok.mean()) if ok.size else None,
        "roundtrip_failures": [n for n, good in zip(names, ok) if not good][:50],
    }


def main(argv: list[str] | None = None) -> dict:
    """CLI: print (and optionally write as JSON) the summary of a dataset folder."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", type=Path)
    ap.add_argument("--dataset", choices=registry.real_names(), default="jacquard")
    ap.add_argument("--depth", choices=["perfect", "stereo"], default="perfect")
    ap.add_argument("--size", type=int, default=224, help="training resolution of the round trip")
    ap.add_argument("--crop-size", type=int, default=None)
    ap.add_argument("--no-roundtrip", action="store_true")
    ap.add_argument("--skip-bad", action="store_true",
                    help="exit 0 although bad files were found (they are listed either way; without it "
                         "the check exits 1 when any file is bad, like train.py and evaluate.py stop)")
    ap.add_argument("--json", type=Path, default=None, help="also write the summary here")
    a = ap.parse_args(argv)
    try:
        summary = inspect_dataset(a.data_dir, a.dataset, depth=a.depth, size=a.size, crop_size=a.crop_size,
                                  roundtrip=not a.no_roundtrip)
    except DatasetError as e:
        raise SystemExit(f"error: {e}")
    print(f"{summary['dataset']} at {summary['data_dir']}: {summary['n_samples']} samples "
          f"({summary['n_listed']} listed), {summary['n_grasps']} grasp rectangles, {summary['n_bad']} bad")
    for b in summary["bad"]:
        print(f"  bad: {b['file']}" + (f", line {b['line']}" if b["line"] else "") + f": {b['reason']}")
    print(f"  image sizes {summary['image_sizes']}, depth range {summary['depth_range_m']} m, "
          f"grasps per sample {summary['grasps_per_sample']}")
    if summary["roundtrip_accuracy"] is not None:
        print(f"  label round trip at {a.size}x{a.size}: {100 * summary['roundtrip_accuracy']:.1f}% correct")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(summary, indent=1))
    if summary["n_bad"] and not a.skip_bad:
        raise SystemExit(f"error: {summary['n_bad']} bad files or lines (listed above); train.py and evaluate.py "
                         "stop on them unless given --skip-bad")
    return summary


if __name__ == "__main__":
    main()
