"""Why a network's grasps failed where the oracle's held: `python -m sim.attribute NET_DIR ORACLE_DIR`.

Both folders are one-grasp sweeps of the same envs (sim.sweep, the same --seed, --num-envs,
--objects and objects; NET_DIR a network's --mode closed or open, ORACLE_DIR --mode oracle). Env i
holds the same scene in both, so each failed network grasp is set beside the oracle's grasp of
the same object, from what outcomes.csv records (the executed grasp and the object's lift).
Each failure gets the first cause that fits:

- no grasp found: the network's plan never became valid;
- dropped at the lift: the object rose at least LIFT_SEEN, then was lost (the grip held at
  first: a slip, often a grasp closed above a round object's middle);
- wrong point: the object never rose, the grasp centre more than POINT_TOL from the oracle's;
- too high: never rose, the hand closed more than HEIGHT_TOL above the oracle's height;
- wrong angle: never rose, the opening direction more than ANGLE_TOL from the oracle's (on a
  round object, a standing can say, the angle does not matter: read it as the next);
- missed, near the oracle's grasp: none of the above (a finger that hit the object on the
  descent, a push, a grasp the oracle's margin tolerates and the network's does not).

A collision on the descent is not told apart: outcomes.csv records no contact of the descent.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from hrg_jax.world.geometry import wrap_half_pi
from sim.agree import read_outcomes

LIFT_SEEN = 0.01  # m the object rose before it was lost
POINT_TOL = 0.02  # m between the grasp centres (xy)
HEIGHT_TOL = 0.005  # m above the oracle's closing height
ANGLE_TOL = np.radians(30.0)  # the rectangle metric's angle tolerance
CAUSES = ("no grasp found", "dropped at the lift", "wrong point", "too high", "wrong angle",
          "missed, near the oracle's grasp")


def cause(net: dict[str, str], oracle: dict[str, str]) -> str:
    """The first cause of CAUSES that fits a failed network grasp beside the oracle's of its env."""
    if not int(net["grasp_valid"]):
        return CAUSES[0]
    if float(net["lift_dz"]) >= LIFT_SEEN:
        return CAUSES[1]
    offset = np.hypot(float(net["grasp_x"]) - float(oracle["grasp_x"]), float(net["grasp_y"]) - float(oracle["grasp_y"]))
    if offset > POINT_TOL:
        return CAUSES[2]
    if float(net["grasp_z"]) - float(oracle["grasp_z"]) > HEIGHT_TOL:
        return CAUSES[3]
    if abs(wrap_half_pi(float(net["grasp_psi"]) - float(oracle["grasp_psi"]))) > ANGLE_TOL:  # a jaw is symmetric
        return CAUSES[4]
    return CAUSES[5]


def attribute(net: list[dict[str, str]], oracle: list[dict[str, str]], where: str = "") -> dict[str, Any]:
    """Per object: envs, network and oracle successes, and the causes of the network's failures
    (CAUSES) in the envs where the oracle's grasp held."""
    if len(net) != len(oracle):
        raise SystemExit(f"{where}: {len(net)} envs against {len(oracle)}; run both with the same --num-envs, "
                         "--objects and objects")
    if "grasp_valid" not in net[0] or "grasp_valid" not in oracle[0]:
        raise SystemExit(f"{where}: one-grasp sweeps only (--task grasp): no executed grasp in outcomes.csv")
    per: dict[str, dict[str, Any]] = {}
    for i, (rn, ro) in enumerate(zip(net, oracle)):
        if rn["objects"] != ro["objects"]:
            raise SystemExit(f"{where}: env {i} holds {rn['objects']} against {ro['objects']}; use the same --seed")
        obj = per.setdefault(rn["objects"].split("+")[0], {"envs": 0, "network": 0, "oracle": 0,
                                                             "oracle_failed_too": 0, **{c: 0 for c in CAUSES}})
        obj["envs"] += 1
        obj["network"] += int(rn["success"])
        obj["oracle"] += int(ro["success"])
        if not int(rn["success"]):
            if int(ro["success"]):
                obj[cause(rn, ro)] += 1
            else:
                obj["oracle_failed_too"] += 1
    total = {k: sum(o[k] for o in per.values()) for k in next(iter(per.values()))}
    return {"per_object": dict(sorted(per.items())), "total": total}


def table(res: dict[str, Any]) -> str:
    """The markdown table of `attribute`: a row per object and the total."""
    head = ["object", "network", "oracle", *CAUSES, "both failed"]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for name, o in [*res["per_object"].items(), ("**all**", res["total"])]:
        cells = [f"{o['network']}/{o['envs']}", f"{o['oracle']}/{o['envs']}", *(str(o[c] or "") for c in CAUSES),
                 str(o["oracle_failed_too"] or "")]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI: print the causes table and a JSON line."""
    ap = argparse.ArgumentParser(prog="python -m sim.attribute", description=__doc__.splitlines()[0])
    ap.add_argument("network", type=Path, help="a network's one-grasp sweep (--out DIR)")
    ap.add_argument("oracle", type=Path, help="the oracle's sweep of the same envs")
    args = ap.parse_args(argv)
    res = attribute(read_outcomes(args.network), read_outcomes(args.oracle), f"{args.network} vs {args.oracle}")
    print(table(res))
    print(json.dumps(res["total"]))
    return res


if __name__ == "__main__":
    main()
