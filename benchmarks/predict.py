"""End-to-end grasp prediction latency: a raw sensor depth image in, ranked grasps out.

    python benchmarks/predict.py                       # hrgnet_tiny@96, HRG-Net W18-small and W48 @224
    python benchmarks/predict.py --models ggcnn:300 --sensor 480,640 --repeats 20

Each row times ``GraspPredictor.__call__`` on one 480x640 float32 depth image in metres with
holes (a RealSense-like frame): input checks, host->device copy, hole filling, the
whole-image window resized to the network size, the network, decoding, the camera frame and
the Python grasp list, after compile (median and 90th percentile of --repeats calls), and
the exported jax.export program on the same image. Random-initialised weights: latency does
not depend on them. The paper reports 52.6 ms per image for HRG-Net on a GPU (RTX 2080 Super);
the rows here are this machine's CPU (or whichever backend jax uses, printed).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from hrg_jax import models  # noqa: E402
from hrg_jax.predict.core import Protocol  # noqa: E402
from hrg_jax.predict.exported import load as load_exported  # noqa: E402
from hrg_jax.predict.predictor import GraspPredictor  # noqa: E402
from hrg_jax.machine import machine_line  # noqa: E402
from hrg_jax.runtime import configure_xla  # noqa: E402

DEFAULT = ("hrgnet_tiny:96", "hrgnet_w18_small:224", "hrgnet_w48:224")
PAPER_MS = 52.6  # the paper: HRG-Net, ms per image on an RTX 2080 Super GPU
INTR = (615.0, 615.0, 319.5, 239.5)  # RealSense-like intrinsics for the 480x640 frame


def sensor_depth(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    """A tabletop-like depth frame (m): a tilted plane, a few boxes, 2% holes as 0 and NaN."""
    rng = np.random.default_rng(seed)
    h, w = shape
    rows, cols = np.mgrid[:h, :w]
    depth = 0.7 + 0.05 * rows / h
    for _ in range(4):
        r, c, s = rng.integers(0, h - 60), rng.integers(0, w - 60), rng.integers(20, 60)
        depth[r:r + s, c:c + s] -= rng.uniform(0.02, 0.1)
    depth[rng.random(shape) < 0.01] = 0.0
    depth[rng.random(shape) < 0.01] = np.nan
    return depth.astype(np.float32)


def time_calls(fn, repeats: int) -> tuple[float, float, float]:
    """(first call s, median ms, p90 ms) of fn()."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - t0))
    return first, statistics.median(times), float(np.percentile(times, 90))


def bench(name: str, size: int, depth: np.ndarray, repeats: int, export: bool, precision: str = "float32") -> dict:
    """One model: in-process predictor and exported program, end to end."""
    module = models.get(name, input_channels=1)
    variables = jax.jit(lambda k: module.init(k, jnp.zeros((1, size, size, 1)), train=False))(jax.random.key(0))
    spec = {"model": name, "input_channels": 1, "overrides": {}}
    module, variables = models.inference_model(spec, module, variables, precision, size)  # as GraspPredictor.load
    pred = GraspPredictor(module, variables, spec, Protocol("d", size, None, "benchmark"))
    first, med, p90 = time_calls(lambda: pred(depth, intrinsics=INTR, top_k=5), repeats)
    row = {"model": name, "size": size, "params": models.registry.count(variables["params"]),
           "compile_s": first, "ms": med, "p90": p90, "exp_ms": float("nan")}
    if export:
        with tempfile.TemporaryDirectory() as tmp:
            pred.export(tmp, depth.shape, top_k=5)
            prog = load_exported(tmp)
            _, row["exp_ms"], _ = time_calls(lambda: prog(depth, intrinsics=INTR), repeats)
    return row


def main(argv: list[str] | None = None) -> list[dict]:
    """Print the latency table."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=list(DEFAULT), help="NAME:SIZE entries")
    ap.add_argument("--sensor", default="480,640", help="H,W of the sensor depth image")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--no-export", action="store_true", help="skip timing the exported program")
    ap.add_argument("--precision", choices=tuple(models.PRECISIONS), default="float32",
                    help="network compute dtype (docs/PERFORMANCE.md)")
    args = ap.parse_args(argv)
    if args.precision == "bfloat16":
        from hrg_jax.runtime import enable_onednn

        enable_onednn()  # before the first jax computation
    depth = sensor_depth(tuple(int(v) for v in args.sensor.split(",")))
    dev = jax.devices()[0]
    print(f"# {machine_line()}")
    print(f"device: {dev.platform} ({dev.device_kind}), {jax.device_count()} device(s); sensor "
          f"{depth.shape[0]}x{depth.shape[1]} depth, whole image -> network size; {args.repeats} timed calls; "
          f"{args.precision}; XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    rows = []
    for entry in args.models:
        name, _, size = entry.partition(":")
        rows.append(bench(name, int(size or 224), depth, args.repeats, not args.no_export, args.precision))
        r = rows[-1]
        print(f"  {name}@{r['size']}: {r['ms']:.1f} ms (p90 {r['p90']:.1f}), exported {r['exp_ms']:.1f} ms, "
              f"first call {r['compile_s']:.1f} s", flush=True)
    print(f"\n| model | input | params | ms/image, {dev.platform} here (median / p90) | exported program (ms) | first call (s) |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['model']} | {r['size']} | {r['params']:,} | {r['ms']:.1f} / {r['p90']:.1f} | "
              f"{r['exp_ms']:.1f} | {r['compile_s']:.1f} |")
    print(f"| HRG-Net (the paper) | 224 | | {PAPER_MS} (GPU: RTX 2080 Super, there) | | |")
    return rows


if __name__ == "__main__":
    main()
