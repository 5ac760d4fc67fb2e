"""Choose a recipe on folds: one training recipe on the 5 ``cv`` folds of the Cornell crops.

    python -m hrg_jax.cv --out runs/cv/cornell_rgb --preset cornell_rgb --data-dir ../shared/data/cornell_crops
    python -m hrg_jax.cv --out runs/cv/w18_224 --preset cornell_rgb --data-dir DIR --image-size 224 --width-scale 150
    python -m hrg_jax.cv --out runs/cv/cornell_rgb --folds 0 1 --real cornell=../shared/data/cornell_samples ...

Every flag but ``--out``, ``--folds`` and ``--real`` is train.py's: the recipe. Fold K trains in
``OUT/fold{K}`` with ``--split cv --fold K`` (the fixed split's training blocks, 5 folds by
blocks of image ids; the fixed held-out blocks are on neither side, so recipes chosen here leave
the held-out figure unchosen), is scored on its validation fold with the exact metric, and
``OUT/cv.md`` / ``OUT/cv.json`` give every fold and the mean ± std. An interrupted run resumes
where it stopped; a finished fold is not trained again; a different recipe in the same OUT is
refused (the recipe, with the convolution routing that changes its bits, is kept in
``OUT/recipe.json``).
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import shlex
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import jax

from hrg_jax.config import FREE_FIELDS, TrainConfig, config_difference, parse_args as parse_train_args
from hrg_jax.data import registry
from hrg_jax.evaluate import score_once
from hrg_jax.grasp import ANGLE_POWER, JAW_RATIO, Q_SIGMA, THRESHOLD, decode_batch
from hrg_jax.metrics import grasp_correct
from hrg_jax.runtime import bits_record, configure_xla, use_compile_cache
from hrg_jax.train import train

N_FOLDS = 5
_PER_FOLD = ("split", "fold", "workdir")  # what differs between the folds of one recipe


def fold_configs(recipe: TrainConfig, out: Path, folds: list[int]) -> list[TrainConfig]:
    """One TrainConfig per fold: the recipe on ``--split cv --fold K`` in ``OUT/fold{K}``."""
    if not registry.has_split(recipe.dataset, "cv"):
        raise ValueError(f"hrg_jax.cv chooses recipes on the Cornell crops' cv folds: give --dataset "
                         f"cornell_crops (or --preset cornell_rgb), got --dataset {recipe.dataset}")
    bad = [k for k in folds if not 0 <= k < N_FOLDS]
    if bad:
        raise ValueError(f"--folds {bad}: folds are 0..{N_FOLDS - 1}")
    return [dataclasses.replace(recipe, split="cv", fold=k, workdir=str(out / f"fold{k}")).validate() for k in folds]


def recipe_record(recipe: TrainConfig) -> dict[str, Any]:
    """What makes a fold's bits: the recipe without its per-fold fields, and the convolution
    library XLA uses on this CPU (docs/PERFORMANCE.md)."""
    fields = {k: v for k, v in dataclasses.asdict(recipe).items() if k not in _PER_FOLD}
    return {"recipe": fields, **bits_record()}


def check_recipe(out: Path, record: dict[str, Any]) -> None:
    """Write OUT/recipe.json, or refuse an OUT made with another recipe (folds would mix)."""
    path = out / "recipe.json"
    if path.is_file():
        old = json.loads(path.read_text())
        diff = config_difference(old["recipe"], record["recipe"], FREE_FIELDS | set(_PER_FOLD))
        diff += [k for k in bits_record() if old.get(k) != record.get(k)]
        if diff:
            raise ValueError(f"{path}: {out} holds folds of another recipe ({', '.join(diff)} differ); "
                             "give a new --out")
        return
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")


def run_fold(cfg: TrainConfig, real: dict[str, str], quiet: bool = False) -> dict[str, Any]:
    """Train (or resume) one fold, score it on its validation fold and on each real folder."""
    workdir = Path(cfg.workdir)
    results = workdir / "results.json"
    timing = workdir / "cv_wall.json"
    if not results.is_file():
        t0 = time.perf_counter()
        res = train(cfg, quiet=quiet)
        before = json.loads(timing.read_text())["train_s"] if timing.is_file() else 0.0
        timing.write_text(json.dumps({"train_s": before + time.perf_counter() - t0}) + "\n")  # resumes add up
        if res.interrupted:
            raise SystemExit("[cv] interrupted; rerun the same command to continue")
    # float32 on every CPU: the fold table then agrees with training's validation and the decode
    # table (evaluate.py's default picks bfloat16 where the CPU has a fast bfloat16 path)
    f32 = ("--precision", "float32")
    row = score_once(workdir, "--split", "val", "--top-n", str(cfg.top_n), "--batch-size", str(cfg.batch_size), *f32)
    out = {"fold": cfg.fold, "accuracy": row["accuracy"], "accuracy_topn": row["accuracy_topn"],
           "n_images": row["n_images"], "train_s": json.loads(timing.read_text())["train_s"] if timing.is_file()
           else None, "workdir": str(workdir)}
    for name, folder in real.items():
        r = score_once(workdir, "--dataset", name, "--data-dir", folder, "--split", "all", *f32,
                       out=workdir / f"real_{name}")
        out[f"real_{name}"] = r["accuracy"]
        out[f"real_{name}_n"] = r["n_images"]
    return out


def summarise(rows: list[dict[str, Any]], record: dict[str, Any], command: str, out: Path) -> dict[str, Any]:
    """cv.json and cv.md: each fold and the mean ± std over folds (std over folds, n - 1)."""
    def stats(key: str) -> dict[str, float]:
        vals = [r[key] for r in rows]
        return {"mean": statistics.fmean(vals), "std": statistics.stdev(vals) if len(vals) > 1 else 0.0}

    keys = ["accuracy", "accuracy_topn"] + sorted(k for k in rows[0] if k.startswith("real_") and not k.endswith("_n"))
    summary = {"command": command, "n_folds": len(rows), **{k: stats(k) for k in keys}, "folds": rows, **record}
    (out / "cv.json").write_text(json.dumps(summary, indent=2) + "\n")
    head = ["fold", "validation crops", "top-1", "top-5"] + [k.replace("_", " ") for k in keys[2:]] + ["train (min)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for r in rows:
        cells = [str(r["fold"]), str(r["n_images"]), f"{100 * r['accuracy']:.1f}%", f"{100 * r['accuracy_topn']:.1f}%"]
        cells += [f"{round(r[k] * r[k + '_n'])}/{r[k + '_n']}" for k in keys[2:]]
        cells.append(f"{r['train_s'] / 60:.1f}" if r["train_s"] else "–")
        lines.append("| " + " | ".join(cells) + " |")
    mean = ["mean ± std", str(sum(r["n_images"] for r in rows))]
    mean += [f"{100 * summary[k]['mean']:.1f} ± {100 * summary[k]['std']:.1f}%" for k in keys]
    mean.append(f"{sum(r['train_s'] or 0 for r in rows) / 60:.0f} in all")
    lines.append("| " + " | ".join(mean) + " |")
    (out / "cv.md").write_text(f"# Cross-validation: {len(rows)} cv folds of the Cornell crops\n\n`{command}`\n\n"
                               + "\n".join(lines) + "\n\nTop-1 and top-5 of each fold's final model on its "
                               "validation fold (blocks of 10 image ids), exact metric; the fixed held-out "
                               "blocks are in no fold.\n")
    return summary


def parse_decodings(items: list[str], tta: str = "none", jaw: float = JAW_RATIO,
                    angle: float = ANGLE_POWER) -> list[dict[str, Any]]:
    """``q_sigma=0,1,2 threshold=0,0.2 jaw=0.5,0.7 angle=0,0.5 tta=none,d4`` -> every
    combination, as decode settings (``jaw``: a rectangle's jaw over its opening; ``angle``: the
    peaks ranked by Q x rho^angle, grasp.ANGLE_POWER; ``tta``: the test-time symmetry group of
    hrg_jax.tta the network's maps are averaged over; ``tta``, ``jaw`` and ``angle`` when not
    given: the recipe's own)."""
    from hrg_jax.tta import GROUPS, check_group

    axes: dict[str, list[Any]] = {"q_sigma": [Q_SIGMA], "threshold": [THRESHOLD], "jaw": [jaw], "angle": [angle],
                                  "tta": [tta]}
    for item in items:
        name, sep, values = item.partition("=")
        if not sep or name not in axes:
            raise SystemExit(f"--decodings {item!r}: expected q_sigma=V,V,..., threshold=V,V,..., jaw=V,V,..., "
                             "angle=V,V,... or tta=G,G,...")
        if name == "tta":
            for v in values.split(","):
                try:
                    check_group(v)
                except ValueError:
                    raise SystemExit(f"--decodings {item!r}: tta groups are {', '.join(GROUPS)}, "
                                     "or G@S/S/... (group G at zooms 1, S, S, ...)") from None
            axes[name] = values.split(",")
            continue
        try:
            axes[name] = [float(v) for v in values.split(",")]
        except ValueError:
            raise SystemExit(f"--decodings {item!r}: the values must be numbers")
    return [{"q_sigma": q, "threshold": t, "jaw": j, "angle": a, "tta": g} for g in axes["tta"]
            for q in axes["q_sigma"] for t in axes["threshold"] for j in axes["jaw"] for a in axes["angle"]]


@functools.partial(jax.jit, static_argnames=("q_sigma", "width_scale"))
def _score_decoding(maps: dict[str, jax.Array], grasps: jax.Array, valid: jax.Array, threshold: jax.Array,
                    jaw: jax.Array, angle: jax.Array, *, q_sigma: float, width_scale: float) -> jax.Array:
    """Top-1 correct per image under one decoding. Only the smoothing and the width scale are
    compiled in: one program per smoothing and fold size serves every threshold, jaw, peak
    ranking and symmetry group of the grid, not one program per cell."""
    rects, valid_pred = decode_batch(maps, max_grasps=1, width_scale=width_scale, q_sigma=q_sigma,
                                     threshold=threshold, jaw_ratio=jaw, angle_power=angle)[:2]
    return grasp_correct(rects, valid_pred, grasps, valid)


def score_decodings(workdir: Path, decodings: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Top-1 of one fold's final model on its validation fold under each decoding: the network
    runs once per test-time symmetry group, every decoding of a group reads the same maps (the
    exact metric, as evaluate.py)."""
    import numpy as np

    from hrg_jax.config import load_config
    from hrg_jax.loading import load_model
    from hrg_jax.pipeline import make_split_loader
    from hrg_jax.eval_pass import eval_batches
    from hrg_jax.losses import MAPS
    from hrg_jax.placement import Placement
    from hrg_jax.tta import symmetric_forward

    spec, module, variables, _ = load_model(workdir)
    cfg = load_config(workdir)
    width_scale = float(spec.get("width_scale", cfg.width_scale))
    rows = []
    for group in dict.fromkeys(d["tta"] for d in decodings):
        loader = make_split_loader(cfg, workdir, "val", cfg.batch_size)
        forward = jax.jit(lambda v, x, g=group: symmetric_forward(lambda y: module.apply(v, y, train=False), x, g))
        maps, grasps, valid = [], [], []
        for _, count, dev in eval_batches(loader, Placement.create(1), cfg.batch_size):
            out = forward(variables, dev["image"])
            maps.append({k: np.asarray(out[k])[:count] for k in MAPS})
            grasps.append(np.asarray(dev["grasps"])[:count])
            valid.append(np.asarray(dev["grasps_valid"])[:count])
        maps = {k: np.concatenate([m[k] for m in maps]) for k in MAPS}
        grasps, valid = np.concatenate(grasps), np.concatenate(valid)
        for d in (d for d in decodings if d["tta"] == group):
            correct = np.asarray(_score_decoding(maps, grasps, valid, np.float32(d["threshold"]),
                                                 np.float32(d["jaw"]), np.float32(d["angle"]),
                                                 q_sigma=d["q_sigma"], width_scale=width_scale))
            rows.append({**d, "fold": cfg.fold, "correct": int(correct.sum()), "n_images": len(correct)})
    return rows


def write_decodings(rows: list[dict[str, Any]], command: str, out: Path, tta: str = "none",
                    jaw: float = JAW_RATIO, angle: float = ANGLE_POWER) -> None:
    """decode.md / decode.json: top-1 of each decoding, per fold and as mean ± std over folds."""
    by: dict[tuple[str, float, float, float, float], list[dict[str, Any]]] = {}
    for r in rows:
        key = (r.get("tta", "none"), r["q_sigma"], r["threshold"], r.get("jaw", JAW_RATIO), r.get("angle", ANGLE_POWER))
        by.setdefault(key, []).append(r)
    folds = sorted({r["fold"] for r in rows})
    lines = ["| test-time symmetry | Q, angle smoothing (sigma, input px) | threshold | jaw / opening | angle power | "
             + " | ".join(f"fold {k}" for k in folds) + " | crops | mean ± std |",
             "|---|---:|---:|---:|---:|" + "---:|" * (len(folds) + 2)]
    for (g, q, t, j, ap), rs in sorted(by.items(), key=lambda kv: (kv[0][0] != "none", kv[0])):
        rs = sorted(rs, key=lambda r: r["fold"])
        accs = [r["correct"] / r["n_images"] for r in rs]
        std = statistics.stdev(accs) if len(accs) > 1 else 0.0
        lines.append(f"| {g} | {q:g} | {t:g} | {j:g} | {ap:g} | " + " | ".join(f"{100 * a:.1f}%" for a in accs)
                     + f" | {sum(r['correct'] for r in rs)} / {sum(r['n_images'] for r in rs)}"
                     + f" | {100 * statistics.fmean(accs):.1f} ± {100 * std:.1f}% |")
    (out / "decode.json").write_text(json.dumps({"command": command, "rows": rows}, indent=2) + "\n")
    (out / "decode.md").write_text(f"# Decoding on the cv folds\n\n`{command}`\n\n" + "\n".join(lines)
                                   + "\n\nTop-1 of each fold's final model on its validation fold, the network "
                                   "run once per test-time symmetry group (hrg_jax.tta: none, the image alone; "
                                   "mirror, rot4, d4: the maps averaged over mirrored and turned copies; d4_zoom and G@S/S/...: "
                                   "also magnified copies) and its "
                                   f"maps decoded each way (the recipe's: {tta}, sigma {Q_SIGMA:g}, threshold "
                                   f"{THRESHOLD:g}, jaw {jaw:g} of the opening, angle power {angle:g}).\n")


def build_parser() -> argparse.ArgumentParser:
    """hrg_jax.cv's own flags; the rest are train.py's."""
    ap = argparse.ArgumentParser(allow_abbrev=False, description="A training recipe on the cv folds of the Cornell crops "
                                             "(other flags: train.py's).")
    ap.add_argument("--out", required=True, type=Path, help="folder of the folds and their table")
    ap.add_argument("--folds", nargs="+", type=int, default=list(range(N_FOLDS)), help="which folds (default all)")
    ap.add_argument("--real", action="append", default=[], metavar="NAME=DIR",
                    help="also score each fold's model on a real folder with evaluate.py's defaults, "
                         "e.g. --real cornell=../shared/data/cornell_samples (full frames)")
    ap.add_argument("--decodings", nargs="+", default=None, metavar="NAME=V,V",
                    help="after the folds, score each fold's maps under every combination of decodings, e.g. "
                         "q_sigma=0,1,2,3 threshold=0,0.2 jaw=0.5,0.7 angle=0,0.5 tta=none,d4: DIR/decode.md")
    ap.add_argument("--quiet", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI entry point."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    use_compile_cache()  # a second call loads its programs instead of compiling them
    argv = sys.argv[1:] if argv is None else argv
    args, rest = build_parser().parse_known_args(argv)
    for flag in ("--split", "--fold", "--workdir"):
        if any(a == flag or a.startswith(flag + "=") for a in rest):
            raise SystemExit(f"[cv] {flag} is set per fold by hrg_jax.cv; leave it out")
    real = {}
    for item in args.real:
        name, sep, folder = item.partition("=")
        if not sep or name not in registry.real_names():
            raise SystemExit(f"--real {item!r}: expected NAME=DIR with NAME one of {', '.join(registry.real_names())}")
        real[name] = folder
    recipe = parse_train_args(rest)
    grid = parse_decodings(args.decodings, recipe.tta, recipe.jaw_ratio, recipe.angle_power) if args.decodings else None
    configs = fold_configs(recipe, args.out, args.folds)
    record = recipe_record(recipe)
    check_recipe(args.out, record)
    rows = []
    for cfg in configs:
        if not args.quiet:
            print(f"[cv] fold {cfg.fold} in {cfg.workdir}", flush=True)
        rows.append(run_fold(cfg, real, args.quiet))
    command = "python -m hrg_jax.cv " + " ".join(shlex.quote(a) for a in argv)
    summary = summarise(rows, record, command, args.out)
    print((args.out / "cv.md").read_text(), flush=True)
    if grid:
        write_decodings([r for cfg in configs for r in score_decodings(Path(cfg.workdir), grid)], command, args.out,
                        recipe.tta, recipe.jaw_ratio, recipe.angle_power)
        print((args.out / "decode.md").read_text(), flush=True)
    return summary


if __name__ == "__main__":
    main()
