"""Grasp results, input checks and the loader of an exported image-to-grasps program.

Self-contained on purpose (numpy, jax and the standard library only): `GraspPredictor.export`
copies this file into the export folder as ``loader.py``, so an exported program runs with
jax alone, without hrg-jax's model code. docs/PREDICT.md describes the fields and frames.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

FORMAT = "hrg-jax-grasps-export/1"
OUTPUTS = ("rects", "quality", "valid", "centre", "approach", "opening_axis", "yaw", "opening_m", "jaw_m")


@dataclass(frozen=True)
class CameraGrasp:
    """A grasp in the OpenCV camera frame (x right, y down, z forward; metres, radians)."""

    centre: tuple[float, float, float]
    approach: tuple[float, float, float]
    opening_axis: tuple[float, float, float]
    yaw: float
    opening_m: float
    jaw_m: float


@dataclass(frozen=True)
class Grasp:
    """One ranked grasp: rectangle in the input image's pixels, quality, camera-frame pose."""

    row: float
    col: float
    angle: float
    opening: float
    jaw: float
    quality: float
    camera: CameraGrasp | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (docs/PREDICT.md)."""
        return asdict(self)


def check_depth(depth: Any, name: str = "depth") -> np.ndarray:
    """float32 depth [B,H,W] (metres, holes 0 or NaN) from [H,W] or [B,H,W]; clear errors."""
    a = np.asarray(depth)
    if a.dtype.kind != "f":
        hint = " (millimetres? divide by 1000)" if a.dtype.kind in "ui" else ""
        raise TypeError(f"{name}: expected float depth in metres, got dtype {a.dtype}{hint}")
    if a.ndim not in (2, 3):
        raise ValueError(f"{name}: expected shape [H, W] or [B, H, W], got {a.shape}")
    a = a[None] if a.ndim == 2 else a
    if a.size == 0 or min(a.shape) == 0:
        raise ValueError(f"{name}: empty image, shape {a.shape}")
    valid = (np.isfinite(a) & (a > 0)).reshape(a.shape[0], -1).any(axis=1)
    if not valid.all():
        raise ValueError(f"{name}: image(s) {np.flatnonzero(~valid).tolist()} have no valid depth "
                         "(every pixel is a hole: 0, negative or NaN)")
    return a.astype(np.float32, copy=False)


def check_rgb(rgb: Any, shape: tuple[int, int, int], name: str = "rgb") -> np.ndarray:
    """uint8 RGB [B,H,W,3] matching depth's [B,H,W]; clear errors."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8:
        raise TypeError(f"{name}: expected uint8 RGB (0-255), got dtype {a.dtype}")
    if a.ndim == 3:
        a = a[None]
    if a.ndim != 4 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape [H, W, 3] or [B, H, W, 3], got {np.asarray(rgb).shape}")
    if a.shape[:3] != tuple(shape):
        raise ValueError(f"{name}: RGB is {a.shape[:3]} (B, H, W) but depth is {tuple(shape)}; "
                         "give registered images of the same size")
    return a


def check_intrinsics(intrinsics: Any, batch: int) -> np.ndarray:
    """(fx, fy, cx, cy) per image -> float32 [B,4]; None -> NaN (no camera frame); clear errors."""
    if intrinsics is None:
        return np.full((batch, 4), np.nan, np.float32)
    if all(hasattr(intrinsics, k) for k in ("fx", "fy", "cx", "cy")):  # hrg_jax.world.camera.CameraIntrinsics
        # its cx, cy are continuous coordinates (pixel centres at +0.5): shift to pixel-index units
        intrinsics = (intrinsics.fx, intrinsics.fy, intrinsics.cx - 0.5, intrinsics.cy - 0.5)
    a = np.asarray(intrinsics, np.float64)
    if a.ndim == 1:
        a = np.broadcast_to(a, (batch, a.shape[0]))
    if a.ndim != 2 or a.shape != (batch, 4):
        raise ValueError(f"intrinsics: expected 4 values fx, fy, cx, cy (or [B, 4]), got shape "
                         f"{np.asarray(intrinsics).shape}")
    if not (np.isfinite(a).all() and (a[:, :2] > 0).all()):
        raise ValueError(f"intrinsics: fx, fy must be positive and all values finite, got {a.tolist()}")
    return a.astype(np.float32)


def reads_depth(input_mode: str) -> bool:
    """Whether a model of input ``input_mode`` (d, rgb, rgbd) reads the depth channel."""
    return input_mode in ("d", "rgbd")


def reads_rgb(input_mode: str) -> bool:
    """Whether a model of input ``input_mode`` (d, rgb, rgbd) reads RGB channels."""
    return input_mode in ("rgb", "rgbd")


def check_inputs(depth: Any, rgb: Any, intrinsics: Any, input_mode: str) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Checked batched (depth [B,H,W], rgb [B,H,W,3] or None, intrinsics [B,4]) for a model of
    input ``input_mode`` (d, rgb, rgbd): an RGB model gets a unit depth of the RGB's shape (unread,
    no camera frame); clear errors."""
    needs_depth, needs_rgb = reads_depth(input_mode), reads_rgb(input_mode)
    if depth is None:
        if needs_depth or intrinsics is not None:
            raise ValueError(f"depth is required (model input {input_mode!r}"
                             f"{', intrinsics given' if intrinsics is not None else ''})")
        depth = np.ones(np.asarray(rgb).shape[:-1], np.float32)
    d = check_depth(depth)
    if needs_rgb and rgb is None:
        raise ValueError(f"the model reads RGB (input {input_mode!r}): give rgb (uint8 [H, W, 3])")
    c = check_rgb(rgb, d.shape) if rgb is not None else None
    return d, (c if needs_rgb else None), check_intrinsics(intrinsics, d.shape[0])


def grasps_from_arrays(out: dict[str, np.ndarray], b: int, has_camera: bool) -> list[Grasp]:
    """Image b's ranked grasps from the batched output arrays (invalid slots dropped)."""
    grasps = []
    for k in np.flatnonzero(np.asarray(out["valid"][b])):
        row, col, angle, length, jaw = (float(v) for v in out["rects"][b, k])
        cg = None
        if has_camera and math.isfinite(float(out["centre"][b, k, 2])):
            vec = lambda n: tuple(float(v) for v in out[n][b, k])
            cg = CameraGrasp(vec("centre"), vec("approach"), vec("opening_axis"), float(out["yaw"][b, k]),
                             float(out["opening_m"][b, k]), float(out["jaw_m"][b, k]))
        grasps.append(Grasp(row, col, angle, length, jaw, float(out["quality"][b, k]), cg))
    return grasps


def results(out: dict[str, np.ndarray], batched: bool, has_camera: bool) -> list[Grasp] | list[list[Grasp]]:
    """Per image lists of Grasp (a single list for an unbatched input)."""
    per = [grasps_from_arrays(out, b, has_camera) for b in range(np.asarray(out["valid"]).shape[0])]
    return per if batched else per[0]


class ExportedPredictor:
    """An exported image-to-grasps program: ``predictor(depth, rgb=None, intrinsics=None)``."""

    def __init__(self, directory: str | Path) -> None:
        import jax
        from jax import export

        directory = Path(directory)
        meta_path = directory / "meta.json"
        if not meta_path.is_file():
            raise FileNotFoundError(f"{meta_path} not found: not an exported grasp program "
                                    "(written by GraspPredictor.export / python -m hrg_jax.predict --export)")
        self.meta = json.loads(meta_path.read_text())
        if self.meta.get("format") != FORMAT:
            raise ValueError(f"{meta_path}: format {self.meta.get('format')!r}, this loader reads {FORMAT!r}")
        self.shape = tuple(self.meta["shape"])
        self.needs_rgb = bool(self.meta["needs_rgb"])
        try:
            self._exp = export.deserialize(bytearray((directory / "program.bin").read_bytes()))
        except Exception as e:  # an older/newer jax may not read the serialisation
            raise RuntimeError(f"{directory}: cannot deserialise the program (exported with jax "
                               f"{self.meta.get('jax_version')}, this is jax {jax.__version__}): {e}") from e
        backend = jax.default_backend()
        plats = [p.lower() for p in self._exp.platforms]
        if not any(p == backend or (backend == "gpu" and p in ("cuda", "rocm")) for p in plats):
            raise RuntimeError(f"{directory}: exported for {plats}, this jax runs on {backend!r}; "
                               "export again with platforms including it")
        self._call = jax.jit(self._exp.call)

    def arrays(self, depth: Any, rgb: Any = None, intrinsics: Any = None) -> dict[str, np.ndarray]:
        """Batched output arrays (OUTPUTS) of checked inputs."""
        d = check_depth(depth)
        if d.shape[1:] != self.shape:
            raise ValueError(f"depth: this program was exported for {self.shape[0]}x{self.shape[1]} images "
                             f"(H x W), got {d.shape[1]}x{d.shape[2]}; export again for this shape")
        batch = self.meta.get("batch")
        if batch is not None and d.shape[0] != batch:
            raise ValueError(f"depth: this program was exported for batch {batch}, got {d.shape[0]}")
        args = [d]
        if self.needs_rgb:
            if rgb is None:
                raise ValueError(f"the model reads RGB (input {self.meta['input']!r}): give rgb")
            args.append(check_rgb(rgb, d.shape))
        args.append(check_intrinsics(intrinsics, d.shape[0]))
        return {k: np.asarray(v) for k, v in zip(OUTPUTS, self._call(*args))}

    def __call__(self, depth: Any, rgb: Any = None, intrinsics: Any = None) -> list[Grasp] | list[list[Grasp]]:
        """Ranked grasps of one image [H,W] (a list) or a batch [B,H,W] (a list of lists)."""
        out = self.arrays(depth, rgb, intrinsics)
        return results(out, np.ndim(depth) == 3, intrinsics is not None)


def load(directory: str | Path) -> ExportedPredictor:
    """Load an exported grasp program (checks format, jax version, input shape)."""
    return ExportedPredictor(directory)


def describe(directory: str | Path) -> str:
    """One line about an exported program: model, shape, batch, top_k, jax version."""
    m = json.loads((Path(directory) / "meta.json").read_text())
    return (f"{m['model']} ({m['input']}) for {m['shape'][0]}x{m['shape'][1]} images, batch "
            f"{m['batch'] or 'any'}, top {m['top_k']}, jax {m['jax_version']}")


def read_depth_file(path: str) -> np.ndarray:
    """Depth in metres from .npy (numpy alone) or a float TIFF (needs OpenCV)."""
    if path.endswith(".npy"):
        return np.load(path)
    try:
        import cv2
    except ImportError:
        raise SystemExit(f"{path}: give depth as .npy (reading images needs opencv-python)") from None
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SystemExit(f"{path}: unreadable depth image (expected a float32 TIFF or .npy, metres)")
    return img


def main(argv: Sequence[str] | None = None) -> None:
    """``python loader.py DIR depth.npy|depth.tiff``: print the grasps of one depth image (metres)."""
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2:
        raise SystemExit("usage: python loader.py EXPORTED_DIR depth.npy|depth.tiff")
    pred = load(args[0])
    print(describe(args[0]))
    for g in pred(read_depth_file(args[1])):
        print(json.dumps(g.to_dict()))


if __name__ == "__main__":
    main()
