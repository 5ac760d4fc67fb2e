"""The robot network's validation suite: closed-loop sweeps on objects no reported figure uses.

The YCB objects are where the robot's network is reported (docs/SIM_TASKS.md); a recipe for it
is chosen here instead, on built-in objects drawn by fixed seeds:

- ``objects``: 32 irregular objects of the scene world (4 of each kind: blob, rock, rock
  cluster, extrusion, mug, bowl, pan, U; hrg_jax.world.export, seed 5), written as OBJ files
  and grasped as a folder of meshes, 4 envs each (seed 13): 128 envs;
- ``kinds``: the six built-in kinds that told the grasp-height rules apart, 32 envs each at
  the mesh sweeps' 20 N (seed 21): sphere, lying and standing capsule, a U 8-16 cm tall, a box
  12-22 cm tall and 4-8 cm wide, a 4-7 cm box: 192 envs;
- ``clear``: 32 tables of four (box, sphere, T, standing capsule; seed 23) cleared: objects
  removed of 128;
- ``tools``: 16 flat hand tools of the scene world's "tool" kind (scissors, wrenches, clamps;
  seed 7), as OBJ files, 4 envs each (seed 17): 64 envs.

    python -m sim.validate --checkpoint MODEL --resolution 96 --out runs/val/NAME [-- SWEEP FLAGS]

Flags after ``--`` go to every sweep (a controller setting, say). Finished sweeps are read from
their summary.json, so a killed run goes on where it stopped. The total is the successes over
all four parts (512 trials; the first three, 448); validation.md holds the table.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from sim.stats import wilson_interval

OBJECT_KINDS = ("blob", "rock", "rock_cluster", "extrusion", "mug", "bowl", "pan", "U")
OBJECT_SEED, OBJECTS_PER_KIND = 5, 4
# flat hand tools (the scene world's "tool": scissors, wrenches, clamps), 16 of them
TOOL_SEED, TOOLS = 7, 16
# (suite, sweep, flags): every sweep closed loop on native physics
SUITES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("objects", "irregular", ("--num-envs", "4", "--seed", "13")),
    ("kinds", "sphere", ("--num-envs", "32", "--seed", "21", "--grip-force", "20", "--kinds", "sphere")),
    ("kinds", "capsule_lying", ("--num-envs", "32", "--seed", "21", "--grip-force", "20", "--kinds", "capsule_lying")),
    ("kinds", "capsule_standing",
     ("--num-envs", "32", "--seed", "21", "--grip-force", "20", "--kinds", "capsule_standing")),
    ("kinds", "U_tall", ("--num-envs", "32", "--seed", "21", "--grip-force", "20", "--kinds", "U",
                         "--half-height", "0.04,0.08")),
    ("kinds", "box_tall", ("--num-envs", "32", "--seed", "21", "--grip-force", "20", "--kinds", "box",
                           "--half-height", "0.06,0.11", "--half-size", "0.02,0.04")),
    ("kinds", "box", ("--num-envs", "32", "--seed", "21", "--grip-force", "20", "--kinds", "box")),
    ("clear", "tables_of_4", ("--num-envs", "32", "--seed", "23", "--task", "clear", "--objects", "4",
                              "--kinds", "box,sphere,T,capsule_standing")),
    ("tools", "tools", ("--num-envs", "4", "--seed", "17")),
)
PARTS = ("objects", "kinds", "clear", "tools")


def _counts(summary: dict[str, Any]) -> tuple[int, int]:
    """(successes, trials) of a sweep: grasps of its envs, or objects removed of a clearing."""
    if summary.get("task") == "clear":
        return int(summary["objects_removed"]), int(summary["objects_placed"])
    return int(summary["successes"]), int(summary["num_envs"])


def run(checkpoint: str, resolution: int, out: Path, sweep_flags: list[str]) -> dict[str, Any]:
    """Run (or read) every sweep of the suite; write validation.json and validation.md."""
    from hrg_jax.world.export import export_objects
    from sim import sweep

    folders = {"objects": (out / "objects", OBJECT_KINDS, OBJECTS_PER_KIND, OBJECT_SEED),
               "tools": (out / "tool_objects", ("tool",), TOOLS, TOOL_SEED)}
    for suite, (folder, kinds, per_kind, seed) in folders.items():
        if any(row[0] == suite for row in SUITES) and not (folder / "objects.json").is_file():
            export_objects(folder, kinds, per_kind, seed)
    rows = []
    for suite, name, flags in SUITES:
        where = out / name
        argv = ["--checkpoint", checkpoint, "--resolution", str(resolution), "--physics", "native",
                "--mode", "closed", *flags, *sweep_flags, "--out", str(where)]
        if suite in folders:
            argv += ["--objects-dir", str(folders[suite][0])]
        done = where / "summary.json"
        if done.is_file() and json.loads(done.read_text()).get("validate_argv") == argv:
            summary = json.loads(done.read_text())
        else:
            print(f"[validate] {name}: python -m sim.sweep {' '.join(argv)}", flush=True)
            summary = sweep.run(sweep.parse_args(argv))
            done.write_text(json.dumps({**summary, "validate_argv": argv}, indent=2, default=str) + "\n")
        wins, n = _counts(summary)
        rows.append({"suite": suite, "sweep": name, "successes": wins, "trials": n,
                     "per_object": {k: v["successes"] for k, v in summary.get("per_object", {}).items()}})
    total = {s: [sum(r[k] for r in rows if r["suite"] == s) for k in ("successes", "trials")]
             for s in PARTS if any(r["suite"] == s for r in rows)}
    wins, n = sum(r["successes"] for r in rows), sum(r["trials"] for r in rows)
    result = {"checkpoint": checkpoint, "resolution": resolution, "sweep_flags": sweep_flags, "rows": rows,
              "suites": total, "successes": wins, "trials": n, "ci95": list(wilson_interval(wins, n))}
    (out / "validation.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# Validation of `{checkpoint}` ({resolution} px{', ' + ' '.join(sweep_flags) if sweep_flags else ''})",
             "", "| suite | sweep | successes |", "|---|---|---:|"]
    lines += [f"| {r['suite']} | {r['sweep']} | {r['successes']}/{r['trials']} |" for r in rows]
    lines += [f"| **{s}** | | **{w}/{t}** |" for s, (w, t) in total.items()]
    lines.append(f"| **all** | | **{wins}/{n}** ({100 * result['ci95'][0]:.1f}-{100 * result['ci95'][1]:.1f}%) |")
    (out / "validation.md").write_text("\n".join(lines) + "\n")
    return result


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    sweep_flags = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(prog="python -m sim.validate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="exported model DIR or a zoo name")
    ap.add_argument("--resolution", type=int, default=96, help="the camera's image size (the model's input)")
    ap.add_argument("--out", required=True, type=Path, help="folder of the sweeps and the table")
    args = ap.parse_args(argv)
    banned = {"--checkpoint", "--resolution", "--out", "--objects-dir", "--physics", "--mode", "--seed",
              "--num-envs", "--kinds", "--task"} & set(sweep_flags)
    if banned:
        raise SystemExit(f"sim.validate: {', '.join(sorted(banned))} after -- would change the suite itself; "
                         "only controller or model settings may follow --")
    args.out.mkdir(parents=True, exist_ok=True)
    result = run(args.checkpoint, args.resolution, args.out, sweep_flags)
    print((args.out / "validation.md").read_text(), end="")
    return result


if __name__ == "__main__":
    main()
