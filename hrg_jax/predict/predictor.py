"""GraspPredictor: a model directory -> ``predictor(depth, rgb, intrinsics, top_k)`` -> ranked grasps."""
from __future__ import annotations

import dataclasses
import functools
import json
import logging
import shutil
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hrg_jax import grasp as hgrasp
from hrg_jax import models
from hrg_jax.data.preprocess import frame_record, preprocess_spec, scale_window
from hrg_jax.loading import load_model
from hrg_jax.runtime import enable_onednn, resolve_precision
from hrg_jax.predict import core, exported
from hrg_jax.predict.exported import Grasp
from hrg_jax.tta import check_group, symmetric_forward

log = logging.getLogger("hrg_jax.predict")


def protocol_from(spec: dict[str, Any], cfg: Any = None, *, image_size: int | None = None,
                  crop_size: int | None = None) -> core.Protocol:
    """The model's recorded preprocessing (model.json "preprocess", else the training config, else
    a logged fallback), with optional overrides (crop_size 0 = the whole image's shorter side)."""
    pre = spec.get("preprocess")
    if pre is None and cfg is not None:
        pre = preprocess_spec(cfg.dataset, cfg.input, cfg.image_size, cfg.crop, getattr(cfg, "crop_size", 0),
                              level=getattr(cfg, "level_depth", False))
    if pre is None:
        size = int(spec.get("image_size", 224))
        log.warning("model.json has no 'preprocess' record: assuming the whole image (centred square of its "
                    "shorter side) resized to %d px; pass image_size/crop_size if the model was trained otherwise",
                    size)
        pre = {"input": spec.get("input", "d"), "image_size": size, "crop_size": None, "dataset": "unknown"}
    if pre.get("crop", "center") != "center":
        log.warning("model was trained with crop=%r; prediction uses the centred window (no labels here)",
                    pre["crop"])
    size = int(image_size or pre["image_size"])
    crop = pre.get("crop_size") if crop_size is None else (int(crop_size) or None)
    return core.Protocol(pre.get("input", spec.get("input", "d")), size, crop, pre.get("dataset", "unknown"),
                         bool(pre.get("level_depth", False)))


class GraspPredictor:
    """Raw sensor images in, ranked grasps out (pixels of the input image and camera frame)."""

    def __init__(self, module: Any, variables: Any, spec: dict[str, Any], protocol: core.Protocol, *,
                 threshold: float = hgrasp.THRESHOLD, min_distance: int | None = None,
                 frame_windows: bool = True, tta: str | None = None) -> None:
        self.module, self.variables, self.spec, self.protocol = module, variables, dict(spec), protocol
        if tta is not None:  # instead of the model's own (model.json)
            self.spec["tta"] = tta
        self.threshold, self.min_distance = float(threshold), min_distance
        # frames of the training images' camera get their recorded window (``for_shape``) unless
        # a window was chosen by hand
        self.frame_windows = bool(frame_windows)
        self._by_shape: dict[tuple[int, int], GraspPredictor] = {}
        # how the maps are read (model.json; the field's 150 and 1/2 where it does not say)
        self.decoding = hgrasp.spec_decoding(spec)
        self.tta = str(self.spec.get("tta", "none"))  # the model's test-time symmetry (hrg_jax.tta)
        check_group(self.tta)
        self._run = jax.jit(self._arrays_fn, static_argnames=("top_k", "with_maps"))

    @classmethod
    def load(cls, directory: str | Path, *, checkpoint: str = "final", image_size: int | None = None,
             crop_size: int | None = None, precision: str = "auto", **kwargs: Any) -> GraspPredictor:
        """From an exported/converted model directory or a training workdir (hrg_jax.loading.load_model).

        precision "bfloat16" runs the network in bfloat16 (weights stored in float32 are cast
        once): several times faster on CPUs with AMX, with the accuracy in docs/PERFORMANCE.md;
        "auto" (the default) picks it where the CPU has a fast bfloat16 path, else float32
        (hrg_jax.runtime.resolve_precision; the choice and reason are in ``spec``).
        """
        precision, reason = resolve_precision(precision)
        if precision == "bfloat16":
            enable_onednn()  # before loading starts jax's backends (XLA reads its flags once)
        spec, module, variables, cfg = load_model(directory, checkpoint)
        protocol = protocol_from(spec, cfg, image_size=image_size, crop_size=crop_size)
        module, variables = models.inference_model(spec, module, variables, precision, protocol.image_size)
        log.info("predictor %s: %s input, window %s px -> %d px (%s protocol), %s", spec["model"], protocol.input,
                 protocol.crop_size or "shorter side", protocol.image_size, protocol.dataset, precision)
        return cls(module, variables, {**spec, "precision": precision, "precision_reason": reason}, protocol,
                   frame_windows=crop_size is None, **kwargs)

    def matched_window(self, depth: Any, intrinsics: Any) -> int | None:
        """The centred window (source px) that shows a sensor frame at the model's training pixel
        scale: ``image_size × m_per_px × fx / z``, z the median valid depth of the frame's
        central half (where the objects are); None for a model without a recorded scale
        (model.json ``preprocess.m_per_px``: models trained on built-in data)."""
        m_per_px = (self.spec.get("preprocess") or {}).get("m_per_px")
        if m_per_px is None:
            return None
        if intrinsics is None:
            raise ValueError("matched_window needs the camera's intrinsics (fx, fy, cx, cy)")
        d = exported.check_depth(depth)[0]
        h, w = d.shape
        centre = d[h // 4:h - h // 4, w // 4:w - w // 4]
        z = float(np.median(centre[np.isfinite(centre) & (centre > 0)]))
        fx = float(exported.check_intrinsics(intrinsics, 1)[0, 0])
        return scale_window(self.protocol.image_size, float(m_per_px), z / fx)  # z / fx: m a pixel at z

    def frame_window(self, shape: tuple[int, ...]) -> int | None:
        """The centred window (source px) for images of ``shape`` (H, W) when they are frames of
        the camera the model's training images were cut from (model.json ``preprocess.frame``:
        a model trained on the Cornell crops, shown a 480x640 Cornell frame: 321 px); else None."""
        frame = frame_record(self.spec.get("preprocess"))
        if frame is None or tuple(int(v) for v in shape[:2]) != tuple(frame["shape"]):
            return None
        return int(frame["window"])

    def for_shape(self, shape: tuple[int, ...]) -> GraspPredictor:
        """The predictor for images of ``shape``: on frames of the training images' camera (see
        ``frame_window``) the same model through the window that shows them at the training
        scale, else this one."""
        key = tuple(int(v) for v in shape[:2])
        if not self.frame_windows:
            return self
        if key not in self._by_shape:
            window = self.frame_window(key)
            self._by_shape[key] = self if window in (None, self.protocol.crop_size) else self.with_window(window)
        return self._by_shape[key]

    def with_window(self, crop_size: int | None) -> GraspPredictor:
        """The same model and settings with another source window (None: the shorter side)."""
        return GraspPredictor(self.module, self.variables, self.spec,
                              dataclasses.replace(self.protocol, crop_size=crop_size),
                              threshold=self.threshold, min_distance=self.min_distance, frame_windows=False)

    def _arrays_fn(self, variables: Any, depth: jax.Array, rgb: jax.Array | None, intr: jax.Array, *,
                   top_k: int, with_maps: bool = False) -> dict[str, jax.Array]:
        apply = lambda v, x: symmetric_forward(lambda y: self.module.apply(v, y, train=False), x, self.tta)
        return core.image_to_grasps(apply, variables, depth, rgb, intr, self.protocol, top_k=top_k,
                                    threshold=self.threshold, min_distance=self.min_distance,
                                    decoding=self.decoding, with_maps=with_maps)

    def check_inputs(self, depth: Any, rgb: Any, intrinsics: Any) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Checked batched (depth [B,H,W], rgb [B,H,W,3] or None, intrinsics [B,4]); clear errors."""
        return exported.check_inputs(depth, rgb, intrinsics, self.protocol.input)

    def arrays(self, depth: Any, rgb: Any = None, intrinsics: Any = None, top_k: int = 5,
               with_maps: bool = False) -> dict[str, np.ndarray]:
        """Batched output arrays (exported.OUTPUTS, plus map_* with with_maps) as numpy."""
        if int(top_k) < 1:
            raise ValueError(f"top_k must be >= 1, got {top_k}")
        d, c, k = self.check_inputs(depth, rgb, intrinsics)
        chosen = self.for_shape(d.shape[1:])
        if chosen is not self:
            return chosen.arrays(depth, rgb, intrinsics, top_k, with_maps)
        out = self._run(self.variables, d, c, k, top_k=int(top_k), with_maps=with_maps)
        return {n: np.asarray(v) for n, v in out.items()}

    def __call__(self, depth: Any, rgb: Any = None, intrinsics: Any = None, top_k: int = 5) -> list[Grasp] | list[list[Grasp]]:
        """Ranked grasps of one image (depth [H,W] metres) or a batch ([B,H,W]: a list per image)."""
        out = self.arrays(depth, rgb, intrinsics, top_k)
        batched = np.ndim(depth if depth is not None else np.asarray(rgb)[..., 0]) == 3
        return exported.results(out, batched, intrinsics is not None)

    def exported_program(self, shape: tuple[int, int], *, top_k: int, batch: int | None = None,
                         platforms: tuple[str, ...] | None = None, variables: Any = None) -> Any:
        """This predictor's image-to-grasps for images of ``shape`` (H, W) as a ``jax.export``
        program: inputs (depth [B,H,W], rgb [B,H,W,3] if read, intrinsics [B,4]), outputs
        exported.OUTPUTS. ``variables`` None bakes the weights in as constants; a pytree of their
        shapes (jax.ShapeDtypeStruct) makes them the program's first argument instead (XLA then
        cannot fold them: the traced predictor's bits, hrg_jax.predict.programs)."""
        from jax import export

        h, w = shape
        b = export.symbolic_shape("b")[0] if batch is None else int(batch)
        needs_rgb = self.protocol.needs_rgb

        def fn(v: Any, depth: jax.Array, *rest: jax.Array) -> tuple[jax.Array, ...]:
            rgb, intr = (rest[0], rest[1]) if needs_rgb else (None, rest[0])
            out = self._arrays_fn(v, depth, rgb, intr, top_k=top_k)
            return tuple(out[k] for k in exported.OUTPUTS)

        args = [jax.ShapeDtypeStruct((b, h, w), jnp.float32)]
        if needs_rgb:
            args.append(jax.ShapeDtypeStruct((b, h, w, 3), jnp.uint8))
        args.append(jax.ShapeDtypeStruct((b, 4), jnp.float32))
        if variables is None:
            return export.export(jax.jit(functools.partial(fn, self.variables)), platforms=platforms)(*args)
        return export.export(jax.jit(fn), platforms=platforms)(variables, *args)

    def export(self, directory: str | Path, shape: tuple[int, int], *, top_k: int = 5,
               batch: int | None = None, platforms: tuple[str, ...] | None = None) -> Path:
        """Serialise image-to-grasps (preprocessing, network with its weights, decoding) with jax.export.

        ``shape`` = (H, W) of the sensor images; ``batch`` None exports a symbolic batch size;
        ``platforms`` e.g. ("cpu", "cuda") (default: this machine's backend).
        """
        h, w = (int(v) for v in shape)
        if self.for_shape((h, w)) is not self:  # the frame window of this sensor shape
            return self.for_shape((h, w)).export(directory, (h, w), top_k=top_k, batch=batch, platforms=platforms)
        needs_rgb = self.protocol.needs_rgb
        exp = self.exported_program((h, w), top_k=top_k, batch=batch, platforms=platforms)
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "program.bin").write_bytes(exp.serialize())
        meta = {"format": exported.FORMAT, "jax_version": jax.__version__, "shape": [h, w], "batch": batch,
                "top_k": int(top_k), "needs_rgb": needs_rgb, "input": self.protocol.input,
                "model": self.spec["model"], "outputs": list(exported.OUTPUTS),
                "calling_convention_version": exp.calling_convention_version,
                "platforms": list(exp.platforms), "threshold": self.threshold, **self.decoding._asdict(), "tta": self.tta,
                "preprocess": {"image_size": self.protocol.image_size, "crop_size": self.protocol.crop_size,
                               "dataset": self.protocol.dataset, "level_depth": self.protocol.level}}
        (directory / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        shutil.copyfile(exported.__file__, directory / "loader.py")
        return directory
