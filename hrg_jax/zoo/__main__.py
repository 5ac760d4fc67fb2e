"""The model zoo's command line (docs/ZOO.md).

    python -m hrg_jax.zoo                                  # list the shipped models, figures, commands
    python -m hrg_jax.zoo add NAME WORKDIR --command CMD   # ship a finished training run as NAME
    python -m hrg_jax.zoo score NAME KEY -- EVALUATE_FLAGS # measure a figure on the shipped weights
"""
from __future__ import annotations

import argparse
import datetime
import json
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from hrg_jax import shipped
from hrg_jax.runtime import configure_xla, use_compile_cache

# Config fields that hold a machine's paths: the card keeps the command (relative paths) instead.
_PATH_FIELDS = ("workdir", "data_dir", "init_from", "synthetic_meshes")


def _relative(value: Any) -> Any:
    """A path as given when relative, else only its name (no machine's absolute path is shipped)."""
    return Path(value).name if isinstance(value, str) and Path(value).is_absolute() else value


def _commit() -> str:
    """The commit the code was at (with -dirty when the tree had changes), or 'unknown'."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("-dirty" if dirty else "")


def _machine() -> dict[str, Any]:
    from hrg_jax.machine import machine, machine_line
    from hrg_jax.runtime import bits_record

    return {"cpu": machine_line(), "isa": machine()["isa"], **bits_record()}


def _write_card(name: str, info: dict[str, Any]) -> None:
    (shipped.ZOO_DIR / name / shipped.CARD).write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")


def add(name: str, workdir: str, command: str, description: str, replace: bool = False,
        commit: str | None = None) -> dict[str, Any]:
    """Ship the exported model of a finished run (WORKDIR/model.json + variables) as ``name``."""
    from hrg_jax import models
    from hrg_jax.config import load_config

    if not name.replace("-", "").isalnum() or name != name.lower():
        raise SystemExit(f"zoo names are lower case letters, digits and '-', got {name!r}")
    out = shipped.ZOO_DIR / name
    if out.exists() and not replace:
        raise SystemExit(f"hrg_jax/zoo/{name} exists: replace a shipped model only deliberately (--replace), "
                         "in a commit that says what changed and by how much")
    made_at = commit or _commit()  # before this writes into the package's own (tracked) folder
    src = Path(workdir)
    spec, module, variables = models.load_variables(src)
    cfg = load_config(src) if (src / "config.json").is_file() else None
    out.mkdir(parents=True, exist_ok=True)
    storage = models.write_weights(out / shipped.WEIGHTS, variables)
    spec = {**spec, "source": f"hrg_jax.zoo {name}: {spec.get('source', '')}".strip(),
            "init_from": _relative(spec.get("init_from")), "weights": {"file": shipped.WEIGHTS, "storage": storage}}
    (out / "model.json").write_text(json.dumps(spec, indent=2, sort_keys=True) + "\n")
    data: dict[str, Any] = {"dataset": spec.get("dataset"), "train_samples": spec.get("train_samples")}
    config = None
    if cfg is not None:
        config = {k: v for k, v in json.loads(cfg.to_json()).items() if k not in _PATH_FIELDS}
        data["data_dir"] = _relative(cfg.data_dir)
        if cfg.dataset == "synthetic":  # the built-in set's cache key: the same key, the same images
            from hrg_jax.pipeline import synthetic_dir

            data["cache_key"] = synthetic_dir(cfg, src.resolve(), generate=False).name
    info = {"name": name, "description": description, "model": spec["model"], "input": spec.get("input"),
            "parameters": models.count(variables["params"]),
            "made_by": {"command": command, "commit": made_at, "date": datetime.date.today().isoformat(),
                        **_machine()},
            "config": config, "data": data,
            "weights": {"file": shipped.WEIGHTS, "sha256": shipped.sha256(out / shipped.WEIGHTS),
                        "bytes": (out / shipped.WEIGHTS).stat().st_size, "storage": storage},
            "figures": {}}
    _write_card(name, info)
    print(f"[zoo] {name}: {spec['model']} from {workdir}, {info['weights']['bytes'] / 1e6:.2f} MB "
          f"-> hrg_jax/zoo/{name}", flush=True)
    return info


def score(name: str, key: str, flags: list[str], description: str = "") -> dict[str, Any]:
    """Evaluate the shipped weights with ``evaluate.py NAME FLAGS`` and record the figure as ``key``."""
    from hrg_jax.evaluate import build_parser, run
    from hrg_jax.runtime import enable_onednn_for

    absolute = [f for f in flags if Path(f).is_absolute()]
    if absolute:
        raise SystemExit(f"give data folders as relative paths (a card is shipped): {absolute}")
    with tempfile.TemporaryDirectory() as tmp:
        args = build_parser().parse_args([name, *flags, "--out", tmp])
        enable_onednn_for(args.precision)  # before the first jax computation, as evaluate.py's main does
        info = shipped.check(name)
        res = run(args)
    figure = {"accuracy": res["accuracy"], "correct": round(res["accuracy"] * res["n_images"]),
              "n_images": res["n_images"], "accuracy_topn": res["accuracy_topn"], "top_n": res["top_n"],
              "flags": flags, "command": shlex.join(["python", "evaluate.py", name, *flags]),
              "description": description, "date": datetime.date.today().isoformat(), **_machine()}
    info["figures"][key] = figure
    _write_card(name, info)
    print(f"[zoo] {name} {key}: {figure['correct']}/{figure['n_images']} = {100 * figure['accuracy']:.1f}%", flush=True)
    return figure


def listing() -> str:
    """The shipped models with their figures and commands, as text."""
    lines = []
    for name in shipped.names():
        c = shipped.card(name)
        lines.append(f"{name}: {c['model']} ({c['input']} input, {c['parameters']:,} parameters, "
                     f"{c['weights']['bytes'] / 1e6:.1f} MB) - {c['description']}")
        lines.append(f"  made by: {c['made_by']['command']}  (commit {c['made_by']['commit'][:12]}, "
                     f"{c['made_by']['date']})")
        for key, f in c["figures"].items():
            lines.append(f"  {key}: {100 * f['accuracy']:.1f}% ({f['correct']}/{f['n_images']})  {f['command']}")
    return "\n".join(lines) if lines else "hrg_jax.zoo ships no models"


def main(argv: list[str] | None = None) -> Any:
    """List, add or score zoo models."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    use_compile_cache()  # a second call loads its programs instead of compiling them
    argv = list(sys.argv[1:] if argv is None else argv)
    flags: list[str] = []
    if "--" in argv:
        argv, flags = argv[:argv.index("--")], argv[argv.index("--") + 1:]
    ap = argparse.ArgumentParser(prog="python -m hrg_jax.zoo", description="Trained models that ship with hrg-jax.")
    sub = ap.add_subparsers(dest="cmd")
    sub.add_parser("list", help="the shipped models, their figures and commands (the default)")
    a = sub.add_parser("add", help="ship a finished training run (its exported model) under a name")
    a.add_argument("name")
    a.add_argument("workdir")
    a.add_argument("--command", required=True, help="the command that trained it (recorded on the card)")
    a.add_argument("--description", default="")
    a.add_argument("--replace", action="store_true", help="replace a shipped model of that name")
    a.add_argument("--commit", default=None, help="the commit the run was trained at (default: the current one)")
    s = sub.add_parser("score", help="measure a figure on the shipped weights: score NAME KEY -- EVALUATE_FLAGS")
    s.add_argument("name")
    s.add_argument("key")
    s.add_argument("--description", default="")
    args = ap.parse_args(argv)
    if args.cmd == "add":
        return add(args.name, args.workdir, args.command, args.description, args.replace, args.commit)
    if args.cmd == "score":
        if not flags:
            ap.error("score NAME KEY -- EVALUATE_FLAGS (e.g. -- --dataset cornell --data-dir DIR --split all)")
        return score(args.name, args.key, flags, args.description)
    print(listing())
    return None


if __name__ == "__main__":
    main()
