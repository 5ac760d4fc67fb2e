"""Benchmark: train-step images/s on 1 device vs the same step data-parallel over 2 devices.

On CPU the two devices are virtual (XLA_FLAGS=--xla_force_host_platform_device_count=2,
set here before jax is imported), so this measures how well the sharded step uses both
cores against the 1-device reference in the same process.

    python benchmarks/train.py [--model hrgnet_tiny] [--image-size 64] [--batch-size 16] [--steps 10]
"""
from __future__ import annotations

import argparse
import os
import time

os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"

import jax  # noqa: E402
import numpy as np  # noqa: E402

from hrg_jax import models  # noqa: E402
from hrg_jax.config import TrainConfig  # noqa: E402
from hrg_jax.machine import machine_line  # noqa: E402
from hrg_jax.eval_pass import TRAIN_KEYS  # noqa: E402
from hrg_jax.placement import Placement  # noqa: E402
from hrg_jax.train import init_state, make_optimizer, make_train_step, state_to_tree, tree_to_state  # noqa: E402
from hrg_jax.runtime import configure_xla  # noqa: E402


def images_per_s(cfg: TrainConfig, devices: int, steps: int) -> tuple[float, float]:
    """(images/s, compile s) of the jitted train step over `devices` devices."""
    placement = Placement.create(devices)
    module = models.get(cfg.model, input_channels=1, **cfg.model_kwargs())
    tx = make_optimizer(cfg)
    tree = jax.jit(lambda k: state_to_tree(init_state(module, tx, k, 1, cfg.image_size)),
                   out_shardings=placement.replicated)(jax.random.key(0))
    state = tree_to_state(tree)
    step = jax.jit(make_train_step(module, tx, cfg.loss, cfg.width_loss), donate_argnums=0,
                   in_shardings=(placement.replicated, placement.batch),
                   out_shardings=(placement.replicated, placement.replicated))
    rng = np.random.default_rng(0)
    s = cfg.image_size
    host = {"image": rng.normal(size=(cfg.batch_size, s, s, 1)).astype(np.float32),
            **{k: rng.uniform(size=(cfg.batch_size, s, s)).astype(np.float32) for k in TRAIN_KEYS[1:]}}
    batch = placement.put_batch(host, TRAIN_KEYS)
    t0 = time.perf_counter()
    state, m = step(state, batch)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        state, m = step(state, placement.put_batch(host, TRAIN_KEYS))
    jax.block_until_ready(m)
    return steps * cfg.batch_size / (time.perf_counter() - t0), compile_s


def main() -> None:
    """Print 1-device (reference) and 2-device images/s and their ratio."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="hrgnet_tiny")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args()
    cfg = TrainConfig(model=args.model, image_size=args.image_size, batch_size=args.batch_size)
    one, c1 = images_per_s(cfg, 1, args.steps)
    two, c2 = images_per_s(cfg, 2, args.steps)
    print(f"# {machine_line()}")
    print(f"{args.model} @ {args.image_size}px, batch {args.batch_size}, {args.steps} steps, "
          f"{jax.device_count()} local devices ({jax.devices()[0].platform})")
    print(f"reference  1 device : {one:8.1f} images/s   (compile {c1:.1f} s)")
    print(f"sharded    2 devices: {two:8.1f} images/s   (compile {c2:.1f} s)")
    print(f"ratio 2/1: {two / one:.2f}x")


if __name__ == "__main__":
    main()
