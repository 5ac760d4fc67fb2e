"""Sweep grasps/s with 1 and 2 jax.distributed processes beside one process on 2 devices.

    python benchmarks/distributed.py [--physics native] [--num-envs 32] [--mode oracle]

Each layout runs `python -m sim.sweep` with the same seed on localhost: one process on one
CPU device, one process on 2 virtual devices (the reference), and 2 processes of one device
each (coordinator on 127.0.0.1). Prints grasps/s (run time after compile, gathered outcomes
included) and whether outcomes.csv equals the reference's. On a 2-core machine the layouts
share the same 2 cores: the figures show correctness and overhead, not scaling.
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

from hrg_jax.machine import machine, machine_line
from hrg_jax.runtime import configure_xla

ROOT = Path(__file__).resolve().parents[1]


def _sweep(out: Path, nproc: int, devices: int, sweep_args: list[str], timeout: float) -> dict:
    """Run one sweep layout; returns its summary (process 0's)."""
    cmd = [sys.executable, "-m", "sim.sweep", *sweep_args, "--devices", str(devices), "--out", str(out)]
    env = dict(os.environ)
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".cache" / "jax"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    procs = []
    try:
        for pid in range(nproc):
            penv = dict(env) if nproc == 1 else dict(env, JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                                                     JAX_NUM_PROCESSES=str(nproc), JAX_PROCESS_ID=str(pid))
            procs.append(subprocess.Popen(cmd, env=penv, cwd=ROOT, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE, text=True))
        errs = [p.communicate(timeout=timeout)[1] for p in procs]
        if any(p.returncode for p in procs):
            raise SystemExit(f"{nproc} process(es): exit codes {[p.returncode for p in procs]}\n{errs[0][-2000:]}")
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    return json.loads((out / "summary.json").read_text())


def main() -> None:
    """Run the three layouts and print the table plus a JSON line."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--physics", choices=("mjx", "native"), default="native")
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--mode", default="oracle")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=1200)
    args = ap.parse_args()
    sweep_args = ["--num-envs", str(args.num_envs), "--mode", args.mode, "--physics", args.physics,
                  "--seed", str(args.seed)]
    layouts = [("1 process, 2 devices (reference)", 1, 2), ("1 process, 1 device", 1, 1),
               ("2 processes x 1 device", 2, 1)]
    print(f"# {machine_line()}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ref = None
        for name, nproc, devices in layouts:
            out = Path(tmp) / f"p{nproc}d{devices}"
            s = _sweep(out, nproc, devices, sweep_args, args.timeout)
            outcomes = (out / "outcomes.csv").read_bytes()
            ref = outcomes if ref is None else ref
            rows.append({"layout": name, "processes": nproc, "devices_per_process": devices,
                         "grasps_per_s": s["grasps_per_s"], "run_s": s["run_s"], "compile_s": s["compile_s"],
                         "success_rate": s["success_rate"], "outcomes_equal_reference": outcomes == ref})
            r = rows[-1]
            print(f"{name:34s} | {r['grasps_per_s']:7.2f} grasps/s | run {r['run_s']:6.1f} s | compile "
                  f"{r['compile_s']:5.1f} s | success {r['success_rate']:.3f} | outcomes = reference: "
                  f"{r['outcomes_equal_reference']}", flush=True)
    print(json.dumps({"physics": args.physics, "num_envs": args.num_envs, "mode": args.mode,
                      "machine": machine(), "rows": rows}))


if __name__ == "__main__":
    main()
