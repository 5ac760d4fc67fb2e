"""Benchmark: batched exact `grasp_correct` vs the usual per-image shapely loop.

Both score the same 10,000 images x 1 prediction x 30 ground truths in one run; prints both
times, the ratio and whether every decision agrees. Reference: the Python loop of the
public codebases (GG-CNN's `calculate_iou_match` style), with shapely's exact polygons.

    python benchmarks/metric.py [--images 10000] [--gts 30] [--repeats 5]
"""
from __future__ import annotations

import argparse
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from shapely.geometry import Polygon

from hrg_jax.grasp import rect_to_corners, wrap_angle
from hrg_jax.metrics import grasp_correct
from hrg_jax.machine import machine_line
from hrg_jax.runtime import configure_xla


def make_data(rng: np.random.Generator, n: int, g: int) -> tuple[np.ndarray, np.ndarray]:
    """Random ground truths around an object centre, and a noisy prediction per image."""
    centre = rng.uniform(50, 250, (n, 1, 2))
    gt = np.concatenate(
        [centre + rng.normal(0, 8, (n, g, 2)), rng.uniform(-math.pi / 2, math.pi / 2, (n, g, 1)),
         rng.uniform(20, 80, (n, g, 1)), rng.uniform(8, 30, (n, g, 1))], -1)
    pick = gt[np.arange(n), rng.integers(0, g, n)]
    pred = pick + np.concatenate(
        [rng.normal(0, 6, (n, 2)), rng.normal(0, 0.5, (n, 1)), rng.normal(0, 10, (n, 1)), rng.normal(0, 4, (n, 1))], -1)
    pred[:, 3:] = np.abs(pred[:, 3:]) + 1
    return pred[:, None].astype(np.float32), gt.astype(np.float32)


def shapely_loop(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """The reference: one image at a time, shapely polygons, first match wins."""
    out = np.zeros(len(pred), bool)
    for i in range(len(pred)):
        p = pred[i, 0].astype(np.float64)
        pp = Polygon(rect_to_corners(p)[:, ::-1])
        for g in gt[i].astype(np.float64):
            if abs(wrap_angle(p[2] - g[2])) > math.pi / 6:
                continue
            gp = Polygon(rect_to_corners(g)[:, ::-1])
            inter = pp.intersection(gp).area
            if inter / (pp.area + gp.area - inter) > 0.25:
                out[i] = True
                break
    return out


def main() -> None:
    """Time both paths on the same data and print the ratio."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=10_000)
    ap.add_argument("--gts", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    pred, gt = make_data(np.random.default_rng(args.seed), args.images, args.gts)
    pv = np.ones(pred.shape[:2], bool)
    gv = np.ones(gt.shape[:2], bool)

    fn = jax.jit(grasp_correct)
    dev = [jnp.asarray(x) for x in (pred, pv, gt, gv)]
    t0 = time.perf_counter()
    ours = np.asarray(fn(*dev).block_until_ready())
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        fn(*dev).block_until_ready()
        times.append(time.perf_counter() - t0)
    jax_s = min(times)

    t0 = time.perf_counter()
    ref = shapely_loop(pred, gt)
    loop_s = time.perf_counter() - t0

    same = bool(np.array_equal(ours, ref))
    print(f"# {machine_line()}")
    print(f"data: {args.images} images x 1 prediction x {args.gts} ground truths (seed {args.seed})")
    print(f"reference  shapely per-image loop : {loop_s:9.3f} s   accuracy {ref.mean():.4f}")
    print(f"hrg_jax    grasp_correct (jit)    : {jax_s:9.4f} s   accuracy {ours.mean():.4f}   "
          f"(compile {compile_s:.2f} s, best of {args.repeats})")
    print(f"speed-up: {loop_s / jax_s:.1f}x   identical decisions: {same} "
          f"({int((ours != ref).sum())} of {len(ref)} differ)")


if __name__ == "__main__":
    main()
