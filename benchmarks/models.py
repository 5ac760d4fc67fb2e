"""Benchmark every registered model in JAX against the same architecture in PyTorch (eager and
torch.compile) on this machine, in the same run: parameters, forward latency for one image,
and train-step throughput (AdamW, smooth-L1 over the four maps).

    python benchmarks/models.py --models hrgnet_w18_small ggcnn --repeats 3

Ratios are PyTorch time / JAX time: above 1 means JAX is faster. Contenders are timed
round-robin (medians), so a changing load on shared CPUs hits all of them alike.

What was measured on XLA:CPU (jax 0.12) and fixed in hrg_jax/models/layers.py:
- An input-dilated convolution (the textbook transposed conv, and lax.conv_transpose) takes
  s^2 more multiply-adds; ConvTranspose is one dense stride-1 conv + depth-to-space instead.
- A conv whose own padding exceeds (k-1)/2 gets a weight gradient 50-100x slower than with
  SAME/VALID padding (3x3, 56x56x32->128, batch 8: 90 ms with pad 1, 6-10 s with pad 2);
  such convs pad explicitly and run VALID (GG-CNN train step: 0.6 -> 5 images/s).
- XLA flags --xla_cpu_use_onednn / --xla_cpu_experimental_onednn_custom_call: no clear
  change for HRG-Net on a loaded 2-core machine (within run-to-run noise); left off.
"""
from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]  # hrg_jax and the PyTorch twins (tests/torch_ref.py)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from hrg_jax import models  # noqa: E402
from hrg_jax.models.layers import HEADS  # noqa: E402


def timeit(fns: dict[str, Callable[[], Any]], repeats: int, warmup: int) -> dict[str, float]:
    """Median seconds of each blocking `fn()`, timed round-robin so that a changing machine
    load (shared CPUs) affects every contender alike."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def jax_setup(name: str, c: int, size: int, batch: int) -> tuple[Callable[[], None], Callable[[], None]]:
    """Blocking (forward of one image, train step on `batch`) callables of the JAX model."""
    m = models.get(name, input_channels=c)
    rng = np.random.default_rng(0)
    x1 = jnp.asarray(rng.normal(size=(1, size, size, c)), jnp.float32)
    v = jax.jit(lambda k: m.init(k, x1, train=False))(jax.random.key(0))
    fwd = jax.jit(lambda v, x: m.apply(v, x, train=False))
    tx = optax.adamw(1e-4, weight_decay=5e-2)
    # Own copies: the train step donates its state, the forward keeps using `v`.
    params, stats = jax.tree_util.tree_map(jnp.copy, (v["params"], v.get("batch_stats", {})))
    opt = tx.init(params)

    def loss_fn(p: Any, s: Any, x: jax.Array, y: dict) -> tuple[jax.Array, Any]:
        out, upd = m.apply({"params": p, "batch_stats": s}, x, train=True, mutable=["batch_stats"])
        loss = sum(jnp.mean(optax.huber_loss(out[k], y[k])) for k in HEADS)  # = smooth-L1, beta 1
        return loss, upd.get("batch_stats", s)

    @functools.partial(jax.jit, donate_argnums=(0, 1, 2))
    def step(p: Any, s: Any, o: Any, x: jax.Array, y: dict) -> tuple:
        (loss, s), g = jax.value_and_grad(loss_fn, has_aux=True)(p, s, x, y)
        u, o = tx.update(g, o, p)
        return optax.apply_updates(p, u), s, o, loss

    xb = jnp.asarray(rng.normal(size=(batch, size, size, c)), jnp.float32)
    yb = {k: jnp.asarray(rng.uniform(size=(batch, size, size)), jnp.float32) for k in HEADS}
    state = [params, stats, opt]

    def one() -> None:
        p, s, o, loss = step(*state, xb, yb)
        state[:] = [p, s, o]
        loss.block_until_ready()

    return (lambda: jax.block_until_ready(fwd(v, x1))), one


def torch_setup(name: str, c: int, size: int, batch: int, compile_: bool) -> tuple[Callable[[], None], Callable[[], None]]:
    """Blocking (forward of one image, train step) callables of the PyTorch twin."""
    import torch
    import torch.nn.functional as F
    from torch_ref import torch_model

    net = torch_model(name, c)
    x1 = torch.randn(1, c, size, size)
    xb = torch.randn(batch, c, size, size)
    yb = {k: torch.rand(batch, size, size) for k in HEADS}
    fnet = torch.compile(net) if compile_ else net
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4, weight_decay=5e-2)

    def fwd() -> None:
        net.eval()
        with torch.no_grad():
            fnet(x1)

    def step() -> None:
        net.train()
        out = fnet(xb)
        loss = sum(F.smooth_l1_loss(out[k], yb[k]) for k in HEADS)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    if compile_:  # compile both graphs now, so that timing failures surface here
        fwd(), step()
    return fwd, step


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and print one row per model."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", nargs="*", default=None, help="registered names (default: all)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--input-channels", type=int, default=4, choices=(1, 3, 4))
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--no-torch", action="store_true", help="JAX only")
    p.add_argument("--no-compile", action="store_true", help="skip torch.compile")
    args = p.parse_args(argv)
    try:
        import torch
        torch_info = f"torch {torch.__version__}, {torch.get_num_threads()} threads"
    except ImportError:
        args.no_torch, torch_info = True, "torch not installed"
    print(f"# jax {jax.__version__} on {jax.devices()[0].platform} ({os.cpu_count()} cpus); {torch_info}; "
          f"image {args.image_size}, train batch {args.batch_size}, input channels {args.input_channels}; "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}")
    print("# fwd = ms per 1-image forward (eval); train = images/s; ratio = torch time / jax time")
    cols = ["model", "params", "jax fwd", "jax train", "torch fwd", "torch train", "fwd ratio", "train ratio",
            "compiled fwd", "compiled train", "fwd ratio(c)", "train ratio(c)"]
    print(" | ".join(cols))
    for name in args.models or models.names():
        n = models.param_count(name, input_channels=args.input_channels)
        setup = (name, args.input_channels, args.image_size, args.batch_size)
        fns, note = {}, ""
        fns["jax fwd"], fns["jax train"] = jax_setup(*setup)
        if not args.no_torch:
            fns["torch fwd"], fns["torch train"] = torch_setup(*setup, compile_=False)
            if not args.no_compile:
                try:
                    fns["compiled fwd"], fns["compiled train"] = torch_setup(*setup, compile_=True)
                except Exception as e:  # noqa: BLE001  (inductor needs a C++ toolchain)
                    note = f"torch.compile failed: {type(e).__name__}"
        t = timeit(fns, args.repeats, args.warmup)
        row = [name, f"{n:,}"]
        for k in cols[2:]:
            if k.startswith("fwd ratio") or k.startswith("train ratio"):
                kind, src = k.split()[0], "compiled" if "(c)" in k else "torch"
                ok = f"{src} {kind}" in t
                row.append(f"{t[f'{src} {kind}'] / t[f'jax {kind}']:.2f}" if ok else "-")
            elif k in t:
                row.append(f"{1e3 * t[k]:.1f}" if k.endswith("fwd") else f"{args.batch_size / t[k]:.2f}")
            else:
                row.append("-")
        print(" | ".join(row) + (f"  ({note})" if note else ""), flush=True)


if __name__ == "__main__":
    main()
