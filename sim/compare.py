"""Closed vs open loop, model vs model, near vs far, 1 vs several objects (paper §III-C, §IV).

    python -m sim.compare --checkpoint hrgnet=runs/quick --checkpoint ggcnn=runs/ggcnn --out results/compare

Every cell is a seeded `sim.sweep` over the same scenes (the seed fixes the scenes, so all
models and modes grasp the same objects); results.md lists success rates with 95% Wilson
intervals and their half-widths, and compare.png plots them. The default 400 envs a cell give
a 95% interval of at most ±4.9 points at any success rate. Started as several processes (as
sim.sweep), every cell's envs are split over all processes and process 0 writes the report.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np

from hrg_jax.runtime import setup_cpu_jax
from sim import sweep


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The comparison grid."""
    ap = argparse.ArgumentParser(prog="python -m sim.compare", description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", required=True, metavar="NAME=DIR",
                    help="a model to compare (exported model dir or training workdir); repeat")
    ap.add_argument("--modes", nargs="+", default=["closed", "open"], choices=sweep.MODES)
    ap.add_argument("--heights", nargs="+", type=float, default=[0.3, 0.55], help="near and far z_max (m)")
    ap.add_argument("--objects", nargs="+", type=int, default=[1, 3])
    ap.add_argument("--kinds", default="box", help="object kinds per slot, as sim.sweep --kinds")
    ap.add_argument("--num-envs", type=int, default=400)
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--physics", choices=sweep.PHYSICS, default="mjx")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunk", type=int, default=64, help="MJX envs per compiled batch (as sim.sweep --chunk)")
    ap.add_argument("--devices", type=int, default=2,
                    help="CPU: virtual devices to shard each MJX batch over (as sim.sweep --devices)")
    ap.add_argument("--against", type=Path, default=None, metavar="DIR",
                    help="another compare OUT (e.g. --physics native): report env-by-env agreement per cell")
    ap.add_argument("--out", type=Path, default=Path("results/compare"))
    return ap.parse_args(argv)


def cells(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Every (model, mode, start height, objects) cell of the grid."""
    models = [c.split("=", 1) for c in args.checkpoint]
    for m in models:
        if len(m) != 2 or not m[0] or not m[1]:
            raise SystemExit(f"--checkpoint wants NAME=DIR, got {'='.join(m)!r}")
    return [{"model": name, "checkpoint": ckpt, "mode": mode, "start_height": h, "objects": k}
            for (name, ckpt), mode, h, k in itertools.product(models, args.modes, args.heights, args.objects)]


def cell_name(cell: dict[str, Any]) -> str:
    """Folder name of a cell under OUT/cells."""
    return f"{cell['model']}_{cell['mode']}_z{cell['start_height']:g}_k{cell['objects']}"


def outcomes(cell_dir: Path) -> np.ndarray:
    """Per-env success (0/1) of a finished cell, in env order."""
    with open(cell_dir / "outcomes.csv", newline="") as f:
        return np.array([int(r["success"]) for r in csv.DictReader(f)])


def paired_difference(a: np.ndarray, b: np.ndarray, z: float = 1.96) -> tuple[float, float, float]:
    """Mean of a - b over the same envs and its 95% interval (normal approximation of the
    paired differences: the same seeded scenes in both cells)."""
    if len(a) != len(b) or len(a) == 0:
        raise ValueError(f"paired cells need the same envs, got {len(a)} and {len(b)}")
    d = a.astype(float) - b.astype(float)
    half = z * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("inf")
    return float(d.mean()), float(d.mean() - half), float(d.mean() + half)


def run(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Run every cell not finished yet (each writes OUT/cells/NAME/summary.json); then the report."""
    setup_cpu_jax(args.devices)
    from hrg_jax import distributed  # jax is imported after the XLA flags are set

    distributed.initialize()  # no-op unless started as several processes
    rows = []
    for cell in cells(args):
        out = args.out / "cells" / cell_name(cell)
        if not distributed.agree(int((out / "summary.json").is_file())):  # process 0 decides for all
            sweep.run(sweep.SweepConfig(
                checkpoint=cell["checkpoint"], mode=cell["mode"], start_height=cell["start_height"],
                objects=cell["objects"], kinds=args.kinds, num_envs=args.num_envs, resolution=args.resolution,
                physics=args.physics, seed=args.seed, devices=args.devices, chunk=args.chunk, out=str(out)))
        if not distributed.is_main():
            continue  # process 0 reads the cells and writes the report
        s = json.loads((out / "summary.json").read_text())
        want = {"num_envs": args.num_envs, "seed": args.seed, "resolution": args.resolution,
                "physics": args.physics, "kinds": list(sweep.parse_kinds(args.kinds))}
        stale = {k: (s.get(k), v) for k, v in want.items() if s.get(k) != v}
        if stale:
            raise SystemExit(f"{out / 'summary.json'} was made with other settings (found, wanted): {stale}; "
                             "use another --out")
        row = {**cell, "success_rate": s["success_rate"], "ci95": s["ci95"], "num_envs": s["num_envs"],
               "grasps_per_s": s["grasps_per_s"]}
        other = None if args.against is None else args.against / "cells" / cell_name(cell)
        if other is not None and (other / "outcomes.csv").is_file():
            a, b = outcomes(out), outcomes(other)
            row["against_success_rate"] = float(b.mean())
            row["agreement"] = float(np.mean(a == b)) if len(a) == len(b) else None
        rows.append(row)
    if distributed.is_main():
        report(rows, args)
    return rows


def report(rows: list[dict[str, Any]], args: argparse.Namespace) -> None:
    """results.md, results.json and compare.png."""
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1) + "\n")
    against = any("agreement" in r for r in rows)
    extra = (f" {args.against} | same outcome |", "---:|---:|") if against else ("", "")
    lines = ["| model | mode | start height (m) | objects | success | 95% interval | ± | envs |" + extra[0],
             "|---|---|---:|---:|---:|---|---:|---:|" + extra[1]]
    for r in rows:
        lo, hi = r["ci95"]
        line = (f"| {r['model']} | {r['mode']} | {r['start_height']:g} | {r['objects']} | "
                f"{100 * r['success_rate']:.1f}% | {100 * lo:.1f}-{100 * hi:.1f}% | {50 * (hi - lo):.1f} | "
                f"{r['num_envs']} |")
        if against:
            agree = r.get("agreement")
            line += (f" {100 * r['against_success_rate']:.1f}% | {'-' if agree is None else f'{100 * agree:.1f}%'} |"
                     if "against_success_rate" in r else " - | - |")
        lines.append(line)
    text = ("# Closed-loop grasping comparison\n\n" + "\n".join(lines) +
            f"\n\nSeed {args.seed} (the same scenes in every cell), objects {args.kinds}, {args.physics} physics, "
            f"{args.resolution} px eye-in-hand depth.\n" + paired_tables(rows, args))
    (args.out / "results.md").write_text(text)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6, 0.5 * len(rows) + 2), 3.8))
    xs = range(len(rows))
    rates = [100 * r["success_rate"] for r in rows]
    err = [[100 * (r["success_rate"] - r["ci95"][0]) for r in rows], [100 * (r["ci95"][1] - r["success_rate"]) for r in rows]]
    colours = ["tab:blue" if r["mode"] == "closed" else "tab:orange" if r["mode"] == "open" else "tab:gray" for r in rows]
    ax.bar(xs, rates, yerr=err, capsize=3, color=colours)
    ax.set_xticks(list(xs), [f"{r['model']}\n{r['mode']}\nz{r['start_height']:g} k{r['objects']}" for r in rows],
                  fontsize=6)
    ax.set_ylabel("grasp success (%)")
    ax.set_ylim(0, 100)
    fig.tight_layout()
    fig.savefig(args.out / "compare.png", dpi=100)
    plt.close(fig)


def paired_tables(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """Closed minus open loop per model, and each model minus the first, on the same envs."""
    by_key = {(r["model"], r["mode"], r["start_height"], r["objects"]): r for r in rows}
    models = list(dict.fromkeys(r["model"] for r in rows))
    out = []

    def diff_line(label: str, a: dict[str, Any], b: dict[str, Any]) -> str:
        d, lo, hi = paired_difference(outcomes(args.out / "cells" / cell_name(a)),
                                      outcomes(args.out / "cells" / cell_name(b)))
        return f"| {label} | {a['start_height']:g} | {a['objects']} | {100 * d:+.1f} | {100 * lo:+.1f} to {100 * hi:+.1f} |"

    head = ["", "| {} | start height (m) | objects | difference (points) | 95% interval |", "|---|---:|---:|---:|---|"]
    lines = [diff_line(f"{r['model']}: closed - open", r, by_key[(r["model"], "open", r["start_height"], r["objects"])])
             for r in rows  # model-major, as cells() orders them
             if r["mode"] == "closed" and (r["model"], "open", r["start_height"], r["objects"]) in by_key]
    if lines:
        out += ["\n## Closed minus open loop (paired: the same scenes)"] + [head[0], head[1].format("model"), head[2]] + lines
    lines = [diff_line(f"{r['model']} - {models[0]} ({r['mode']})", r,
                       by_key[(models[0], r["mode"], r["start_height"], r["objects"])])
             for r in rows if r["model"] != models[0] and (models[0], r["mode"], r["start_height"], r["objects"]) in by_key]
    if lines:
        out += [f"\n## Each model minus {models[0]} (paired)"] + [head[0], head[1].format("comparison"), head[2]] + lines
    return "\n".join(out) + ("\n" if out else "")


def main(argv: list[str] | None = None) -> None:
    """CLI entry point."""
    args = parse_args(argv)
    if run(args):  # process 0; the others return no rows
        print((args.out / "results.md").read_text())


if __name__ == "__main__":
    main()
