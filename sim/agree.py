"""Env-by-env agreement of two sweeps of the same envs: `python -m sim.agree DIR_A DIR_B`.

Reads both `outcomes.csv` files (sim.sweep, e.g. `--physics mjx` and `--physics native` with the
same seed, envs and objects) and prints the share of envs with the same outcome (one grasp:
success; clearing: cleared and objects removed), overall and per object. `sim.sweep --against
DIR` puts the same figures into its summary.json.
"""
from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

from hrg_jax.runtime import configure_xla


def read_outcomes(folder: Path) -> list[dict[str, str]]:
    """The rows of folder/outcomes.csv, or a clear error."""
    path = Path(folder) / "outcomes.csv"
    if not path.is_file():
        raise SystemExit(f"{folder}: no outcomes.csv there (the --out DIR of a sim.sweep run)")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def agreement(a: list[dict[str, str]], b: list[dict[str, str]], where: str = "") -> dict[str, Any]:
    """Share of envs whose outcomes agree (rows of two outcomes.csv, env by env), overall and per
    object (an env's first object; 'all' for sweeps of --kinds)."""
    if len(a) != len(b):
        raise SystemExit(f"{where}: {len(a)} envs against {len(b)}; run both with the same --num-envs, "
                         "--objects and objects")
    key = ("cleared", "removed") if "cleared" in a[0] else ("success",)
    per: dict[str, list[int]] = {}
    for i, (ra, rb) in enumerate(zip(a, b)):
        if ra.get("objects") != rb.get("objects"):
            raise SystemExit(f"{where}: env {i} holds {ra.get('objects')} against {rb.get('objects')}")
        same = int(all(int(ra[k]) == int(rb[k]) for k in key))
        per.setdefault((ra.get("objects") or "all").split("+")[0], []).append(same)
    n = sum(len(v) for v in per.values())
    return {"agreement": sum(map(sum, per.values())) / n, "agreement_envs": n,
            "agreement_per_object": {k: sum(v) / len(v) for k, v in sorted(per.items())}}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI: print the agreement of two sweeps as a line per object and a JSON line."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(prog="python -m sim.agree", description=__doc__)
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    res = agreement(read_outcomes(args.a), read_outcomes(args.b), f"{args.a} vs {args.b}")
    for k, v in res["agreement_per_object"].items():
        print(f"  {k}: {100 * v:.1f}%")
    print(f"same outcome in {100 * res['agreement']:.1f}% of {res['agreement_envs']} envs")
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
