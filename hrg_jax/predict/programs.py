"""The prediction command line's cache of image-to-grasps programs (docs/ZOO.md "Start-up").

Tracing HRG-Net in flax costs seconds on every call of ``python -m hrg_jax.predict``, although the
network answers in milliseconds. The first call for a model and image shape keeps its whole
image-to-grasps function (preprocessing, network, decoding) as a serialised ``jax.export``
program with the weights beside it; later calls load that program with jax alone: no flax, no
model code, no tracing. The weights are an argument of the program, not constants folded into
it: so the cached program gives the traced predictor's bits (tests/test_predict_cache.py).

An entry is keyed by the sha256 of everything that makes its bits: the model's files, the
package's source, the settings (shape, window, precision, threshold, top k), jax's and jaxlib's
versions, the backend and the XLA flags. Any change is a new entry, never a stale answer.
The folder: HRG_JAX_PROGRAM_CACHE, else beside the compilation cache
($XDG_CACHE_HOME or ~/.cache)/hrg-jax/programs; HRG_JAX_COMPILE_CACHE=0 turns both off.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from hrg_jax import shipped
from hrg_jax.digest import source_digest, update_files
from hrg_jax.runtime import default_cache_dir

FORMAT = "hrg-jax-program-cache/1"


def cache_root() -> Path | None:
    """The programs' folder, or None when caching is off (HRG_JAX_COMPILE_CACHE=0)."""
    if os.environ.get("HRG_JAX_COMPILE_CACHE") == "0":
        return None
    folder = os.environ.get("HRG_JAX_PROGRAM_CACHE")
    return Path(folder) if folder else default_cache_dir().parent / "programs"


def model_files(path: Path, checkpoint: str) -> list[Path]:
    """The files ``hrg_jax.loading.load_model(path, checkpoint)`` reads its model from."""
    exported = (path / "model.json").is_file() and (checkpoint == "final" or not (path / "config.json").is_file())
    if exported:
        tops, subs = ["model.json", shipped.WEIGHTS], ["variables"]
    else:
        tops, subs = ["config.json", "preprocess.json"], ["best" if checkpoint == "best" else "checkpoints"]
    files = [path / t for t in tops if (path / t).is_file()]
    for s in subs:
        files += [f for f in (path / s).rglob("*") if f.is_file()]
    return files


def key(model: str | Path, checkpoint: str, settings: dict[str, Any]) -> str:
    """The entry's name: sha256 of the model's files, the package's source, ``settings``, the
    jax and jaxlib versions, the backend and the XLA flags."""
    import jax
    import jaxlib

    path = shipped.resolve(model).resolve()
    h = hashlib.sha256(FORMAT.encode())
    update_files(h, path, model_files(path, checkpoint))
    env = {"source": source_digest(), "settings": settings, "checkpoint": checkpoint, "jax": jax.__version__, "jaxlib": jaxlib.__version__,
           "backend": jax.default_backend(), "xla_flags": os.environ.get("XLA_FLAGS", "")}
    h.update(json.dumps(env, sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def _flatten(tree: Any, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    if isinstance(tree, dict) or hasattr(tree, "items"):
        out = []
        for k in sorted(tree):
            if not isinstance(k, str):
                raise TypeError(f"variables: key {k!r} at {'/'.join(prefix)} is not a string")
            out += _flatten(tree[k], prefix + (k,))
        return out
    return [(prefix, tree)]


def _unflatten(leaves: list[tuple[tuple[str, ...], Any]]) -> dict[str, Any]:
    root: dict[str, Any] = {}
    for path, value in leaves:
        node = root
        for k in path[:-1]:
            node = node.setdefault(k, {})
        node[path[-1]] = value
    return root


def _dtype(name: str) -> np.dtype:
    try:
        return np.dtype(name)
    except TypeError:  # bfloat16 and other ml_dtypes (installed with jax)
        import ml_dtypes

        return np.dtype(getattr(ml_dtypes, name))


def store(predictor: Any, directory: Path, shape: tuple[int, int], top_k: int, report: dict[str, Any]) -> Path:
    """Export ``predictor`` (a GraspPredictor, already for images of ``shape``) as a batch-1
    program taking its weights as an argument, with the weights and ``report`` (the fields the
    command line prints about the model) beside it; written atomically."""
    import jax

    leaves = _flatten(predictor.variables)
    # the weights as the plain nested dicts CachedProgram rebuilds: the program's argument
    shapes = _unflatten([(p, jax.ShapeDtypeStruct(np.shape(v), v.dtype)) for p, v in leaves])
    program = predictor.exported_program(shape, top_k=top_k, batch=1, variables=shapes)
    h, w = shape
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = directory.with_name(f".{directory.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    (tmp / "program.bin").write_bytes(program.serialize())
    arrays = {f"a{i}": np.ascontiguousarray(np.asarray(v)).view(np.uint8).reshape(-1) for i, (_, v) in enumerate(leaves)}
    np.savez(tmp / "variables.npz", **arrays)
    meta = {"format": FORMAT, "shape": [h, w], "top_k": int(top_k), "needs_rgb": predictor.protocol.needs_rgb,
            "report": report,
            "leaves": [{"path": list(p), "dtype": np.asarray(v).dtype.name, "shape": list(np.shape(v))}
                       for p, v in leaves]}
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    if directory.exists():  # an entry that did not load (damaged): replaced
        shutil.rmtree(directory, ignore_errors=True)
    try:
        os.replace(tmp, directory)
    except OSError:  # another process kept the same entry first
        shutil.rmtree(tmp, ignore_errors=True)
    return directory


class CachedProgram:
    """A kept image-to-grasps program: ``arrays(depth, rgb, intrinsics)`` -> the outputs of
    ``GraspPredictor.arrays`` (exported.OUTPUTS) for one image of the recorded shape."""

    def __init__(self, directory: Path) -> None:
        import jax
        from jax import export

        self.meta = json.loads((directory / "meta.json").read_text())
        if self.meta.get("format") != FORMAT:
            raise ValueError(f"{directory}: format {self.meta.get('format')!r}, expected {FORMAT!r}")
        self.shape = tuple(self.meta["shape"])
        with np.load(directory / "variables.npz") as z:
            leaves = [(tuple(m["path"]), z[f"a{i}"].view(_dtype(m["dtype"])).reshape(m["shape"]))
                      for i, m in enumerate(self.meta["leaves"])]
        self.variables = _unflatten(leaves)
        self._call = jax.jit(export.deserialize(bytearray((directory / "program.bin").read_bytes())).call)

    def arrays(self, depth: np.ndarray, rgb: np.ndarray | None, intrinsics: np.ndarray) -> dict[str, np.ndarray]:
        """Outputs for checked inputs (depth [1,H,W] float32, rgb [1,H,W,3] uint8, intrinsics [1,4])."""
        from hrg_jax.predict import exported

        args = [self.variables, depth] + ([rgb] if self.meta["needs_rgb"] else []) + [intrinsics]
        return {k: np.asarray(v) for k, v in zip(exported.OUTPUTS, self._call(*args))}


def load(directory: Path) -> CachedProgram | None:
    """The kept program in ``directory``, or None when there is none (or it cannot be read)."""
    if not (directory / "meta.json").is_file():
        return None
    try:
        return CachedProgram(directory)
    except Exception:  # a damaged or foreign entry: the caller traces afresh and replaces it
        return None
