"""Ablation grids: arms x input modes x seeds (x cv folds), each a normal resumable training run
(paper §III-E).

    python -m hrg_jax.ablate --preset cpu --out runs/ablate_cpu
    python -m hrg_jax.ablate --preset paper10 --dataset jacquard --data-dir data/jacquard --out runs/p10
    python -m hrg_jax.ablate --models fcn unet hrgnet_tiny --seeds 0 1 2 --epochs 5 --out runs/mine
    python -m hrg_jax.ablate --preset realism --real cornell=DIR --real jacquard=DIR --out runs/realism
    python -m hrg_jax.ablate --preset cornell_rgb_ablation --data-dir DIR --out runs/ablate_paper
    python -m hrg_jax.ablate --preset cornell_rgb_ablation --data-dir DIR --arms FCN U-Net --seeds 3 --folds fixed --out runs/x
    python -m hrg_jax.ablate --preset cornell_rgb_curve --data-dir DIR --out runs/curve_real

Every arm trains with the same data, seeds, budget and evaluation; each run lives in its own
workdir under OUT/runs (so an interrupted grid resumes where it stopped and finished runs are
skipped), is evaluated on the same unaugmented held-out split (or its cv fold) with the exact
metric, and the grid writes results.csv, results.md (mean ± std over runs, parameters and
multiply-adds, and the paper's claims as paired differences with bootstrap intervals) and two plots.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hrg_jax import models
from hrg_jax.ablate_report import collapsed, write_curve, write_outputs
from hrg_jax.config import FREE_FIELDS, PRESETS as TRAIN_PRESETS, SIM2REAL_DATA, TrainConfig, config_difference
from hrg_jax.evaluate import score_once
from hrg_jax.runtime import bits_difference, bits_record, configure_xla, use_compile_cache
from hrg_jax.train import train


@dataclass(frozen=True)
class Arm:
    """One architecture of the comparison: a label, a registered model and its overrides."""

    label: str
    model: str
    overrides: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)  # TrainConfig fields of this arm (data arms)


@dataclass
class GridSpec:
    """The whole grid: arms x inputs x seeds, and the shared training budget."""

    arms: list[Arm]
    inputs: list[str]
    seeds: list[int]
    base: dict[str, Any]  # TrainConfig fields shared by every run
    # The Cornell crops' cv folds every (arm, seed) trains once on (--split cv --fold K: the
    # other four folds train, fold K scores); empty: the base config's split (the fixed
    # held-out blocks of the crops). A paired unit of the comparison is one (seed, fold).
    folds: list[int] = field(default_factory=list)
    # Real datasets every run is also evaluated on: name -> (dataset, folder), e.g. the
    # real Cornell and Jacquard samples (``--real cornell=DIR``); split "all", defaults only.
    real: dict[str, tuple[str, str]] = field(default_factory=dict)
    # TrainConfig fields of one run trained first, in OUT/pretrain, that arms start from by
    # naming PRETRAINED as their init_from (learning curves); scored on the grid's validation
    # split as the "0 real images" point.
    pretrain: dict[str, Any] | None = None
    # OUT folders of other grids whose finished runs count as this grid's when their configs
    # are the same (workdir aside): e.g. the curve's "scratch, all real" is the ablation's HRG-Net.
    reuse: list[str] = field(default_factory=list)


PRETRAINED = "@pretrain"  # an arm's init_from: the grid's pretraining run


# Small widths so that every arm of the CPU grid trains in a few minutes on 2 cores.
# Measured train steps at 96 px, batch 16, here: fcn 84, unet 90, hrgnet_tiny 201 images/s.
_CPU_ARMS = [
    Arm("FCN", "fcn", {"channels": [8, 16, 32], "num_blocks": 3}),
    Arm("FCN+residual", "fcn_res", {"channels": [8, 16, 32], "num_blocks": 3}),
    Arm("U-Net", "unet", {"features": [8, 16, 32, 64]}),
    Arm("HRG-Net", "hrgnet_tiny", {"layer_fusion": True}),
    Arm("HRG-Net (no fusion)", "hrgnet_tiny", {"layer_fusion": False}),
]
_PAPER_ARMS = [
    Arm("FCN", "fcn"), Arm("FCN+residual", "fcn_res"), Arm("U-Net", "unet"),
    Arm("HRG-Net", "hrgnet_w48", {"layer_fusion": True}),
    Arm("HRG-Net (no fusion)", "hrgnet_w48", {"layer_fusion": False}),
]

# Which realism of the built-in data matters on real images (docs/DATA.md): the quick preset's
# data, and each arm takes one of its choices back to the plainer one. Same model, budget, seeds.
_OLD_CAMERAS = {"synthetic_scale_min_mm": 0.0, "synthetic_scale_max_mm": 0.0, "synthetic_tilt_max": 60.0,
                "synthetic_fovy_min": 45.0, "synthetic_height_min": 0.2, "synthetic_height_max": 0.55}
_REALISM_ARMS = [
    Arm("everything", "hrgnet_tiny"),
    Arm("raw depth (table not levelled)", "hrgnet_tiny", config={"level_depth": False}),
    Arm("wide lenses near, tilt 0-60", "hrgnet_tiny", config=_OLD_CAMERAS),
    Arm("labels 0.8 cm past the contacts", "hrgnet_tiny", config={"synthetic_label_margin": 0.008}),
    Arm("objects from 2.4 cm", "hrgnet_tiny", config={"synthetic_min_size_mm": 0.0}),
    Arm("no camera tilt", "hrgnet_tiny", config={"synthetic_tilt_max": 0.0}),
    Arm("no sensor noise", "hrgnet_tiny", config={"synthetic_depth": "perfect"}),
    Arm("primitives only", "hrgnet_tiny", config={"synthetic_kinds": "primitives"}),
    # one choice added instead: the sim2real preset's Cornell-like objects (docs/DATA.md)
    Arm("1-2 objects under 6 cm", "hrgnet_tiny", config={"synthetic_objects": 2, "synthetic_max_height_mm": 60.0}),
]

# The paper's arms on real RGB (the Cornell crops), sized for 2 CPU cores: at their default
# widths FCN, GR-ConvNet and U-Net (31 M parameters) take 15-25x HRG-Net W18-small's train step
# (the step times per arm: docs/RESULTS.md, the ablation on real RGB).
_REAL_ARMS = [
    Arm("FCN", "fcn", {"channels": [8, 16, 32]}),
    Arm("FCN+residual", "fcn_res", {"channels": [8, 16, 32]}),
    Arm("U-Net", "unet", {"features": [8, 16, 32, 64]}),
    Arm("GR-ConvNet", "grconvnet", {"channel_size": 8}),
    Arm("GG-CNN", "ggcnn"),
    Arm("HRG-Net", "hrgnet_w18_small", {"layer_fusion": True}),
    Arm("HRG-Net (no fusion)", "hrgnet_w18_small", {"layer_fusion": False}),
]

# The real-RGB recipe of train.py's cornell_rgb preset (affine augmentation, width_scale 75 at
# 112 px, AdamW 2e-3 with a cosine decay), cut to 6 epochs (324 steps of 16 crops) per run.
_CORNELL_RGB = dict(
    dataset="cornell_crops", image_size=112, width_scale=75.0, batch_size=16, epochs=6, lr=2e-3,
    lr_schedule="cosine", weight_decay=1e-4, augment="affine", eval_every=6)
# The paper's protocol (§III-E: every network after 10 epochs) on the crops' 5 cv folds: the
# recipe above for 10 epochs. Each arm's heads start as the choice of two (PyTorch's random start
# or zero) that trained it better on the fixed split's held-out blocks, which no cv fold holds
# (docs/RESULTS.md: zero for every arm with BatchNorm, where random heads left the narrow U-Net
# and FCN with flat or wrong maps at some seeds; random for GG-CNN, whose angle maps stayed at
# zero from a zero start). GG-CNN, the one arm without BatchNorm, also warms its learning rate up
# over the first 10% of its steps: from PyTorch's random heads it once flattened its maps in the
# first epoch and never left them (seed 1, fold 3); chosen the same way, on the fixed split at
# seeds 0-2 (docs/RESULTS.md).
_CORNELL_RGB_PAPER = dict(_CORNELL_RGB, epochs=10, eval_every=10)
_PAPER_ARM_CONFIG = {"FCN": {"head_init": "zero"}, "FCN+residual": {"head_init": "zero"},
                     "U-Net": {"head_init": "zero"}, "GR-ConvNet": {"head_init": "zero"},
                     "GG-CNN": {"head_init": "torch", "lr_warmup": 0.1}, "HRG-Net": {"head_init": "zero"},
                     "HRG-Net (no fusion)": {"head_init": "zero"}}
_REAL_ARMS_PAPER = [dataclasses.replace(a, config={**a.config, **_PAPER_ARM_CONFIG[a.label]}) for a in _REAL_ARMS]

# What the built-in data buys on real images: W18-small on 25, 100, 250 and all real training
# crops, from scratch and from one run on built-in RGB scenes, each with the budget above.
_CURVE_SIZES = (25, 100, 250, 0)
_CURVE_ARMS = [Arm(f"{'pretrained' if pre else 'scratch'}, {n or 'all'} real", "hrgnet_w18_small",
                   config={"train_images": n, **({"init_from": PRETRAINED} if pre else {})})
               for pre in (False, True) for n in _CURVE_SIZES]
# Built-in RGB scenes framed like the crops (train.py's builtin_rgb preset): 2000 scenes, the
# crops' recipe, 6 epochs (618 steps). Labels 2.5 cm wider on each side than the fingers'
# contacts, as wide as Cornell's hand-drawn ones (median 7.5 cm against Cornell's 8.2 cm; the
# default 0.8 cm gives 4.0 cm, and the pretrained model scored 7.0% instead of 24.2% on the
# crops: docs/RESULTS.md).
_BUILTIN_RGB = dict(TRAIN_PRESETS["builtin_rgb"])

PRESETS: dict[str, GridSpec] = {
    # The quick preset's data and optimiser (hrg_jax/config.py), a shorter budget, 3 seeds.
    "cpu": GridSpec(_CPU_ARMS, ["d"], [0, 1, 2], dict(
        image_size=96, batch_size=16, epochs=8, lr=2e-3, weight_decay=1e-4, lr_schedule="cosine",
        synthetic_num=1200, synthetic_size=96, synthetic_rgb="raycast", synthetic_height_min=0.2,
        synthetic_height_max=0.55, eval_every=1)),
    # Domain randomisation: the quick preset's data and optimiser, 1200 scenes, 20 epochs, 2 seeds;
    # give the real samples with --real cornell=DIR --real jacquard=DIR.
    "realism": GridSpec(_REALISM_ARMS, ["d"], [0, 1], dict(
        image_size=96, batch_size=16, epochs=20, lr=2e-3, weight_decay=1e-4, lr_schedule="cosine",
        synthetic_num=1200, synthetic_size=96, synthetic_rgb="raycast", **SIM2REAL_DATA, level_depth=True,
        eval_every=10)),
    # The paper's ablation on real images: 7 arms, each on the 5 cv folds of the Cornell crops
    # (give --data-dir; the fixed held-out blocks stay unseen) at 2 seeds, paired by (seed, fold):
    # 10 units; --seeds changes them (the finished runs are kept).
    "cornell_rgb_ablation": GridSpec(_REAL_ARMS_PAPER, ["rgb"], [0, 1], dict(_CORNELL_RGB_PAPER), folds=[0, 1, 2, 3, 4]),
    # The first grid (2026-12-17): 6 epochs, PyTorch's random heads, 3 seeds on the fixed split.
    "cornell_rgb_ablation_6ep": GridSpec(_REAL_ARMS, ["rgb"], [0, 1, 2], dict(_CORNELL_RGB)),
    # The learning curve: 8 arms x 2 seeds and the pretraining run, with --reuse of the
    # ablation (its HRG-Net runs are the 'scratch, all real' arm).
    "cornell_rgb_curve": GridSpec(_CURVE_ARMS, ["rgb"], [0, 1], dict(_CORNELL_RGB), pretrain=_BUILTIN_RGB),
    # The paper's comparison: 10 epochs at 224 (§III-E, Fig. 4d), for a machine with a GPU.
    "paper10": GridSpec(_PAPER_ARMS, ["rgbd"], [0, 1, 2], dict(image_size=224, batch_size=32, epochs=10)),
}


def run_configs(spec: GridSpec, out: Path) -> list[tuple[Arm, TrainConfig]]:
    """One TrainConfig per (arm, input, seed, fold), all sharing data and budget; seed- and
    fold-major, so that a grid stopped part-way has every arm for its first (seed, fold) units:
    complete pairs for the paired comparison."""
    runs = []
    for seed, fold in [(s, k) for s in spec.seeds for k in (spec.folds or [None])]:
        for arm in spec.arms:
            for mode in spec.inputs:
                name = f"{_slug(arm.label)}__{mode}__seed{seed}" + ("" if fold is None else f"__fold{fold}")
                overrides = {k: v for k, v in arm.overrides.items() if k != "layer_fusion"}
                fields = {**spec.base, **arm.config}
                if fold is not None:
                    fields.update(split="cv", fold=fold)
                if fields.get("init_from") == PRETRAINED:
                    fields["init_from"] = str(out / "pretrain")
                if fields.get("dataset", "synthetic") == "synthetic" and not fields.get("data_dir"):
                    fields["data_dir"] = str(out / "data")  # one generated set for every run
                cfg = TrainConfig(**{**fields, "model": arm.model, "input": mode, "seed": seed,
                                     "layer_fusion": arm.overrides.get("layer_fusion", True),
                                     "model_overrides": overrides, "workdir": str(out / "runs" / name)})
                runs.append((arm, cfg.validate()))
    return runs


def _slug(label: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in label.lower()).strip("_")


def run_grid(spec: GridSpec, out: Path, quiet: bool = False) -> list[dict[str, Any]]:
    """Train and evaluate every run not finished yet; returns one result row per run."""
    check_routing(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "grid.json").write_text(json.dumps({**dataclasses.asdict(spec), **bits_record()}, indent=1) + "\n")
    rows = []
    runs = run_configs(spec, out)
    pretrained = pretrain(spec, out, quiet) if spec.pretrain else None
    finished = finished_runs(spec.reuse)
    macs: dict[str, int] = {}
    for i, (arm, cfg) in enumerate(runs):
        workdir = Path(cfg.workdir)
        same = finished.get(_identity(cfg))
        if same is not None and not (workdir / "results.json").is_file():
            if not quiet:
                print(f"[ablate] run {i + 1}/{len(runs)}: {arm.label}, seed {cfg.seed}: the same run as {same}")
            workdir = same
            cfg = dataclasses.replace(cfg, workdir=str(same))
        results = workdir / "results.json"
        check_same_run(workdir, cfg)
        val_flags = ("--split", "val", "--top-n", str(cfg.top_n), "--batch-size", str(cfg.batch_size))
        if not results.is_file():
            if not quiet:
                print(f"[ablate] run {i + 1}/{len(runs)}: {arm.label}, input {cfg.input}, seed {cfg.seed}{_fold(cfg)}",
                      flush=True)
            res = train(cfg, quiet=quiet)
            if res.interrupted:
                raise SystemExit("[ablate] interrupted; rerun the same command to continue the grid")
            score_once(workdir, *val_flags)
        elif not quiet:
            print(f"[ablate] run {i + 1}/{len(runs)}: {arm.label}, input {cfg.input}, seed {cfg.seed}{_fold(cfg)}: "
                  "done, skipped")
        real = {}
        for name, (kind, folder) in spec.real.items():
            real[f"real_{name}"] = score_once(workdir, "--dataset", kind, "--data-dir", folder, "--split", "all",
                                              "--top-n", str(cfg.top_n), "--batch-size", str(cfg.batch_size),
                                              out=workdir / f"real_{name}")["accuracy"]
        r = json.loads(results.read_text())
        if "no_grasp_rate" not in r:  # scored before evaluate.py counted images without a grasp
            results.unlink()
            r = score_once(workdir, *val_flags)
        n_train = json.loads((workdir / "model.json").read_text()).get("train_samples")
        key = json.dumps([cfg.model, cfg.model_kwargs(), cfg.input, cfg.image_size], sort_keys=True)
        if key not in macs:
            macs[key] = _multiply_adds(cfg)
        rows.append({"arm": arm.label, "model": cfg.model, "input": cfg.input, "seed": cfg.seed,
                     "fold": "" if cfg.split != "cv" else cfg.fold,
                     "layer_fusion": cfg.layer_fusion if cfg.model.startswith("hrgnet") else "",
                     "accuracy": r["accuracy"], "accuracy_topn": r["accuracy_topn"], "n_images": r["n_images"],
                     "no_grasp_rate": r["no_grasp_rate"], "collapsed": collapsed(r),
                     "ms_per_image": r["ms_per_image"], "epochs": cfg.epochs, "step": r["checkpoint_step"],
                     "params": _params(cfg), "multiply_adds": macs[key], "head_init": cfg.head_init,
                     "lr_warmup": cfg.lr_warmup,
                     "train_s": _train_time(workdir),
                     "train_images": cfg.train_images, "n_train": n_train,
                     "pretrained": bool(cfg.init_from),
                     **real, "workdir": str(workdir)})
    write_outputs(rows, spec.base, spec.real, out)
    if pretrained is not None:
        write_curve(rows, pretrained, spec.base, spec.pretrain or {}, out)
    return rows


def _fold(cfg: TrainConfig) -> str:
    return f", fold {cfg.fold}" if cfg.split == "cv" else ""


def _train_time(workdir: Path) -> float | None:
    """Seconds of a run's training epochs (metrics.csv's wall_s: every epoch once, a run killed
    and resumed included; evaluation and compiles before the first step left out)."""
    path = workdir / "metrics.csv"
    if not path.is_file():
        return None
    with path.open() as f:
        walls = [float(r["wall_s"]) for r in csv.DictReader(f) if r.get("wall_s")]
    return sum(walls) or None


def check_routing(out: Path) -> None:
    """Refuse to continue a grid in OUT whose finished runs were made under another convolution
    library (its grid.json says which; a grid.json without the record predates it)."""
    path = out / "grid.json"
    if path.is_file():
        old = json.loads(path.read_text())
        differ = bits_difference(old)
        if differ:
            raise SystemExit(f"[ablate] {path}: its runs were made with {differ} (the bits differ); give a new --out")


def check_same_run(workdir: Path, cfg: TrainConfig) -> None:
    """Refuse a run folder that holds a run of another config (an arm of the grid changed since,
    e.g. its heads' start or learning rate): its results would be counted as this config's."""
    path = workdir / "config.json"
    if not path.is_file():
        return
    old, new = {**dataclasses.asdict(TrainConfig()), **json.loads(path.read_text())}, dataclasses.asdict(cfg)
    differ = config_difference(old, new, FREE_FIELDS | {"workdir"})
    if differ:
        raise SystemExit(f"[ablate] {path}: this run was made with another config ("
                         + ", ".join(f"{k} {old.get(k)!r}, now {new.get(k)!r}" for k in differ)
                         + "); give a new --out, or remove the run's folder to train it again")


def _identity(cfg: TrainConfig) -> str:
    """Everything that makes a run's result, its workdir left out."""
    return json.dumps({**dataclasses.asdict(cfg), "workdir": None}, sort_keys=True)


def finished_runs(grids: list[str]) -> dict[str, Path]:
    """Finished runs (results.json written) of other grids' OUT folders, by their config; only
    grids made under this process's convolution library (grid.json's record)."""
    found = {}
    for grid in grids:
        record = Path(grid) / "grid.json"
        made = json.loads(record.read_text()) if record.is_file() else {}
        differ = bits_difference(made)
        if differ:
            print(f"[ablate] --reuse {grid}: made with {differ}: its runs are not reused")
            continue
        for config in sorted(Path(grid).glob("runs/*/config.json")):
            if (config.parent / "results.json").is_file():
                found[_identity(TrainConfig.from_dict(json.loads(config.read_text())))] = config.parent
    return found


def pretrain_config(spec: GridSpec, out: Path) -> TrainConfig:
    """The grid's pretraining run (built-in data cached in OUT/data, workdir OUT/pretrain)."""
    fields = dict(spec.pretrain or {})
    if fields.get("dataset", "synthetic") == "synthetic" and not fields.get("data_dir"):
        fields["data_dir"] = str(out / "data")
    return TrainConfig(**{**fields, "workdir": str(out / "pretrain")}).validate()


def pretrain(spec: GridSpec, out: Path, quiet: bool = False) -> dict[str, Any]:
    """Train the pretraining run if it has not finished, then score it on the grid's own
    validation split (dataset and folder of the base config): the zero-real-images point."""
    cfg = pretrain_config(spec, out)
    workdir = Path(cfg.workdir)
    if not (workdir / "model.json").is_file():
        if not quiet:
            print(f"[ablate] pretraining {cfg.model} on {cfg.dataset} data in {workdir}", flush=True)
        if train(cfg, quiet=quiet).interrupted:
            raise SystemExit("[ablate] interrupted; rerun the same command to continue the grid")
    base = spec.base
    flags = ["--split", "val", "--top-n", str(cfg.top_n), "--batch-size", str(cfg.batch_size)]
    if base.get("dataset", "synthetic") != "synthetic":
        flags += ["--dataset", base["dataset"], "--data-dir", str(base["data_dir"])]
    r = score_once(workdir, *flags, out=workdir / "on_grid_val")
    return {"accuracy": r["accuracy"], "accuracy_topn": r["accuracy_topn"], "n_images": r["n_images"],
            "epochs": cfg.epochs, "dataset": cfg.dataset, "workdir": str(workdir)}


def _params(cfg: TrainConfig) -> int:
    return models.param_count(cfg.model, input_channels=models.INPUT_CHANNELS[cfg.input], **cfg.model_kwargs())


def _multiply_adds(cfg: TrainConfig) -> int:
    """Multiply-adds of one forward pass at the run's input size."""
    return models.multiply_adds(cfg.model, models.INPUT_CHANNELS[cfg.input], cfg.image_size, **cfg.model_kwargs())


def build_parser() -> argparse.ArgumentParser:
    """The ablation CLI."""
    ap = argparse.ArgumentParser(description="Run an ablation grid of training runs.")
    ap.add_argument("--preset", choices=sorted(PRESETS), default=None)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--models", nargs="+", default=None, help="registered model names (custom grid)")
    ap.add_argument("--fusion", choices=("on", "off", "both"), default=None, help="HRG-Net layer fusion arms")
    ap.add_argument("--inputs", nargs="+", choices=("d", "rgb", "rgbd"), default=None)
    ap.add_argument("--seeds", nargs="+", type=int, default=None)
    ap.add_argument("--folds", nargs="+", default=None, metavar="K",
                    help="cv folds of the Cornell crops each (arm, seed) trains on (0-4), or 'fixed': the "
                         "dataset's fixed split (its held-out blocks), as presets without folds do")
    for name, kind in (("epochs", int), ("image_size", int), ("batch_size", int), ("lr", float),
                       ("lr_warmup", float), ("max_steps", int), ("synthetic_num", int), ("dataset", str), ("data_dir", str),
                       ("head_init", str)):
        ap.add_argument("--" + name.replace("_", "-"), type=kind, default=None)
    ap.add_argument("--real", action="append", default=[], metavar="NAME=DIR",
                    help="also evaluate every run on a real dataset folder (NAME cornell or jacquard), "
                         "e.g. --real cornell=../shared/data/cornell_samples")
    ap.add_argument("--synthetic-meshes", metavar="DIR",
                    help="add an arm whose built-in data also draws the objects of DIR (mesh files or object "
                         "folders such as YCB's) at their own size, e.g. --synthetic-meshes ../shared/data/ycb")
    ap.add_argument("--arms", nargs="+", default=None, metavar="LABEL",
                    help="run only the arms whose label is one of these (after --synthetic-meshes adds its arm)")
    ap.add_argument("--reuse", action="append", default=[], metavar="OUT",
                    help="another grid's --out folder: its finished runs with the same config are not trained again")
    ap.add_argument("--quiet", action="store_true")
    return ap


def spec_from_args(args: argparse.Namespace) -> GridSpec:
    """The preset (default: cpu) with any flags applied on top."""
    base = PRESETS[args.preset or "cpu"]
    spec = GridSpec(list(base.arms), list(base.inputs), list(base.seeds), dict(base.base), list(base.folds),
                    pretrain=dict(base.pretrain) if base.pretrain else None)
    if args.models:
        fusion = {"on": [True], "off": [False], "both": [True, False]}[args.fusion or "on"]
        spec.arms = [Arm(m if not m.startswith("hrgnet") else f"{m}{'' if f else ' (no fusion)'}", m,
                         {"layer_fusion": f} if m.startswith("hrgnet") else {})
                     for m in args.models for f in (fusion if m.startswith("hrgnet") else [True])]
    elif args.fusion:
        keep = {"on": (True,), "off": (False,), "both": (True, False)}[args.fusion]
        spec.arms = [a for a in spec.arms if a.overrides.get("layer_fusion", True) in keep or
                     not a.model.startswith("hrgnet")]
    if args.inputs:
        spec.inputs = args.inputs
    if args.seeds:
        spec.seeds = args.seeds
    if args.folds:
        spec.folds = [] if args.folds == ["fixed"] else [_fold_number(k) for k in args.folds]
    for name in ("epochs", "image_size", "batch_size", "lr", "lr_warmup", "max_steps", "synthetic_num", "dataset",
                 "data_dir", "head_init"):
        if getattr(args, name) is not None:
            spec.base[name] = getattr(args, name)
            if spec.pretrain is not None and name not in ("dataset", "data_dir"):
                spec.pretrain[name] = getattr(args, name)  # the same budget for the pretraining run
    given = [k for k in ("head_init", "lr_warmup") if getattr(args, k) is not None]
    if given:  # one start for every arm, over the preset's per-arm choice
        spec.arms = [dataclasses.replace(a, config={k: v for k, v in a.config.items() if k not in given})
                     for a in spec.arms]
    if args.synthetic_meshes:  # the grid's first arm with the meshes added: one change against it
        first = spec.arms[0]
        spec.arms.append(Arm(f"{first.label} + meshes of {Path(args.synthetic_meshes).name}", first.model,
                             dict(first.overrides), config={**first.config, "synthetic_meshes": args.synthetic_meshes,
                                                            "synthetic_mesh_scale": "file"}))
    if args.arms:
        labels = [a.label for a in spec.arms]
        bad = [a for a in args.arms if a not in labels]
        if bad:
            raise SystemExit(f"--arms {bad}: not arms of this grid ({'; '.join(labels)})")
        spec.arms = [a for a in spec.arms if a.label in args.arms]
    spec.reuse = [str(d) for d in args.reuse]
    for item in args.real:
        name, sep, folder = item.partition("=")
        if not sep or name not in ("cornell", "jacquard"):
            raise SystemExit(f"--real {item!r}: expected cornell=DIR or jacquard=DIR")
        spec.real[name] = (name, folder)
    return spec


def _fold_number(text: str) -> int:
    if not text.isdigit() or not 0 <= int(text) < 5:
        raise SystemExit(f"--folds {text!r}: expected cv folds 0-4 or 'fixed'")
    return int(text)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """CLI entry point."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    use_compile_cache()  # a second call loads its programs instead of compiling them
    args = build_parser().parse_args(argv)
    rows = run_grid(spec_from_args(args), args.out, quiet=args.quiet)
    print((args.out / "results.md").read_text())
    return rows


if __name__ == "__main__":
    main()
