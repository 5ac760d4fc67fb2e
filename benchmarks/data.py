"""Input pipeline vs train step throughput at 224x224 with augmentation.

    python benchmarks/data.py [--dataset synthetic|jacquard] [--data-dir DIR] [--model NAME]

Prints samples/s of the full training pipeline (read, crop, zoom, rotate, normalise, draw
targets, collate) for 0..N worker threads, the train step's samples/s for the model, and the
time the train loop waits for input when both run together, so it is visible whether input
is the bottleneck.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from hrg_jax.data import Loader, build_dataset
from hrg_jax.machine import machine_line
from hrg_jax.runtime import configure_xla


def pipeline_rate(ds, batch: int, workers: int, batches: int) -> float:
    """Samples per second of the training loader alone."""
    ld = Loader(ds, batch, seed=0, train=True, num_workers=workers, max_grasps=64)
    it = ld.forever()
    next(it)  # thread start-up and first reads
    t = time.perf_counter()
    for _ in range(batches):
        next(it)
    return batches * batch / (time.perf_counter() - t)


def make_step(model: str, channels: int, size: int, batch: int):
    """(jitted step, state, description): hrg_jax.train's step if present, else our own."""
    import jax
    import jax.numpy as jnp
    import optax

    from hrg_jax import models
    from hrg_jax.models import conv_ops
    from hrg_jax.runtime import kernel_gradient_form

    module = models.get(model, input_channels=channels)
    tx = optax.adamw(1e-4, weight_decay=5e-2)  # paper §III
    try:
        from hrg_jax.train import init_state, make_train_step

        state = init_state(module, tx, jax.random.key(0), channels, size)
        step = make_train_step(module, tx, "mse", kernel_gradient=kernel_gradient_form())
        return jax.jit(step, donate_argnums=0), state, "hrg_jax.train.make_train_step"
    except ImportError:
        pass
    variables = module.init(jax.random.key(0), jnp.zeros((1, size, size, channels)), train=False)
    state = (variables["params"], variables.get("batch_stats", {}), tx.init(variables["params"]))

    form = kernel_gradient_form()  # as training takes it (hrg_jax.train)

    def step(state, b):
        params, stats, opt = state

        def loss_fn(p):
            out, upd = module.apply({"params": p, "batch_stats": stats}, b["image"], train=True,
                                    mutable=["batch_stats"])
            return sum(jnp.mean((out[k] - b[k]) ** 2) for k in ("pos", "cos", "sin", "width")), upd

        with conv_ops.kernel_gradients(form):
            (loss, upd), g = jax.value_and_grad(loss_fn, has_aux=True)(params)
        u, opt = tx.update(g, opt, params)
        return (optax.apply_updates(params, u), upd.get("batch_stats", {}), opt), {"loss": loss}

    return jax.jit(step, donate_argnums=0), state, "forward+backward+adamw (own)"


def main() -> None:
    """Run the benchmark and print a small table."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="synthetic", choices=["synthetic", "jacquard", "cornell"])
    ap.add_argument("--data-dir", type=Path, default=None)
    ap.add_argument("--cache-dir", type=Path, default=Path("workdir/bench_data"))
    ap.add_argument("--num", type=int, default=64, help="synthetic images to generate if needed")
    ap.add_argument("--model", default=None, help="default: TrainConfig's model")
    ap.add_argument("--input", default="rgbd", choices=["d", "rgb", "rgbd"])
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--batches", type=int, default=10)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--max-workers", type=int, default=2)
    ap.add_argument("--no-step", action="store_true")
    a = ap.parse_args()
    data_dir = a.data_dir
    if a.dataset == "synthetic" and data_dir is None:
        from hrg_jax.data import synthetic  # MuJoCo: only for the built-in data

        data_dir = synthetic.ensure(a.cache_dir, a.num, 0, synthetic.RenderConfig(size=a.size))
    train, _ = build_dataset(a.dataset, data_dir, input_mode=a.input, output_size=a.size)
    print(f"# {machine_line()}")
    print(f"dataset {a.dataset}: {len(train)} training samples, input {a.input}, {a.size}x{a.size}, "
          f"batch {a.batch}, augmentation on")
    for w in range(a.max_workers + 1):
        print(f"  pipeline, {w} worker threads: {pipeline_rate(train, a.batch, w, a.batches):8.1f} samples/s")
    if a.no_step:
        return
    import jax

    if a.model is None:
        try:
            from hrg_jax.config import TrainConfig

            a.model = TrainConfig().model
        except ImportError:
            a.model = "hrgnet_w18_small"
    step, state, how = make_step(a.model, train.channels, a.size, a.batch)
    ld = Loader(train, a.batch, seed=0, train=True, num_workers=a.max_workers, max_grasps=64)
    it = ld.forever()
    b = next(it)
    state, m = step(state, b)  # compile
    jax.block_until_ready(m)
    t = time.perf_counter()
    for _ in range(a.steps):
        state, m = step(state, b)
    jax.block_until_ready(m)
    step_rate = a.steps * a.batch / (time.perf_counter() - t)
    print(f"  train step ({a.model}, {how}), fixed batch: {step_rate:8.1f} samples/s")
    wait, t = 0.0, time.perf_counter()
    for _ in range(a.steps):
        t0 = time.perf_counter()
        b = next(it)
        wait += time.perf_counter() - t0
        state, m = step(state, b)
        jax.block_until_ready(m)
    total = time.perf_counter() - t
    print(f"  train loop with the loader: {a.steps * a.batch / total:8.1f} samples/s, "
          f"waiting for input {100 * wait / total:.1f}% of the time")
    print(f"  devices: {jax.devices()}; numpy {np.__version__}")


if __name__ == "__main__":
    main()
