"""``python -m hrg_jax.predict MODEL --depth d.tiff [--rgb r.png] [--intrinsics fx,fy,cx,cy] --out g.json``
(an RGB model: ``--rgb r.png`` alone).

Ranked grasps of one image or a folder of images (JSON, docs/PREDICT.md), optional figures,
and ``--export DIR``: the whole image-to-grasps function as a jax.export program.
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from hrg_jax.runtime import configure_xla, use_compile_cache
from hrg_jax.tta import GROUPS as TTA_GROUPS


log = logging.getLogger("hrg_jax.predict")
DEPTH_PATTERN = "*.tif*,*.npy"
RGB_PATTERN = "*.png,*.jpg"


def read_image(path: Path, kind: str, depth_scale: float = 0.001) -> np.ndarray:
    """Depth (float metres; integer images x depth_scale) or RGB uint8 from TIFF, PNG, JPG or NPY."""
    import cv2

    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {kind} file")
    img = np.load(path) if path.suffix == ".npy" else cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: unreadable {kind} image (expected TIFF, PNG, JPG or NPY)")
    if kind == "rgb":
        if path.suffix != ".npy" and img.ndim == 3:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
        return img
    if img.ndim == 3 and path.suffix != ".npy":
        raise ValueError(f"{path}: depth has {img.shape[2]} channels, expected a single-channel image")
    if img.dtype.kind in "ui":  # 16-bit PNG/TIFF sensor depth: millimetres by default
        img = img.astype(np.float32) * np.float32(depth_scale)
    return img


def list_inputs(path: Path, patterns: str) -> list[Path]:
    """One file, or the sorted files of a folder that match any comma-separated glob pattern."""
    if not path.is_dir():
        return [path]
    files = sorted({p for pat in patterns.split(",") for p in path.glob(pat.strip()) if p.is_file()})
    if not files:
        raise FileNotFoundError(f"{path}: no files matching {patterns!r}")
    return files


def parse_intrinsics(text: str | None) -> tuple[float, ...] | None:
    """'fx,fy,cx,cy' -> 4 floats, with a clear error."""
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise SystemExit(f"--intrinsics: expected 4 numbers fx,fy,cx,cy, got {text!r}")
    if len(vals) != 4:
        raise SystemExit(f"--intrinsics: expected 4 values fx,fy,cx,cy, got {len(vals)} ({text!r})")
    return vals


def save_figure(path: Path, image: np.ndarray, grasps: list, maps: dict[str, np.ndarray], title: str) -> None:
    """Input image with the ranked rectangles (best in red) beside the Q, angle and width maps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hrg_jax.figures import plot_maps, save_png
    from hrg_jax.grasp import rect_to_corners

    fig, axes = plt.subplots(1, 4, figsize=(15, 4))
    if image.ndim == 3:
        axes[0].imshow(image)
    else:  # depth: contrast from the 2nd-98th percentile of valid pixels
        lo, hi = np.nanpercentile(image, [2, 98]) if np.isfinite(image).any() else (0.0, 1.0)
        axes[0].imshow(image, cmap="gray_r", vmin=lo, vmax=max(hi, lo + 1e-6))
    for i, g in reversed(list(enumerate(grasps))):
        c = rect_to_corners(np.array([g.row, g.col, g.angle, g.opening, g.jaw], np.float64))
        ring = np.concatenate([c, c[:1]])
        colour, lw = ("red", 1.6) if i == 0 else ("orange", 0.8)
        axes[0].plot(ring[:, 1], ring[:, 0], color=colour, lw=lw)
        for jaw in (ring[1:3], ring[3:5]):
            axes[0].plot(jaw[:, 1], jaw[:, 0], color=colour, lw=2 * lw)
    axes[0].set_title(title)
    plot_maps(axes, maps["map_pos"], maps["map_cos"], maps["map_sin"], maps["map_width"], "Q (network pixels)")
    fig.tight_layout()
    save_png(fig, path, dpi=80)


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags."""
    ap = argparse.ArgumentParser(prog="python -m hrg_jax.predict", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", help="exported/converted model directory, training workdir, or the name of a model of hrg_jax.zoo (python -m hrg_jax.zoo)")
    ap.add_argument("--depth", type=Path, help="depth image (TIFF/PNG/NPY, metres) or a folder of them")
    ap.add_argument("--rgb", type=Path, help="RGB image (PNG/JPG/NPY uint8) or a folder, paired in sorted order")
    ap.add_argument("--pattern", default=DEPTH_PATTERN, help=f"depth files in a folder (default {DEPTH_PATTERN!r})")
    ap.add_argument("--rgb-pattern", default=RGB_PATTERN, help=f"RGB files in a folder (default {RGB_PATTERN!r})")
    ap.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels (OpenCV: cx, cy in pixel-index units)")
    ap.add_argument("--depth-scale", type=float, default=0.001, help="metres per unit of integer depth (mm: 0.001)")
    ap.add_argument("--top-k", type=int, default=5)
    ap.add_argument("--threshold", type=float, default=None, help="minimum smoothed quality (default 0.2)")
    ap.add_argument("--image-size", type=int, default=None, help="override the model's recorded input size")
    ap.add_argument("--tta", choices=TTA_GROUPS, default=None,
                    help="test-time symmetry (hrg_jax.tta; default: the model's own, model.json): none runs the "
                         "network once an image, d4 eight times, d4_zoom 24")
    ap.add_argument("--crop-size", type=int, default=None,
                    help="override the recorded window (source px; 0 = the whole image's shorter side)")
    ap.add_argument("--match-scale", action="store_true",
                    help="a model trained on built-in data: choose the window that shows the first --depth image "
                         "at the model's training pixel scale, from --intrinsics and the depth (it is printed)")
    ap.add_argument("--checkpoint", choices=("final", "latest", "best"), default="final")
    ap.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default="auto",
                    help="network compute dtype; auto: bfloat16 where the CPU has AMX or AVX512-BF16 (several "
                         "times faster there), else float32 (accuracy: docs/PERFORMANCE.md)")
    ap.add_argument("--out", type=Path, help="grasps JSON")
    ap.add_argument("--figure", type=Path, help="PNG (a folder when --depth is a folder)")
    ap.add_argument("--export", type=Path, help="write the image-to-grasps program (jax.export) to this folder")
    ap.add_argument("--shape", help="H,W of the exported program (default: the first --depth image's)")
    ap.add_argument("--batch", type=int, default=None, help="fixed batch of the exported program (default symbolic)")
    ap.add_argument("--platforms", default=None, help="exported program's platforms, e.g. cpu,cuda (default: this one)")
    return ap


def first_image_shape(depths: list, rgbs: list, depth_scale: float) -> tuple[int, int] | None:
    """(H, W) of the first image given (depth first)."""
    if depths and depths[0] is not None:
        return read_image(depths[0], "depth", depth_scale).shape[:2]
    if rgbs and rgbs[0] is not None:
        return read_image(rgbs[0], "rgb").shape[:2]
    return None


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """CLI entry point (also the ``hrg-predict`` console script)."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    from tqdm import tqdm

    # The model code (and jax) loads on use: `--help` and bad flags answer at once, and a call
    # that finds its program kept (hrg_jax.predict.programs) never imports flax or the models.
    from hrg_jax.grasp import THRESHOLD
    from hrg_jax.predict import programs
    from hrg_jax.predict.exported import check_inputs, reads_depth, results
    from hrg_jax.runtime import enable_onednn, resolve_precision

    ap = build_parser()
    args = ap.parse_args(argv)
    if not log.handlers:  # our lines only; jax/orbax keep their own levels
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("[predict] %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False  # not again through a root handler that jax's absl logging may install
    if args.depth is None and args.rgb is None and args.export is None:
        ap.error("give --depth (or --rgb for an RGB model: images to predict) and/or --export DIR")
    predicting = args.out is not None or args.figure is not None
    if (args.depth or args.rgb) is not None and not predicting and args.export is None:
        ap.error("give --out grasps.json and/or --figure (or --export DIR: the depth image gives its shape)")
    if args.top_k < 1:
        ap.error(f"--top-k must be >= 1, got {args.top_k}")
    intr = parse_intrinsics(args.intrinsics)
    kw = {} if args.threshold is None else {"threshold": args.threshold}
    if args.tta is not None:
        kw["tta"] = args.tta
    rgbs = list_inputs(args.rgb, args.rgb_pattern) if args.rgb else []
    depths = list_inputs(args.depth, args.pattern) if args.depth else [None] * len(rgbs)
    rgbs = rgbs or [None] * len(depths)
    if len(rgbs) != len(depths):
        ap.error(f"{len(depths)} depth images but {len(rgbs)} RGB images")
    first_shape = first_image_shape(depths, rgbs, args.depth_scale)
    precision, _ = resolve_precision(args.precision)
    if precision == "bfloat16":
        enable_onednn()  # before jax starts its backends (XLA reads its flags once)
    use_compile_cache()  # a second call loads its programs instead of compiling them
    # a prediction of images alone keeps its whole program: the next call loads it, no tracing
    root = programs.cache_root()
    keep = root is not None and predicting and first_shape is not None and args.figure is None \
        and args.export is None and not args.match_scale
    entry = program = None
    if keep:
        settings = {"shape": list(first_shape), "image_size": args.image_size, "crop_size": args.crop_size,
                    "precision": precision, "threshold": args.threshold, "top_k": int(args.top_k), "tta": args.tta}
        entry = root / programs.key(args.model, args.checkpoint, settings)
        program = programs.load(entry)
    pred = None

    def predictor() -> Any:
        nonlocal pred
        if pred is None:
            from hrg_jax.predict.predictor import GraspPredictor

            pred = GraspPredictor.load(args.model, checkpoint=args.checkpoint, image_size=args.image_size,
                                       crop_size=args.crop_size, precision=args.precision, **kw)
        return pred

    if program is not None:
        info = program.meta["report"]
        log.info("program kept from an earlier call: %s", entry)
    else:
        base = predictor()
        if args.match_scale:
            if args.crop_size is not None or intr is None or not depths or depths[0] is None:
                ap.error("--match-scale needs --depth and --intrinsics, and no --crop-size")
            window = base.matched_window(read_image(depths[0], "depth", args.depth_scale), intr)
            if window is None:
                ap.error(f"{args.model}: no training pixel scale recorded (model.json preprocess.m_per_px); "
                         "give --crop-size")
            pred = base = base.with_window(window)
            log.info("a %d px window resized to %d px matches the model's training scale (%.2f mm/px), from the "
                     "first image's depth and fx", window, base.protocol.image_size,
                     1000 * base.spec["preprocess"]["m_per_px"])
        chosen = base.for_shape(first_shape) if first_shape is not None else base
        info = {"model_name": base.spec["model"], "input": chosen.protocol.input,
                "image_size": chosen.protocol.image_size, "crop_size": chosen.protocol.crop_size,
                "frame_window": chosen is not base}
        if keep:
            program = programs.load(programs.store(chosen, entry, first_shape, int(args.top_k), info))
            log.info("program kept for the next calls: %s", entry)
    if args.depth is None and args.rgb is not None and reads_depth(info["input"]):
        ap.error(f"the model reads depth (input {info['input']!r}): give --depth")
    if info["frame_window"]:  # a frame of the camera the training crops were cut from
        log.info("a %dx%d frame of the training images' camera: its centred %d px window resized to %d px "
                 "shows it at the training scale; --crop-size overrides", first_shape[0], first_shape[1],
                 info["crop_size"], info["image_size"])
    report: dict[str, Any] = {"model": str(args.model), "model_name": info["model_name"],
                              "input": info["input"], "image_size": info["image_size"],
                              "crop_size": info["crop_size"], "threshold": kw.get("threshold", THRESHOLD),
                              "camera_frame": "OpenCV: x right, y down, z forward (metres)",
                              "intrinsics": dict(zip(("fx", "fy", "cx", "cy"), intr)) if intr else None,
                              "images": []}
    if not predicting:  # the images only give the exported program's shape
        depths, rgbs = [], []
    folder = (args.depth or args.rgb) is not None and (args.depth or args.rgb).is_dir()
    for i, (dp, rp) in enumerate(tqdm(list(zip(depths, rgbs)), desc="predict", disable=len(depths) < 2)):
        depth = read_image(dp, "depth", args.depth_scale) if dp is not None else None
        rgb = read_image(rp, "rgb") if rp is not None else None
        shape = (depth if depth is not None else rgb).shape[:2]
        if program is not None and tuple(shape) == program.shape:
            out = program.arrays(*check_inputs(depth, rgb, intr, info["input"]))
        else:  # another image size than the kept program's (or no program kept)
            out = predictor().arrays(depth, rgb, intr, args.top_k, with_maps=args.figure is not None)
        grasps = results(out, False, intr is not None)
        report["images"].append({"depth": str(dp) if dp else None, "rgb": str(rp) if rp else None,
                                 "shape": list(shape),
                                 "grasps": [{"rank": k, **g.to_dict()} for k, g in enumerate(grasps)]})
        if args.figure is not None:
            name = dp if dp is not None else rp
            fig = args.figure / f"{name.stem}.png" if folder else args.figure
            shown = rgb if rgb is not None else np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
            save_figure(fig, shown, grasps, {k: v[0] for k, v in out.items() if k.startswith("map_")},
                        f"{name.name}: {len(grasps)} grasps")
    if args.out is not None and depths:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        n = sum(len(im["grasps"]) for im in report["images"])
        print(f"[predict] {len(depths)} image(s), {n} grasps -> {args.out}", flush=True)
    if args.export is not None:
        shape = tuple(int(v) for v in args.shape.split(",")) if args.shape else first_shape
        if shape is None:
            ap.error("--export needs --shape H,W or a --depth (or --rgb) image to take the shape from")
        platforms = tuple(args.platforms.split(",")) if args.platforms else None
        predictor().export(args.export, shape[:2], top_k=args.top_k, batch=args.batch, platforms=platforms)
        print(f"[predict] exported image-to-grasps for {shape[0]}x{shape[1]} -> {args.export}", flush=True)
    return report
