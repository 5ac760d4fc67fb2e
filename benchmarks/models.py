"""Model speed, JAX against the PyTorch twins, each contender timed alone in its own process.

    python benchmarks/models.py --models hrgnet_w18_small hrgnet_w48 ggcnn:300 --tasks fwd train \\
        --image-size 224 --batch-sizes 8 32 --rounds 4 --repeats 15 --warmup 3 \\
        --contenders jax jax-bf16 torch torch-bf16 --input-channels 1

Tasks: `fwd` = one 1-image forward in evaluation mode (timed once per model, batch 1, whatever
--batch-sizes says); `train` = one optimizer step on a batch (AdamW lr 1e-4, weight decay 5e-2,
smooth-L1 over the four maps), for every batch size.

Method. Timing two frameworks in one process distorts both (the thread pool of one stays busy,
or spinning, while the other runs), so the driver never imports them: for every (model, task,
batch) it runs --rounds rounds, and in each round starts one fresh worker process per contender,
one after the other, never two at once. The order alternates from round to round (A B C D, then
D C B A, ...) so that slow drift of the machine's load hits every contender alike. A worker
builds its model and inputs (seeded normal images, uniform targets; the same float32 arrays for
every contender), makes --warmup untimed calls (at least one: jit compilation, torch.compile and
first-call allocation happen there), then times --repeats blocking calls and prints one JSON
line {"times": [seconds, ...], "info": "..."}. A worker that fails, crashes or runs past
--worker-timeout is skipped for the remaining rounds of that row; the row shows the error.

Reading the table. `median` is the median over all timed calls of all rounds, in ms for fwd and
as images/s (batch / median step time) for train. `spread` is the lowest and the highest
per-round median in the same unit: when it is wide the machine was not steady, and differences
smaller than it mean nothing. `ratio` = reference time / contender time (reference: --reference,
default torch), so above 1 means the contender is faster than the reference, below 1 slower.
`others` is the most CPU cores that other processes kept busy during a round's timed calls
(from /proc/stat, coarse): well above 0, the machine was shared and the row means little;
PyTorch, with one thread per core, slows down far more than XLA when a core is taken.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from hrg_jax.machine import machine, machine_line
from hrg_jax.runtime import configure_xla

ROOT = Path(__file__).resolve().parents[1]
CONTENDERS = ("jax", "jax-bf16", "torch", "torch-bf16", "torch-compile")
TASKS = ("fwd", "train")
LR, WEIGHT_DECAY = 1e-4, 5e-2


# ----------------------------------------------------------------------------- worker side

Setup = tuple[Callable[[], None], str, int]  # (blocking call, info, parameter count)


def inputs(batch: int, size: int, c: int) -> tuple[Any, dict[str, Any]]:
    """Seeded float32 NHWC images (normal) and [batch, size, size] targets (uniform) per head."""
    import numpy as np

    from hrg_jax.models.layers import HEADS

    rng = np.random.default_rng(0)
    x = rng.normal(size=(batch, size, size, c)).astype(np.float32)
    return x, {k: rng.uniform(size=(batch, size, size)).astype(np.float32) for k in HEADS}


def jax_setup(contender: str, name: str, task: str, size: int, batch: int, c: int) -> Setup:
    """A blocking forward (with the "packed" collection) or train step of the JAX model."""
    from hrg_jax.runtime import enable_onednn

    if contender == "jax-bf16":
        enable_onednn()  # oneDNN dots for bfloat16 (docs/PERFORMANCE.md); before the backend starts
    import jax
    import jax.numpy as jnp
    import optax

    from hrg_jax import models
    from hrg_jax.models import conv_ops
    from hrg_jax.runtime import kernel_gradient_form
    from hrg_jax.models.layers import HEADS

    flags = os.environ.get("XLA_FLAGS", "")  # as XLA will read them (the backend starts below)
    dtype = {"jax": None, "jax-bf16": jnp.bfloat16}[contender]
    m = models.get(name, input_channels=c, **({"dtype": dtype} if dtype is not None else {}))
    xn, yn = inputs(batch, size, c)
    x1 = jnp.asarray(xn[:1])
    v = jax.jit(lambda k: m.init(k, x1, train=False))(jax.random.key(0))
    v = {k: v[k] for k in ("params", "batch_stats") if k in v}
    n_params = models.count(v["params"])
    info = f"jax {jax.__version__} on {jax.devices()[0].platform}; XLA_FLAGS={flags!r}"
    if task == "fwd":
        vp = models.prepare_inference(m, v, image_size=size)
        fwd = jax.jit(lambda v, x: m.apply(v, x, train=False))
        return (lambda: jax.block_until_ready(fwd(vp, x1))), info, n_params

    tx = optax.adamw(LR, weight_decay=WEIGHT_DECAY)

    def loss_fn(p: Any, s: Any, x: jax.Array, y: dict) -> tuple[jax.Array, Any]:
        out, upd = m.apply({"params": p, "batch_stats": s}, x, train=True, mutable=["batch_stats"])
        loss = sum(jnp.mean(optax.huber_loss(out[k], y[k])) for k in HEADS)  # = smooth-L1, beta 1
        return loss, upd.get("batch_stats", s)

    form = kernel_gradient_form()  # as training takes it (hrg_jax.train)

    def step(p: Any, s: Any, o: Any, x: jax.Array, y: dict) -> tuple:
        with conv_ops.kernel_gradients(form):
            (loss, s), g = jax.value_and_grad(loss_fn, has_aux=True)(p, s, x, y)
        u, o = tx.update(g, o, p)
        return optax.apply_updates(p, u), s, o, loss

    jstep = jax.jit(step, donate_argnums=(0, 1, 2))
    xb, yb = jnp.asarray(xn), {k: jnp.asarray(a) for k, a in yn.items()}
    state = [v["params"], v.get("batch_stats", {}), tx.init(v["params"])]

    def one() -> None:
        out = jstep(*state, xb, yb)
        state[:] = out[:3]
        jax.block_until_ready(out)

    return one, info, n_params


def torch_setup(contender: str, name: str, task: str, size: int, batch: int, c: int) -> Setup:
    """A blocking forward (eval, no_grad) or train step of the PyTorch twin: eager float32,
    bfloat16 autocast with channels_last, or torch.compile of the float32 net."""
    import torch
    import torch.nn.functional as F

    torch.set_num_threads(os.cpu_count() or 1)
    sys.path.insert(0, str(ROOT / "tests"))
    from torch_ref import torch_model

    from hrg_jax.models.layers import HEADS

    bf16 = contender == "torch-bf16"
    fmt = torch.channels_last if bf16 else torch.contiguous_format
    net = torch_model(name, c).to(memory_format=fmt)
    n_params = sum(p.numel() for p in net.parameters() if p.requires_grad)
    xn, yn = inputs(batch, size, c)
    xb = torch.from_numpy(xn).permute(0, 3, 1, 2).contiguous(memory_format=fmt)  # NCHW
    x1 = xb[:1].contiguous(memory_format=fmt)
    yb = {k: torch.from_numpy(a) for k, a in yn.items()}
    fnet = torch.compile(net) if contender == "torch-compile" else net
    info = f"torch {torch.__version__}, {torch.get_num_threads()} threads"

    def forward(x: torch.Tensor) -> dict[str, torch.Tensor]:
        if not bf16:
            return fnet(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return fnet(x)

    if task == "fwd":
        net.eval()

        def fwd() -> None:
            with torch.no_grad():
                forward(x1)

        return fwd, info, n_params

    net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=LR, weight_decay=WEIGHT_DECAY)

    def step() -> None:
        out = forward(xb)
        loss = sum(F.smooth_l1_loss(out[k].float(), yb[k]) for k in HEADS)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step, info, n_params


def busy_seconds() -> float | None:
    """CPU seconds all processes have run since boot (/proc/stat), None where unreadable."""
    try:
        f = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = f
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def worker(args: argparse.Namespace) -> None:
    """Time one contender alone and print {"times", "info", "params"} (or {"error"}) as JSON."""
    sys.path.insert(0, str(ROOT))
    try:
        setup = jax_setup if args.worker.startswith("jax") else torch_setup
        fn, info, n_params = setup(args.worker, args.model, args.task, args.image_size, args.batch, args.input_channels)
        try:
            for _ in range(max(args.warmup, 1)):
                fn()
        except Exception as e:
            if args.worker == "torch-compile":  # inductor needs a working C++ toolchain
                raise RuntimeError(f"torch.compile failed: {type(e).__name__}: {e}") from e
            raise
        times = []
        busy0, own0, t0 = busy_seconds(), sum(os.times()[:2]), time.perf_counter()
        for _ in range(args.repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        busy1, own1, t1 = busy_seconds(), sum(os.times()[:2]), time.perf_counter()
        # Cores kept busy by other processes while this one was timed (coarse: 10 ms ticks).
        others = None if busy0 is None or busy1 is None else max(0.0, (busy1 - busy0 - (own1 - own0)) / (t1 - t0))
        out: dict[str, Any] = {"times": times, "info": info, "params": n_params, "others": others}
    except Exception as e:  # noqa: BLE001  (reported to the driver, which carries on)
        out = {"error": f"{type(e).__name__}: {e}"}
    print(json.dumps(out), flush=True)
    sys.exit(1 if "error" in out else 0)


# ----------------------------------------------------------------------------- driver side

@dataclass
class Result:
    """All rounds of one contender on one (model, task, batch)."""

    rounds: list[list[float]] = field(default_factory=list)
    infos: list[str] = field(default_factory=list)  # each round's worker info
    others: list[float | None] = field(default_factory=list)  # each round's load by other processes
    error: str = ""

    def median(self) -> float:
        return statistics.median([t for r in self.rounds for t in r])

    def round_medians(self) -> list[float]:
        return [statistics.median(r) for r in self.rounds]


def run_worker(cmd: list[str], timeout: float) -> dict[str, Any]:
    """Run one worker (in its own process group, killed whole on timeout); its last JSON line."""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        return {"error": f"timeout after {timeout:g} s"}
    for line in reversed(stdout.splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    tail = stderr.strip().splitlines()[-1:] or ["no output"]
    return {"error": f"exit code {p.returncode}: {tail[0][:200]}"}


def version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"


def parse_model(spec: str, default_size: int) -> tuple[str, int]:
    """NAME or NAME:SIZE."""
    name, _, size = spec.partition(":")
    return name, int(size) if size else default_size


def fmt(t: float, task: str, batch: int) -> str:
    """Seconds per call as ms (fwd) or images/s (train)."""
    return f"{1e3 * t:.2f}" if task == "fwd" else f"{batch / t:.2f}"


def main(argv: list[str] | None = None) -> None:
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", nargs="+", default=["hrgnet_w18_small"], metavar="NAME[:SIZE]",
                   help="registered model names, each optionally with its own image size")
    p.add_argument("--tasks", nargs="+", choices=TASKS, default=list(TASKS))
    p.add_argument("--image-size", type=int, default=224, help="default image size (px)")
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[8], help="train batch sizes")
    p.add_argument("--input-channels", type=int, default=4, choices=(1, 3, 4))
    p.add_argument("--contenders", nargs="+", choices=CONTENDERS, default=["jax", "torch"])
    p.add_argument("--reference", default="torch", choices=CONTENDERS, help="ratio = reference time / contender time")
    p.add_argument("--rounds", type=int, default=3, help="worker processes per contender and row")
    p.add_argument("--repeats", type=int, default=10, help="timed calls per worker")
    p.add_argument("--warmup", type=int, default=2, help="untimed calls per worker (at least 1)")
    p.add_argument("--worker-timeout", type=float, default=900.0, help="seconds per worker")
    p.add_argument("--quick", action="store_true", help="smoke test: rounds 1, repeats 3, warmup 1")
    p.add_argument("--json", type=Path, metavar="OUT", help="also write all raw times here")
    p.add_argument("--worker", choices=CONTENDERS, help=argparse.SUPPRESS)
    p.add_argument("--model", help=argparse.SUPPRESS)
    p.add_argument("--task", choices=TASKS, help=argparse.SUPPRESS)
    p.add_argument("--batch", type=int, default=1, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return worker(args)
    if args.quick:
        args.rounds, args.repeats, args.warmup = 1, 3, 1

    command = shlex.join(sys.orig_argv)
    rows: list[tuple[str, int, str, int]] = []  # (model, size, task, batch)
    for spec in args.models:
        name, size = parse_model(spec, args.image_size)
        for task in args.tasks:
            rows += [(name, size, task, b) for b in (args.batch_sizes if task == "train" else [1])]

    results: dict[tuple, dict[str, Result]] = {}
    infos: dict[str, set[str]] = {}
    params: dict[str, int] = {}
    for row in rows:
        name, size, task, batch = row
        res = results[row] = {k: Result() for k in args.contenders}
        for r in range(args.rounds):
            for k in args.contenders if r % 2 == 0 else args.contenders[::-1]:
                if res[k].error:
                    continue
                cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", k, "--model", name, "--task", task,
                       "--image-size", str(size), "--batch", str(batch), "--repeats", str(args.repeats),
                       "--warmup", str(args.warmup), "--input-channels", str(args.input_channels)]
                t0 = time.perf_counter()
                out = run_worker(cmd, args.worker_timeout)
                if "error" in out or not out.get("times"):
                    res[k].error = out.get("error", "no times")
                    status = f"ERROR {res[k].error}"
                else:
                    res[k].rounds.append(out["times"])
                    res[k].infos.append(out.get("info", ""))
                    res[k].others.append(out.get("others"))
                    infos.setdefault(k, set()).add(out.get("info", ""))
                    params.setdefault(name, out.get("params", 0))
                    others = out.get("others")
                    status = (f"median {fmt(statistics.median(out['times']), task, batch)}"
                              + (f", others {others:.1f} cores" if others is not None else ""))
                print(f"[{name}:{size} {task} b{batch} round {r + 1}/{args.rounds}] {k}: {status} "
                      f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    print(f"# {machine_line()}; jax {version('jax')}, torch {version('torch')}")
    for k in args.contenders:
        for info in sorted(infos.get(k, ())):
            print(f"# {k} workers: {info}")
        if len(infos.get(k, ())) > 1:
            print(f"# WARNING: {k} workers did not all run with the same settings (the code changed mid-run?)")
    print(f"# command: {command}")
    print("# others = most CPU cores kept busy by other processes during a round's timed calls"
          " (a contender's numbers mean little when it is well above 0)")
    print(f"# {args.rounds} rounds x {args.repeats} timed calls ({args.warmup} warm-up) per contender, one process each;"
          f" fwd = ms per 1-image forward (eval), train = images/s per optimizer step;"
          f" spread = min-max of round medians; ratio = {args.reference} time / contender time (>1: contender faster)")
    print()
    print("| model | size | params | task | batch | contender | median | spread | ratio | others |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (name, size, task, batch), res in results.items():
        ref = res.get(args.reference)
        ref_t = ref.median() if ref is not None and ref.rounds else None
        for k, rs in res.items():
            cells = [name, str(size), f"{params[name]:,}" if name in params else "-", task, str(batch), k]
            if not rs.rounds:
                cells += [f"error: {rs.error[:120]}", "-", "-", "-"]
            else:
                t, meds = rs.median(), rs.round_medians()
                lo, hi = sorted((fmt(min(meds), task, batch), fmt(max(meds), task, batch)), key=float)
                note = f" (then error: {rs.error[:80]})" if rs.error else ""
                load = [o for o in rs.others if o is not None]
                cells += [fmt(t, task, batch) + note, f"{lo}-{hi}", f"{ref_t / t:.2f}" if ref_t else "-",
                          f"{max(load):.1f}" if load else "-"]
            print("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")

    if args.json:
        dump = {"command": command, "machine": machine(),
                "versions": {"jax": version("jax"), "torch": version("torch")},
                "infos": {k: sorted(v) for k, v in infos.items()}, "params": params,
                "settings": {k: getattr(args, k) for k in ("rounds", "repeats", "warmup", "input_channels", "reference")},
                "rows": [{"model": n, "image_size": s, "task": t, "batch": b,
                          "contenders": {k: {"times": rs.rounds, "infos": rs.infos, "others": rs.others, "error": rs.error}
                                         for k, rs in res.items()}}
                         for (n, s, t, b), res in results.items()]}
        args.json.write_text(json.dumps(dump, indent=1) + "\n")


if __name__ == "__main__":
    main()
