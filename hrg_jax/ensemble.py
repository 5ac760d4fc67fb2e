"""Ensembles of exported models: their grasp maps averaged (hrg_jax.models.ensemble).

    python -m hrg_jax.ensemble --out runs/cornell_rgb_ens cornell-rgb runs/cornell_rgb_seed1

writes an exported model directory (model.json + variables/) that ``evaluate.py``,
``hrg_jax.predict``, ``hrg_jax.zoo`` and ``sim.sweep`` take like any other. Every member must
see the same input the same way (input mode, image size, window, pixel scale, width scale);
the test-time symmetry is the members' own when they agree, else ``--tta`` chooses it.
``train.py --ensemble N`` trains the members and writes the same directory in its workdir.
"""
from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hrg_jax import models
from hrg_jax.grasp import spec_decoding
from hrg_jax.models.ensemble import combine_variables

# What every member of an ensemble must share: the input it is given and how its maps are read.
AGREE = ("input", "input_channels", "image_size", "crop", "preprocess", "dataset")


def ensemble_spec(specs: Sequence[Mapping[str, Any]], names: Sequence[str], tta: str | None = None) -> dict[str, Any]:
    """model.json's extras of the ensemble of members with model.json ``specs``: the fields they
    share (refused where they differ), the members' names and the test-time symmetry."""
    first = specs[0]
    for key in AGREE:
        for name, spec in zip(names[1:], specs[1:]):
            if spec.get(key) != first.get(key):
                raise ValueError(f"ensemble: member {name} has {key} {spec.get(key)!r}, member {names[0]} "
                                 f"{first.get(key)!r}; members must see the same input the same way")
    want = spec_decoding(first)._asdict()  # width_scale, jaw_ratio, angle_power, with their defaults
    for name, spec in zip(names[1:], specs[1:]):
        for key, value in spec_decoding(spec)._asdict().items():
            if value != want[key]:
                raise ValueError(f"ensemble: member {name} has {key} {value!r}, member {names[0]} "
                                 f"{want[key]!r}; members must read their maps the same way")
    groups = {s.get("tta", "none") for s in specs}
    if tta is None and len(groups) > 1:
        raise ValueError(f"ensemble: the members' test-time symmetry differs ({sorted(groups)}); choose one with --tta")
    shared = {k: first[k] for k in AGREE if k in first and k not in ("input", "input_channels")}
    return {**shared, "tta": tta or groups.pop(), "members": list(names),
            "train_samples": first.get("train_samples"), "init_from": first.get("init_from"),
            "step": [s.get("step") for s in specs]}


def export_ensemble(out: str | Path, members: Sequence[str | Path], names: Sequence[str] | None = None,
                    tta: str | None = None, source: str | None = None,
                    extra: Mapping[str, Any] | None = None) -> Path:
    """Write the ensemble of the exported models (directories or zoo names) ``members`` to
    ``out``; ``names``: how model.json names them (default: as given); ``extra``: more of
    model.json."""
    if len(members) < 2:
        raise ValueError(f"ensemble: give at least 2 member models, got {len(members)}")
    names = [str(m) for m in members] if names is None else list(names)
    specs, variables = [], []
    for m in members:
        spec, _, v = models.load_variables(m)
        if spec["model"] == "ensemble":
            raise ValueError(f"ensemble: {m} is itself an ensemble; give its members")
        specs.append(spec)
        variables.append(v)
    record = {**ensemble_spec(specs, names, tta), **(extra or {})}
    first = specs[0]
    return models.save(out, "ensemble", first["input_channels"], combine_variables(variables),
                       input_mode=first.get("input", "d"),
                       overrides={"members": [{"model": s["model"], "overrides": s["overrides"]} for s in specs]},
                       **spec_decoding(first)._asdict(),
                       extra={"source": source or f"hrg_jax.ensemble of {', '.join(names)}", **record})


def main(argv: list[str] | None = None) -> Path:
    """CLI: write the ensemble of two or more exported models."""
    from hrg_jax.tta import GROUPS

    ap = argparse.ArgumentParser(prog="python -m hrg_jax.ensemble", description=__doc__.split("\n\n")[0])
    ap.add_argument("members", nargs="+", help="exported model directories or zoo names (two or more)")
    ap.add_argument("--out", required=True, type=Path, help="the ensemble's model directory")
    ap.add_argument("--tta", choices=list(GROUPS), default=None,
                    help="test-time symmetry of the ensemble (default: the members' own)")
    args = ap.parse_args(argv)
    try:
        out = export_ensemble(args.out, args.members, tta=args.tta)
    except (ValueError, FileNotFoundError) as err:
        raise SystemExit(f"hrg_jax.ensemble: {err}") from None
    print(f"[ensemble] {len(args.members)} members -> {out}")
    return out


if __name__ == "__main__":
    main()
