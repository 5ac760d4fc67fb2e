"""Evaluate a training workdir or an exported/converted model with the exact batched metric.

Accuracy (top-1 and top-n, docs/FACTS.md §2) on a chosen split, ms per image after compile,
`results.json` and a one-line summary; Cornell 5-fold averages from fold workdirs; optional
figures of predictions and maps as in the paper's figures.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hrg_jax import models
from hrg_jax.config import TrainConfig
from hrg_jax.data import KINDS, has_splits, resolve_split
from hrg_jax.data.preprocess import frame_record, matched_crop_size, protocol_crop_size
from hrg_jax.eval_pass import eval_batches
from hrg_jax.failures import failure_rows
from hrg_jax.grasp import Decoding, decode_batch, spec_decoding
from hrg_jax.loading import load_model
from hrg_jax.losses import MAPS
from hrg_jax.metrics import grasp_correct
from hrg_jax.pipeline import make_split_loader, write_bad_log
from hrg_jax.placement import Placement
from hrg_jax.runtime import PRECISION_CHOICES, choose_precision, configure_xla, enable_onednn_for, resolve_precision, \
    use_compile_cache
from hrg_jax.tta import GROUPS as TTA_GROUPS, symmetric_forward


def make_predict(module: Any, top_n: int, decoding: Decoding = Decoding(), tta: str = "none") -> Any:
    """Jitted `(variables, images) -> (outputs, decoded)` in evaluation mode, the maps averaged
    over the test-time symmetry group ``tta`` (hrg_jax.tta) and read as ``decoding`` says."""

    def predict(variables: Any, images: jax.Array) -> tuple[dict[str, jax.Array], Any]:
        out = symmetric_forward(lambda x: module.apply(variables, x, train=False), images, tta)
        return out, decode_batch(out, max_grasps=top_n, **decoding._asdict())

    return jax.jit(predict)


def ms_per_image(predict: Any, variables: Any, shape: tuple[int, ...], repeats: int = 10) -> float:
    """Median latency of network + decoding for one image, after compile (ms)."""
    x = jnp.zeros((1,) + tuple(shape), jnp.float32)
    jax.block_until_ready(predict(variables, x))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(predict(variables, x))
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def evaluate(module: Any, variables: Any, loader: Any, *, top_n: int, batch_size: int,
             keep_examples: int = 0, decoding: Decoding = Decoding(), failures: bool = False,
             keep_misses: int = 0, tta: str = "none") -> dict[str, Any]:
    """Accuracy over a loader; optionally keeps the first examples for figures (and the first
    ``keep_misses`` wrong ones, for a montage), and with ``failures`` one row per image of why
    its top-1 grasp failed (hrg_jax.failures)."""
    predict = make_predict(module, top_n, decoding, tta)
    placement = Placement.create(1)
    correct = jax.jit(lambda r, v, g, gv: (grasp_correct(r[:, :1], v[:, :1], g, gv), grasp_correct(r, v, g, gv)))
    top1, topn, n, empty = 0, 0, 0, 0
    examples: list[dict[str, np.ndarray]] = []
    misses: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    for batch, count, dev in eval_batches(loader, placement, batch_size):
        out, dec = predict(variables, dev["image"])
        c1, cn = correct(dec.rects, dec.valid, dev["grasps"], dev["grasps_valid"])
        c1, cn = np.asarray(c1)[:count], np.asarray(cn)[:count]
        top1 += int(c1.sum())
        topn += int(cn.sum())
        empty += int((~np.asarray(dec.valid[:count, 0])).sum())  # no grasp above the threshold
        n += count
        def example(i: int) -> dict[str, Any]:
            return {"image": np.asarray(batch["image"][i]), "grasps": np.asarray(batch["grasps"][i]),
                    "grasps_valid": np.asarray(batch["grasps_valid"][i]), "index": n - count + i,
                    "pred": np.asarray(dec.rects[i]), "pred_valid": np.asarray(dec.valid[i]),
                    "correct": bool(c1[i]), **{k: np.asarray(out[k][i]) for k in MAPS}}

        for i in range(min(count, keep_examples - len(examples))):
            examples.append(example(i))
        for i in np.flatnonzero(~c1)[:max(0, keep_misses - len(misses))]:
            misses.append(example(int(i)))
        if failures:
            rows += failure_rows(np.asarray(dec.rects[:count, 0]), np.asarray(dec.valid[:count, 0]),
                                 np.asarray(batch["grasps"][:count]), np.asarray(batch["grasps_valid"][:count]),
                                 c1, np.asarray(out["pos"][:count]).max(axis=(1, 2)), first=n - count)
    return {"accuracy": top1 / n, "accuracy_topn": topn / n, "n_images": n, "no_grasp_rate": empty / n,
            "examples": examples, "failures": rows, "misses": misses}


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Evaluate one model directory (or average fold workdirs) and write results.json."""
    if args.folds:
        return run_folds(args)
    spec, module, variables, cfg = load_model(args.path, args.checkpoint)
    cfg = _eval_config(cfg, spec, args)
    precision, precision_reason = resolve_precision(args.precision)
    module, variables = models.inference_model(spec, module, variables, precision, cfg.image_size)
    loader = make_split_loader(cfg, Path(args.path), args.split, args.batch_size)
    decoding = spec_decoding(spec)  # the model's own width normalisation, jaw and peak ranking
    if args.jaw_ratio is not None:
        decoding = decoding._replace(jaw_ratio=args.jaw_ratio)
    if args.angle_power is not None:
        decoding = decoding._replace(angle_power=args.angle_power)
    tta = args.tta or spec.get("tta", "none")  # the model's own test-time symmetry unless overridden
    res = evaluate(module, variables, loader, top_n=args.top_n, batch_size=args.batch_size, keep_examples=args.figures,
                   decoding=decoding, failures=args.failures or bool(args.montage), keep_misses=args.montage,
                   tta=tta)
    channels = int(spec["input_channels"])
    ms = ms_per_image(make_predict(module, args.top_n, decoding, tta), variables,
                      (cfg.image_size, cfg.image_size, channels))
    out_dir = Path(args.out or _default_out(args.path))
    out_dir.mkdir(parents=True, exist_ok=True)
    bad = write_bad_log(out_dir, loader)
    n_bad = len(bad)
    results = {
        "accuracy": res["accuracy"], "accuracy_topn": res["accuracy_topn"], "top_n": args.top_n,
        "n_images": res["n_images"], "no_grasp_rate": res["no_grasp_rate"], "ms_per_image": ms, "device": str(jax.devices()[0].device_kind),
        "model": spec["model"], "input": spec.get("input", cfg.input), "checkpoint": args.checkpoint,
        "precision": precision, "precision_reason": precision_reason, "tta": tta, "jaw_ratio": decoding.jaw_ratio,
        "angle_power": decoding.angle_power,
        "checkpoint_step": spec.get("step"), "dataset": cfg.dataset, "data_dir": cfg.data_dir,
        "split": args.split, "image_size": cfg.image_size, "crop": cfg.crop,
        "crop_size": protocol_crop_size(cfg.dataset, cfg.image_size, cfg.crop_size or None),
        "label_crop_leak": cfg.crop == "label_center", "level_depth": cfg.level_depth, "n_bad": n_bad,
    }
    if n_bad:
        results["bad_samples"] = bad
    if has_splits(cfg.dataset):
        results.update(cornell_split=resolve_split(cfg.dataset, cfg.split), fold=cfg.fold)
    if args.failures:
        results["failures"] = _write_failures(res["failures"], loader, out_dir / "failures.csv")
    (out_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    if args.figures:
        from hrg_jax.figures import save_figures

        save_figures(res["examples"], out_dir / "figures", input_mode=cfg.input)
    if args.montage and res["misses"]:
        from hrg_jax.figures import save_montage

        ids, names = loader.dataset.indices, getattr(loader.dataset.source, "names", None)
        category = {r["image"]: r["category"] for r in res["failures"]}
        titles = [f"{names[int(ids[m['index']])] if names else m['index']}: {category[m['index']]}"
                  for m in res["misses"]]
        path = save_montage(res["misses"], titles, out_dir / "misses.png", input_mode=cfg.input)
        print(f"[evaluate] {len(res['misses'])} wrong images (labels green, top-1 red) -> {path}", flush=True)
    leak = " [LEAKS LABEL POSITIONS: label-centred crop]" if results["label_crop_leak"] else ""
    leak += f" [{n_bad} bad samples/lines skipped]" if n_bad else ""
    print(f"[evaluate] {spec['model']} on {cfg.dataset}/{args.split}: accuracy {res['accuracy']:.4f} "
          f"(top-{args.top_n} {res['accuracy_topn']:.4f}), {res['n_images']} images, "
          f"{ms:.2f} ms/image{leak} -> {out_dir / 'results.json'}", flush=True)
    return results


def _default_out(path: str) -> Path:
    """Where results go without --out: the model's own folder, or runs/zoo/NAME for a model of
    hrg_jax.zoo (the package's folder is not written to)."""
    from hrg_jax import shipped

    return Path("runs") / "zoo" / path if not Path(path).exists() and path in shipped.names() else Path(path)


def score_once(path: str | Path, *flags: str, out: str | Path | None = None) -> dict[str, Any]:
    """The results.json of ``evaluate.py PATH FLAGS [--out OUT]``, evaluated only where it is not
    written yet (OUT defaults to PATH), so that grids and folds resume without scoring again. A
    results.json of another precision than FLAGS give on this CPU is scored again (the last bits
    of a bfloat16 pass can move a crop or two)."""
    done = Path(out or path) / "results.json"
    args = build_parser().parse_args([str(path), *flags] + (["--out", str(out)] if out else []))
    if not done.is_file() or json.loads(done.read_text()).get("precision") != choose_precision(args.precision)[0]:
        run(args)
    return json.loads(done.read_text())


def _write_failures(rows: list[dict[str, Any]], loader: Any, path: Path) -> dict[str, int]:
    """failures.csv (one row per image: its sample id, category, IoU, angle, opening ratio)."""
    import csv

    from hrg_jax.failures import counts

    ids, names = loader.dataset.indices, getattr(loader.dataset.source, "names", None)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["image", "sample", "category", "best_iou", "angle_deg", "opening_ratio", "q_max"])
        w.writeheader()
        for r in rows:
            index = int(ids[r["image"]])
            w.writerow({**r, "sample": names[index] if names else index})
    summary = counts(rows)
    print("[evaluate] top-1 failure modes: " + ", ".join(f"{k} {v}" for k, v in summary.items()) + f" -> {path}",
          flush=True)
    return summary


def run_folds(args: argparse.Namespace) -> dict[str, Any]:
    """Cornell-style cross-validation: each fold workdir on its own validation fold; mean and std."""
    per_fold = []
    for folder in args.folds:
        sub = argparse.Namespace(**{**vars(args), "path": folder, "folds": None, "out": None, "figures": 0,
                                    "montage": 0})
        per_fold.append(run(sub))
    accs = [r["accuracy"] for r in per_fold]
    summary = {
        "n_folds": len(per_fold), "accuracy_mean": statistics.fmean(accs),
        "accuracy_std": statistics.stdev(accs) if len(accs) > 1 else 0.0,
        "accuracy_topn_mean": statistics.fmean(r["accuracy_topn"] for r in per_fold),
        "cornell_split": per_fold[0].get("cornell_split"), "folds": per_fold,
    }
    out_dir = Path(args.out or ".")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"[evaluate] {len(per_fold)} folds ({summary['cornell_split']}-wise): accuracy "
          f"{summary['accuracy_mean']:.4f} ± {summary['accuracy_std']:.4f} -> {out_dir / 'results.json'}")
    return summary


def _eval_config(cfg: TrainConfig | None, spec: dict[str, Any], args: argparse.Namespace) -> TrainConfig:
    """The data side of evaluation: the workdir's config, overridden by flags."""
    pre = spec.get("preprocess") or {}
    base = cfg or TrainConfig(model=spec["model"], input=spec.get("input", "d"),
                              image_size=int(pre.get("image_size", spec.get("image_size", 224))),
                              level_depth=bool(pre.get("level_depth", False)))
    changes = {k: getattr(args, k) for k in ("dataset", "data_dir", "image_size", "fold", "depth", "crop",
                                             "crop_size", "level_depth") if getattr(args, k, None) is not None}
    if args.skip_bad:
        changes["skip_bad"] = True
    dataset = changes.get("dataset", base.dataset)
    if dataset != pre.get("dataset", base.dataset) and "crop_size" not in changes:
        # A model trained on other data (built-in): feed it real images at its own pixel scale.
        size = changes.get("image_size", base.image_size)
        matched = matched_crop_size(dataset, size, pre.get("m_per_px"), frame_record(pre))
        if matched:
            print(f"[evaluate] {dataset}: a centred {matched} px window resized to {size} px matches the model's "
                  f"training scale{_scale_note(pre)}; --crop-size overrides", flush=True)
            changes["crop_size"] = matched
    if args.cornell_split is not None:
        changes["split"] = args.cornell_split
    elif dataset != base.dataset:
        changes["split"] = "auto"  # the training data's split names need not exist on the new data
    if cfg is None and "dataset" not in changes:
        changes["dataset"] = "synthetic"
    return dataclasses.replace(base, **changes).validate()


def _scale_note(pre: dict[str, Any]) -> str:
    if pre.get("m_per_px"):
        return f" ({1000 * pre['m_per_px']:.2f} mm/px)"
    return " (the crops' window of a frame)" if frame_record(pre) else ""


def build_parser() -> argparse.ArgumentParser:
    """evaluate.py's flags."""
    ap = argparse.ArgumentParser(description="Evaluate a grasp model with the exact rectangle metric.")
    ap.add_argument("path", nargs="?", help="training workdir, exported/converted model directory, or the name of a "
                                            "model of hrg_jax.zoo (python -m hrg_jax.zoo lists them)")
    ap.add_argument("--checkpoint", choices=("final", "latest", "best"), default="final")
    ap.add_argument("--split", choices=("val", "train", "all"), default="val")
    ap.add_argument("--dataset", choices=KINDS, default=None)
    ap.add_argument("--data-dir", default=None)
    ap.add_argument("--image-size", type=int, default=None)
    ap.add_argument("--fold", type=int, default=None)
    ap.add_argument("--cornell-split", choices=("image", "object", "fixed", "cv"), default=None,
                    help="Cornell: image | object folds; Cornell crops: fixed (90/10) | image (5 folds) | cv "
                         "(5 folds of the fixed split's training blocks)")
    ap.add_argument("--depth", choices=("perfect", "stereo"), default=None)
    ap.add_argument("--crop", choices=("center", "label_center"), default=None,
                    help="center (default) or label_center, the public code's crop on the labels' mean "
                         "(leaks the label position; flagged in results.json)")
    ap.add_argument("--crop-size", type=int, default=None,
                    help="input window in source pixels, resized to --image-size (default: the dataset's "
                         "protocol: Cornell image-size px at native resolution, Jacquard the whole image)")
    ap.add_argument("--level-depth", dest="level_depth", action=argparse.BooleanOptionalAction, default=None,
                    help="remove the table's plane from the depth (default: as the model was trained, model.json)")
    ap.add_argument("--skip-bad", action="store_true",
                    help="skip bad samples and lines (count in results.json, list in bad_samples.json); "
                         "without it a bad file stops the evaluation at start")
    ap.add_argument("--precision", choices=PRECISION_CHOICES, default="auto",
                    help="network compute dtype; auto: bfloat16 where the CPU has AMX or AVX512-BF16, else "
                         "float32 (docs/PERFORMANCE.md)")
    ap.add_argument("--tta", choices=tuple(TTA_GROUPS), default=None,
                    help="test-time symmetry: the maps averaged over turned and mirrored copies of each image "
                         "(none, mirror, rot4, d4: all 8; d4_zoom: d4 at zooms 0.9, 1, 1.1, 24 copies; default: "
                         "the model's own, model.json)")
    ap.add_argument("--angle-power", type=float, default=None,
                    help="rank the peaks by Q x rho^P, rho the smoothed angle vector's length (hrg_jax.grasp."
                         "ANGLE_POWER; default: the model's own, model.json, else 0: Q alone, the field's)")
    ap.add_argument("--jaw-ratio", type=float, default=None,
                    help="a decoded rectangle's jaw as a share of its opening (default: the model's own, "
                         "model.json, else the field's 0.5)")
    ap.add_argument("--top-n", type=int, default=5)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--figures", type=int, default=0, help="write PNGs of N examples")
    ap.add_argument("--montage", type=int, default=0, metavar="N",
                    help="draw the first N wrong images (labels green, top-1 red, failure mode) in OUT/misses.png")
    ap.add_argument("--folds", nargs="+", default=None, help="fold workdirs: report their mean and std")
    ap.add_argument("--failures", action="store_true",
                    help="classify each wrong top-1 grasp (no grasp, off the labels, wrong angle, too narrow or wide, "
                         "misplaced): failures.csv and counts in results.json")
    ap.add_argument("--out", default=None, help="folder for results.json (default: the model directory)")
    return ap


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI entry point."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    use_compile_cache()  # a second call loads its programs instead of compiling them
    args = build_parser().parse_args(argv)
    if not args.path and not args.folds:
        build_parser().error("give a model directory or --folds")
    enable_onednn_for(args.precision)  # before the first jax computation (run() logs the choice)
    return run(args)
