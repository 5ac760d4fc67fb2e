"""One typed config per training run, its presets and its command line (paper §III)."""
from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hrg_jax.data import registry
from hrg_jax.data.registry import check_input_mode, resolve_split
from hrg_jax.world.scene_config import kinds_from_spec
from hrg_jax.grasp import Q_TARGETS, Decoding
from hrg_jax.losses import WIDTH_LOSSES
from hrg_jax.tta import GROUPS as TTA_GROUPS

# The built-in data that transfers to real depth images (docs/DATA.md, "Where Cornell transfer
# is lost"): cameras tilted up to 70 deg (Cornell's ~55 well inside), lenses of 20-70 deg with
# the distance set by a drawn 1.5-4.5 mm a pixel (a narrow lens from far sees the nearly linear
# table slope of a window of a real frame), labels 1.5 cm wider than the contacts each side
# (hand-drawn openings), and objects from 1 cm tall and thick (pens, remotes).
SIM2REAL_DATA: dict[str, Any] = {
    "synthetic_tilt_max": 70.0,
    "synthetic_fovy_min": 20.0,
    "synthetic_fovy_max": 70.0,
    "synthetic_scale_min_mm": 1.5,
    "synthetic_scale_max_mm": 4.5,
    "synthetic_label_margin": 0.015,
    "synthetic_min_size_mm": 10.0,
}

# Presets change defaults; flags given on the command line still win.
PRESETS: dict[str, dict[str, Any]] = {
    # The paper's implementation details (§III): AdamW 1e-4, wd 5e-2, 224 px, batch 32, 50 epochs.
    "paper": {},
    # A CPU-sized run: a small HRG-Net on small built-in images, minutes on 2 cores.
    "quick": {
        "model": "hrgnet_tiny",
        "image_size": 96,
        "batch_size": 16,
        "epochs": 20,
        "lr": 2e-3,
        "lr_schedule": "cosine",
        "weight_decay": 1e-4,
        "synthetic_num": 2400,
        "synthetic_size": 96,
        "synthetic_rgb": "raycast",  # GL rendering is slow on a CPU
        **SIM2REAL_DATA,
        "level_depth": True,
        "eval_every": 4,
    },
    # The stronger built-in recipe: HRG-Net W18-small on 6,000 scenes of the same cameras and
    # labels, with Cornell's object statistics (docs/DATA.md "Fewer, flatter objects"): one or
    # two objects a table, none taller than 6 cm where the kind allows, for longer.
    "sim2real": {
        "model": "hrgnet_w18_small",
        "image_size": 96,
        "batch_size": 16,
        "epochs": 25,
        "lr": 2e-3,
        "lr_schedule": "cosine",
        "weight_decay": 1e-4,
        "synthetic_num": 6000,
        "synthetic_size": 96,
        "synthetic_rgb": "raycast",
        **SIM2REAL_DATA,
        "synthetic_objects": 2,
        "synthetic_max_height_mm": 60.0,
        "level_depth": True,
        "eval_every": 5,
    },
    # Real RGB images: HRG-Net W18-small on the Cornell crops (docs/DATA.md; its wall time and
    # figures: docs/RESULTS.md).
    "cornell_rgb": {
        "model": "hrgnet_w18_small",
        "dataset": "cornell_crops",
        "input": "rgb",
        # 112 px: half the crop's 224 (4x fewer pixels, 4.5x the train steps per second here).
        "image_size": 112,
        "width_scale": 75.0,  # the paper's 150 at 224 px, scaled with the input
        # the opening regressed where Q is positive: chosen on the 5 cv folds (docs/RESULTS.md)
        "width_loss": "grasp",
        # the start: the shipped network trained on built-in RGB scenes alone (--preset
        # builtin_rgb); chosen on the 5 cv folds (docs/RESULTS.md)
        "init_from": "builtin-rgb",
        "batch_size": 16,
        # 80 epochs, not 60: chosen on the 5 cv folds, 811 against 804 of 869 crops with d4
        # and jaw 0.7 (docs/RESULTS.md "A longer schedule")
        "epochs": 80,
        "lr": 2e-3,
        "lr_schedule": "cosine",
        "weight_decay": 1e-4,
        "augment": "affine",
        # the maps averaged over the 8 turns and mirrors of each image (hrg_jax.tta): chosen on
        # the 5 cv folds, 787 against 774 of 869 crops (docs/RESULTS.md "Test-time symmetry")
        "tta": "d4",
        # the decoded jaw 0.7 of the opening, not the field's 1/2 (Cornell's hand-drawn jaws
        # keep 17-21 crop px at every opening): chosen on the 5 cv folds, 804 against 786 of
        # 869 crops with d4 (docs/RESULTS.md "the decoder's jaw")
        "jaw_ratio": 0.7,
        # peaks ranked by Q x rho^0.25, rho the smoothed angle maps' agreement (grasp.decode):
        # chosen on the 5 cv folds, 818 against 811 of 869 crops with d4 and jaw 0.7
        # (docs/RESULTS.md "Peaks ranked by the angle maps' agreement")
        "angle_power": 0.25,
        "eval_every": 5,
    },
    # Built-in RGB scenes framed like the Cornell crops, for a start of the real-RGB recipes
    # (--init-from; docs/RESULTS.md "What built-in pretraining buys"): one or two objects a
    # table seen from 0.3-0.6 m (4.3 mm a pixel at 112 px, the crops 4.6), labels 2.5 cm past
    # the contacts (Cornell's hand-drawn openings), the crops' optimiser, 618 steps.
    "builtin_rgb": {
        "model": "hrgnet_w18_small",
        "dataset": "synthetic",
        "input": "rgb",
        "image_size": 112,
        "width_scale": 75.0,
        "batch_size": 16,
        "epochs": 6,
        "lr": 2e-3,
        "lr_schedule": "cosine",
        "weight_decay": 1e-4,
        "augment": "affine",
        "eval_every": 6,
        "synthetic_num": 2000,
        "synthetic_size": 112,
        "synthetic_rgb": "raycast",
        "synthetic_objects": 2,
        "synthetic_height_min": 0.3,
        "synthetic_height_max": 0.6,
        "synthetic_label_margin": 0.025,
    },
}


@dataclass
class TrainConfig:
    """Everything that defines a training run; saved as config.json in the workdir."""

    model: str = "hrgnet_w48"
    dataset: str = "synthetic"  # synthetic | jacquard | cornell | cornell_crops (real RGB crops)
    data_dir: str | None = None  # None with synthetic: generated and cached under the workdir
    input: str = "d"  # d | rgb | rgbd (channel order depth, R, G, B)
    image_size: int = 224
    batch_size: int = 32
    epochs: int = 50
    lr: float = 1e-4
    weight_decay: float = 5e-2
    lr_schedule: str = "constant"  # constant (the paper) | cosine (decay to 0 over the run, for short runs)
    lr_warmup: float = 0.0  # share of the run's steps over which the lr rises linearly from 0 first
    loss: str = "mse"  # the paper's loss (§II-B); "smooth_l1" is the authors' code's
    # Width map = gripper opening in pixels / width_scale (docs/FACTS.md §1: 150 at 224 px); a
    # smaller scale at a smaller input keeps the map's values, and so its loss, at the paper's size.
    width_scale: float = 150.0
    # A decoded rectangle's jaw as a share of its opening (grasp.decode; the field's decoders
    # draw 1/2); recorded in model.json, so evaluate.py, the predictor and the simulator use it
    jaw_ratio: float = 0.5
    # peaks ranked by Q x rho^angle_power, rho the smoothed angle vector's length (hrg_jax.grasp.
    # ANGLE_POWER; 0: by Q alone, the field's); recorded in model.json as jaw_ratio is
    angle_power: float = 0.0
    # Where the width map is regressed: all (every pixel, paper eq. 2) | grasp (only where the Q
    # target is positive, the pixels the decoder reads it at; docs/RESULTS.md) | grasp_log (there,
    # in log units: HRG-Net's "log" width map, hrg_jax.losses)
    width_loss: str = "all"
    # The grasp heads' initial kernels: torch (PyTorch's default, as the authors' code) | zero
    # (the first prediction is the all-zero maps, the loss's own plateau, so the first steps
    # carry the targets' signal instead of shrinking random maps: the ablation's narrow
    # baselines, docs/RESULTS.md)
    head_init: str = "torch"
    # Q's target in each label's centre third: "third" fills it with 1 (docs/FACTS.md §1, GG-CNN's
    # maps); "gaussian", a bump about the label's centre (hrg_jax.grasp.draw_targets)
    q_target: str = "third"
    # Test-time symmetry (hrg_jax.tta): the maps averaged over turned and mirrored copies of each
    # image wherever the model is evaluated or used: none | mirror | rot4 | d4 (all 8) | d4_zoom
    # (d4 at zooms 0.9, 1, 1.1);
    # recorded in model.json, so evaluate.py and the predictor use it too
    tta: str = "none"
    # > 0: after the last step, every BatchNorm's statistics re-estimated over this many more
    # epochs of training batches, each weighted alike (hrg_jax.precise_bn), instead of the
    # running estimate of the last few batches; the exported model has them
    precise_bn: int = 0
    # > 1: train this many networks of the recipe, member k with seed seed + k in WORKDIR/member{k},
    # and export their ensemble (hrg_jax.models.ensemble: the maps averaged) in WORKDIR
    ensemble: int = 1
    layer_fusion: bool = True
    seed: int = 0
    workdir: str = "workdir"
    eval_every: int = 1
    fold: int = 0  # Cornell, Cornell crops: which of the 5 folds is the validation fold
    # auto: the dataset's default (Cornell: image; Cornell crops: fixed, a 90/10 split by blocks
    # of image ids); Cornell: image | object; Cornell crops: fixed | image (5 folds of id blocks)
    # | cv (5 folds of the fixed split's training blocks: recipes are chosen on these).
    split: str = "auto"
    depth: str = "perfect"  # Jacquard: perfect | stereo
    crop: str = "center"  # center | label_center (leaks label positions; flagged in results)
    # Input window in source pixels; 0: the dataset's published protocol (Cornell: image_size px at
    # native resolution; Jacquard and built-in data: the whole image), else that window, resized.
    crop_size: int = 0
    skip_bad: bool = False  # skip unreadable samples and lines (counted, named in the log and workdir)
    # Training augmentation: quarter_zoom (quarter turns and a zoom, the public code's) | affine
    # (any rotation, a mirror, scale, shift and colour; for real RGB crops, docs/DATA.md).
    augment: str = "quarter_zoom"
    # Depth input with the table's plane removed (hrg_jax.data.preprocess.level_depth): every
    # camera tilt then shows a level table; recorded in model.json, so evaluation and the
    # predictor level real images the same way (docs/DATA.md "Levelled depth").
    level_depth: bool = False
    synthetic_num: int = 2000
    synthetic_size: int = 224
    synthetic_objects: int = 5
    synthetic_seed: int = 0  # the built-in data's own seed: every training seed sees the same data
    synthetic_rgb: str = "auto"  # auto (MuJoCo's GL renderer if it works) | gl | raycast (fast, no GL)
    synthetic_height_min: float = 0.35  # camera height above the table (m): near ...
    synthetic_height_max: float = 1.0  # ... and far views (the paper's key scenario)
    synthetic_tilt_max: float = 60.0  # camera tilt off the vertical, uniform in [0, max] degrees
    synthetic_fovy_min: float = 45.0  # the camera's vertical field of view (degrees), uniform
    synthetic_fovy_max: float = 70.0
    # > 0: draw metres per pixel at the target (mm) in [min, max] instead of the camera height;
    # the distance follows from the field of view (docs/DATA.md), the heights are then unused.
    synthetic_scale_min_mm: float = 0.0
    synthetic_scale_max_mm: float = 0.0
    # > 0: the smallest object height and thickness (mm), below the defaults' 24 mm boxes and 30 mm
    # rods: flat and thin objects (remotes, pens, glasses) as in Cornell (docs/DATA.md)
    synthetic_min_size_mm: float = 0.0
    # > 0: objects taller than this (mm) are drawn again (SceneConfig.max_height): the flat
    # objects of a real set such as Cornell's (docs/DATA.md); 0: the kinds' own heights
    synthetic_max_height_mm: float = 0.0
    # > 0: the tallest height (mm) drawn for the flat-topped primitives (box, prism, wedge, L, T;
    # half heights up to half of it) and the irregular kinds, in place of their 10 cm and 7 cm:
    # objects as tall as the simulator's household ones (YCB's boxes and bottles stand 14-25 cm)
    synthetic_tall_mm: float = 0.0
    synthetic_depth: str = "noisy"  # noisy (the sensor model, docs/DATA.md) | perfect
    # m added to each side of a built-in label's opening (capped at the gripper's 8 cm): the
    # open fingers, not the contacts; human labels such as Cornell's are wider (docs/DATA.md)
    synthetic_label_margin: float = 0.008
    # Object kinds: all (primitives + irregular) | primitives | irregular | meshes (only those of
    # --synthetic-meshes) | a comma list of kinds (hrg_jax.world.scene_config.KINDS, "mesh", "mesh:NAME").
    synthetic_kinds: str = "all"
    synthetic_meshes: str | None = None  # a folder of OBJ/STL/PLY meshes or object folders (e.g. YCB, EGAD) to add
    # fit: each mesh object's longest side drawn in 4-10 cm; file: the file's own size, in metres
    # (object folders such as YCB's: a 33 cm hammer, a 4 cm strawberry)
    synthetic_mesh_scale: str = "fit"
    num_workers: int = 2
    max_grasps: int = 64
    top_n: int = 5
    keep: int = 3
    checkpoint_every: int = 0  # steps between checkpoints; 0: at the end of every epoch only
    max_steps: int = 0  # stop after this many steps (0: run all epochs); for tests and smoke runs
    # Learning curves: train on a seeded subset of this many training samples (0: all of them),
    # repeated to the whole training set's length so that every subset gets the same steps.
    train_images: int = 0
    # Fine-tuning: start from this exported model (a finished training workdir, or any model
    # directory with model.json and variables/, or the name of a model of hrg_jax.zoo) instead of a
    # random init; the optimiser starts fresh.
    init_from: str | None = None
    num_devices: int = 0  # 0: all local devices
    model_overrides: dict[str, Any] = field(default_factory=dict)
    preset: str | None = None

    def validate(self) -> "TrainConfig":
        """Fail early, naming the bad value."""
        choices = {"dataset": registry.names(), "input": ("d", "rgb", "rgbd"),
                   "loss": ("mse", "smooth_l1"), "width_loss": WIDTH_LOSSES, "q_target": Q_TARGETS, "head_init": ("torch", "zero"),
                   "split": ("auto", "image", "object", "fixed", "cv"),
                   "augment": ("quarter_zoom", "affine"), "tta": tuple(TTA_GROUPS),
                   "depth": ("perfect", "stereo"), "crop": ("center", "label_center"),
                   "synthetic_rgb": ("auto", "gl", "raycast"), "lr_schedule": ("constant", "cosine"),
                   "synthetic_depth": ("noisy", "perfect"), "synthetic_mesh_scale": ("fit", "file")}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"--{name.replace('_', '-')}: {getattr(self, name)!r} is not one of {allowed}")
        if self.width_loss == "grasp_log" and not self.model.startswith("hrgnet"):
            raise ValueError(f"--width-loss grasp_log needs a model with a log width map (the hrgnet_* "
                             f"models); {self.model!r} has only the linear one")
        if self.width_loss == "grasp_log" and self.model_overrides.get("width_map", "log") != "log":
            raise ValueError("--width-loss grasp_log needs the model's width_map 'log', not "
                             f"{self.model_overrides['width_map']!r}")
        if self.dataset != "synthetic" and not self.data_dir:
            raise ValueError(f"--dataset {self.dataset} needs --data-dir")
        resolve_split(self.dataset, self.split)  # raises naming the splits the dataset has
        check_input_mode(self.dataset, self.input)
        for name in ("image_size", "batch_size", "epochs", "eval_every", "keep", "width_scale", "ensemble"):
            if getattr(self, name) <= 0:
                raise ValueError(f"--{name.replace('_', '-')} must be positive, got {getattr(self, name)}")
        if not 0 < self.jaw_ratio <= 2:
            raise ValueError(f"--jaw-ratio must be in (0, 2] (the jaw as a share of the opening), got {self.jaw_ratio}")
        if not 0 <= self.angle_power <= 8:
            raise ValueError(f"--angle-power must be in [0, 8] (0: peaks ranked by Q alone), got {self.angle_power}")
        if not 0 <= self.lr_warmup < 1:
            raise ValueError(f"--lr-warmup must be in [0, 1) (a share of the run's steps), got {self.lr_warmup}")
        if not 0 < self.synthetic_height_min < self.synthetic_height_max:
            raise ValueError("--synthetic-height-min/max: need 0 < min < max (metres above the table)")
        if self.dataset == "synthetic":
            kinds_from_spec(self.synthetic_kinds, self.synthetic_meshes)  # raises naming a bad kind
        if not 0 <= self.synthetic_label_margin <= 0.05:
            raise ValueError(f"--synthetic-label-margin must be in [0, 0.05] m, got {self.synthetic_label_margin}")
        if not 5 <= self.synthetic_fovy_min <= self.synthetic_fovy_max < 120:
            raise ValueError(f"--synthetic-fovy-min/max must satisfy 5 <= min <= max < 120 degrees, got "
                             f"{self.synthetic_fovy_min}, {self.synthetic_fovy_max}")
        if (self.synthetic_scale_min_mm > 0) != (self.synthetic_scale_max_mm > 0) or not (
                0 <= self.synthetic_scale_min_mm <= self.synthetic_scale_max_mm <= 50):
            raise ValueError(f"--synthetic-scale-min-mm/max-mm: both 0 (camera heights) or 0 < min <= max <= 50 "
                             f"mm a pixel, got {self.synthetic_scale_min_mm}, {self.synthetic_scale_max_mm}")
        if not (self.synthetic_min_size_mm == 0 or 10 <= self.synthetic_min_size_mm <= 30):
            raise ValueError(f"--synthetic-min-size-mm must be 0 (the defaults) or in [10, 30] mm (fingertips "
                             f"need 1 cm of object above the table), got {self.synthetic_min_size_mm}")
        if self.synthetic_max_height_mm and not max(20.0, self.synthetic_min_size_mm) <= self.synthetic_max_height_mm <= 500:
            raise ValueError(f"--synthetic-max-height-mm must be 0 (no limit) or in [20, 500] mm and at least "
                             f"--synthetic-min-size-mm, got {self.synthetic_max_height_mm}")
        if self.synthetic_tall_mm and not 100 <= self.synthetic_tall_mm <= 300:
            raise ValueError(f"--synthetic-tall-mm must be 0 (the kinds' own heights) or in [100, 300] mm, "
                             f"got {self.synthetic_tall_mm}")
        if not 0 <= self.synthetic_tilt_max < 80:
            raise ValueError(f"--synthetic-tilt-max must be in [0, 80) degrees, got {self.synthetic_tilt_max}")
        if self.level_depth and self.input == "rgb":
            raise ValueError("--level-depth levels the depth channel: use it with --input d or rgbd, not rgb")
        if self.precise_bn < 0:
            raise ValueError(f"--precise-bn must be >= 0 (epochs of training batches; 0: the running estimate), "
                             f"got {self.precise_bn}")
        if self.crop_size < 0:
            raise ValueError(f"--crop-size must be >= 0 (0: the dataset's protocol), got {self.crop_size}")
        if self.train_images < 0:
            raise ValueError(f"--train-images must be >= 0 (0: every training sample), got {self.train_images}")
        if not 0 <= self.fold < 5:
            raise ValueError(f"--fold must be in 0..4, got {self.fold}")
        return self

    @property
    def decoding(self) -> Decoding:
        """How this run's maps are read (its width scale, jaw ratio and peak ranking), as its
        model.json records them."""
        return Decoding(float(self.width_scale), float(self.jaw_ratio), float(self.angle_power))

    def model_kwargs(self) -> dict[str, Any]:
        """Overrides passed to `hrg_jax.models.get` (layer fusion only where the model has it)."""
        kwargs = dict(self.model_overrides)
        if self.model.startswith("hrgnet") and "layer_fusion" not in kwargs:
            kwargs["layer_fusion"] = self.layer_fusion
        if self.width_loss == "grasp_log":
            kwargs.setdefault("width_map", "log")  # the loss reads the log of the model's map
        return kwargs

    def to_json(self) -> str:
        """Stable JSON text of the config."""
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        """Rebuild from JSON, refusing unknown keys."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}")
        return cls(**data)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def build_parser() -> argparse.ArgumentParser:
    """Command-line flags for every TrainConfig field (defaults resolved after the preset)."""
    ap = argparse.ArgumentParser(description="Train a grasp network (hrg-jax).")
    ap.add_argument("--preset", choices=sorted(PRESETS), default=None, help="named defaults: " + ", ".join(sorted(PRESETS)))
    for f in dataclasses.fields(TrainConfig):
        if f.name in ("preset", "model_overrides", "layer_fusion", "skip_bad", "level_depth"):
            continue
        kind = {"int": int, "float": float}.get(str(f.type).split(" ")[0], str)
        ap.add_argument(_flag(f.name), type=kind, default=None, help=f"default: {f.default!r}")
    ap.add_argument("--layer-fusion", dest="layer_fusion", action=argparse.BooleanOptionalAction, default=None,
                    help="HRG-Net head on all branches (default) or the high-resolution branch only")
    ap.add_argument("--level-depth", dest="level_depth", action=argparse.BooleanOptionalAction, default=None,
                    help="remove the table's plane from the depth input (presets quick, sim2real) or keep it raw "
                         "(the public code's, the default)")
    ap.add_argument("--skip-bad", dest="skip_bad", action="store_true", default=None,
                    help="skip bad samples and grasp lines (count and names in the log, metrics.csv and "
                         "WORKDIR/bad_samples.json); without it a bad file stops the run at start")
    ap.add_argument("--model-overrides", type=json.loads, default=None,
                    help='JSON dict of model config overrides, e.g. \'{"widths": [8, 16, 32, 64]}\'')
    return ap


def parse_args(argv: list[str] | None = None) -> TrainConfig:
    """TrainConfig from the command line: dataclass defaults < preset < explicit flags."""
    args = build_parser().parse_args(argv)
    values: dict[str, Any] = dict(PRESETS.get(args.preset or "", {}))
    for key, value in vars(args).items():
        if value is not None and key != "preset":
            values[key] = value
    values["preset"] = args.preset
    return TrainConfig(**values).validate()


# Fields that change neither a run's bits nor its score
FREE_FIELDS = frozenset({"eval_every", "keep", "checkpoint_every", "num_workers", "preset"})


def config_difference(old: dict[str, Any], new: dict[str, Any], free: frozenset[str] = FREE_FIELDS) -> list[str]:
    """The TrainConfig fields two saved configs differ in (missing fields: the defaults, so a
    config saved before a field existed reads as its default), ``free`` ones left out."""
    defaults = dataclasses.asdict(TrainConfig())
    a, b = {**defaults, **old}, {**defaults, **new}
    return sorted(k for k in set(a) | set(b) if k not in free and a.get(k) != b.get(k))


def load_config(workdir: str | Path) -> TrainConfig:
    """The config saved in a workdir."""
    path = Path(workdir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: not a training workdir")
    return TrainConfig.from_dict(json.loads(path.read_text()))
