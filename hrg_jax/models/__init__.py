"""Grasp models by name, and the exported-model checkpoint format.

Exported model directory (written by `save`, by `python -m hrg_jax.convert` and by training's
export): DIR/model.json with keys "model", "input_channels", "input", "overrides",
"width_scale", "jaw_ratio", "source" (plus any extras), and DIR/variables/, an orbax checkpoint of
{"params", "batch_stats"}. `load(DIR)` reads it back as a jitted predictor.
"""
from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from hrg_jax import shipped
from hrg_jax.grasp import ANGLE_POWER, JAW_RATIO, WIDTH_SCALE  # width map = opening px / 150 (docs/FACTS.md §1), recorded in model.json
from hrg_jax.inputs import INPUT_MODES
from hrg_jax.models import ensemble, fcn, ggcnn, grconvnet, hrgnet, unet  # noqa: F401  (register models)
from hrg_jax.runtime import enable_onednn
from hrg_jax.models.layers import zero_heads
from hrg_jax.models.registry import abstract_variables, count, get, multiply_adds, names, param_count, register

__all__ = ["get", "names", "param_count", "multiply_adds", "zero_heads", "register", "save", "load", "load_variables", "Predictor", "prepare_inference", "inference_model", "PRECISIONS",
           "INPUT_CHANNELS", "WIDTH_SCALE"]

# Input modes and their channel counts (channel order depth, R, G, B for rgbd): the data
# pipeline's table, so a model and its inputs cannot disagree.
INPUT_CHANNELS = INPUT_MODES


def save(
    directory: str | Path,
    name: str,
    input_channels: int,
    variables: Mapping[str, Any],
    *,
    input_mode: str,
    overrides: Mapping[str, Any] | None = None,
    width_scale: float = WIDTH_SCALE,
    jaw_ratio: float = JAW_RATIO,
    angle_power: float = ANGLE_POWER,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write model.json and the orbax variables of a model to `directory`; returns it."""
    import orbax.checkpoint as ocp

    directory = Path(directory).resolve()
    overrides = dict(overrides or {})
    module = get(name, input_channels=input_channels, **overrides)  # validates name and overrides
    expected = jax.tree_util.tree_map(lambda a: a.shape, abstract_variables(module, input_channels))
    got = jax.tree_util.tree_map(lambda a: tuple(a.shape), dict(variables))
    if expected != got:
        raise ValueError(f"save: variables do not match model {name!r} with overrides {overrides}")
    if input_mode not in INPUT_CHANNELS or INPUT_CHANNELS[input_mode] != input_channels:
        raise ValueError(f"save: input mode {input_mode!r} does not have {input_channels} channels")
    spec = {"model": name, "input_channels": input_channels, "input": input_mode,
            "overrides": overrides, "width_scale": float(width_scale),
            "jaw_ratio": float(jaw_ratio), "angle_power": float(angle_power), "source": ""}
    spec.update(extra or {})
    directory.mkdir(parents=True, exist_ok=True)
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(directory / "variables", dict(variables), force=True)
    ckpt.wait_until_finished()
    (directory / "model.json").write_text(json.dumps(spec, indent=2, sort_keys=True) + "\n")
    return directory


def prepare_inference(module: nn.Module, variables: Mapping[str, Any], image_size: int = 64) -> dict[str, Any]:
    """`variables` plus the "packed" collection: every convolution's kernel laid out as the
    matrix it multiplies by and cast to the model's compute dtype, once, so an evaluation-mode
    `module.apply` does not repack the float32 kernels on every call (docs/PERFORMANCE.md).
    The outputs are the same bits as without it. `image_size` only has to be one the model
    accepts: packing depends on the kernels alone."""
    variables = {k: v for k, v in variables.items() if k != "packed"}
    x = jnp.zeros((1, image_size, image_size, module.input_channels), jnp.float32)
    _, packed = jax.jit(lambda v, x: module.apply(v, x, train=False, mutable=["packed"]))(variables, x)
    return {**variables, **packed}


# Network compute dtypes for inference; parameters stay float32 on disk (docs/PERFORMANCE.md).
PRECISIONS = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def inference_model(spec: Mapping[str, Any], module: nn.Module, variables: Mapping[str, Any],
                    precision: str = "float32", image_size: int = 64) -> tuple[nn.Module, dict[str, Any]]:
    """(module, variables) ready for evaluation-mode calls at `precision`: the module rebuilt
    with that compute dtype, the kernels packed once (`prepare_inference`). bfloat16 is several
    times faster on CPUs with AMX; its accuracy against float32 is in docs/PERFORMANCE.md.
    float32 keeps the variables as they are: its packed kernels are the stored ones (XLA's
    convolution takes them as they are), so packing would only copy them, at the cost of
    tracing the whole network once more at start-up; the outputs are the same bits."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
    if precision == "float32":
        return module, dict(variables)
    enable_onednn()  # warns when too late for this process
    overrides = {**spec.get("overrides", {}), "dtype": PRECISIONS[precision]}
    module = get(spec["model"], input_channels=spec["input_channels"], **overrides)
    return module, prepare_inference(module, variables, image_size)


def _flat(tree: Mapping[str, Any]) -> dict[str, Any]:
    """'/'-joined key paths -> leaves of a nested dict of arrays."""
    leaves = jax.tree_util.tree_flatten_with_path(dict(tree))[0]
    return {"/".join(str(getattr(k, "key", k)) for k in kp): leaf for kp, leaf in leaves}


# Storage of a weights.npz (the zoo's format, hrg_jax.zoo): parameters in float16, the rest
# (BatchNorm statistics) in float32; every array is computed in float32 after loading.
WEIGHT_STORAGE = {"params": np.float16, "batch_stats": np.float32}


def write_weights(path: str | Path, variables: Mapping[str, Any]) -> dict[str, str]:
    """Write ``variables`` as one compressed npz (WEIGHT_STORAGE per collection); returns the
    storage per collection. Refuses a parameter that float16 cannot hold."""
    arrays = {}
    for key, leaf in _flat(variables).items():
        dtype = WEIGHT_STORAGE.get(key.split("/")[0], np.float32)
        a = np.asarray(leaf, np.float32)
        if dtype == np.float16 and np.abs(a).max(initial=0.0) > np.finfo(np.float16).max:
            raise ValueError(f"{key}: values up to {np.abs(a).max():.3g} do not fit float16")
        arrays[key] = a.astype(dtype)
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)
    return {k: np.dtype(v).name for k, v in WEIGHT_STORAGE.items()}


def read_weights(path: str | Path, target: Mapping[str, Any]) -> dict[str, Any]:
    """Variables shaped like ``target`` (abstract arrays) from a weights.npz, cast to the
    target's dtypes; a clear error naming the first missing, extra or misshapen array."""
    with np.load(path) as z:
        stored = {k: z[k] for k in z.files}
    want = _flat(target)
    missing, extra = sorted(set(want) - set(stored)), sorted(set(stored) - set(want))
    if missing or extra:
        raise ValueError(f"{path}: arrays do not match the model (missing {missing[:3]}, unexpected {extra[:3]})")
    for key, t in want.items():
        if tuple(stored[key].shape) != tuple(t.shape):
            raise ValueError(f"{path}: {key} has shape {stored[key].shape}, the model expects {tuple(t.shape)}")
    leaves, treedef = jax.tree_util.tree_flatten(dict(target))
    keys = list(want)  # the same flattening order as `leaves`
    return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(stored[k], t.dtype) for k, t in zip(keys, leaves)])


def read_spec(directory: str | Path) -> dict[str, Any]:
    """The model.json of an exported model directory (or a zoo model's name), with a clear
    error when absent."""
    path = shipped.resolve(directory) / "model.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: load() expects an exported model directory (model.json + variables/), "
            "as written by hrg_jax.models.save, python -m hrg_jax.convert or training's export"
        )
    spec = json.loads(path.read_text())
    missing = {"model", "input_channels", "overrides"} - set(spec)
    if missing:
        raise ValueError(f"{path}: missing keys {sorted(missing)}")
    return spec


def load_variables(directory: str | Path) -> tuple[dict[str, Any], nn.Module, dict[str, Any]]:
    """(spec, module, variables) of an exported model directory or a zoo model's name (the extension point for other
    directory layouts: anything that yields the same triple can feed `Predictor`)."""
    import orbax.checkpoint as ocp

    directory = shipped.resolve(directory).resolve()
    spec = read_spec(directory)
    module = get(spec["model"], input_channels=spec["input_channels"], **spec["overrides"])
    target = abstract_variables(module, spec["input_channels"])
    if (directory / shipped.WEIGHTS).is_file():  # a zoo model (or any folder in its format)
        return spec, module, dict(read_weights(directory / shipped.WEIGHTS, target))
    variables = ocp.StandardCheckpointer().restore(directory / "variables", target)
    return spec, module, dict(variables)


class Predictor:
    """Jitted evaluation-mode `predict(images_nhwc) -> {pos, cos, sin, width}` (raw outputs)."""

    def __init__(self, module: nn.Module, variables: Mapping[str, Any], spec: Mapping[str, Any]) -> None:
        self.module, self.variables, self.spec = module, dict(variables), dict(spec)
        self._apply = jax.jit(lambda v, x: module.apply(v, x, train=False))

    def __call__(self, images: Any) -> dict[str, jax.Array]:
        """Predict the four maps for a batch of NHWC float images."""
        x = jnp.asarray(images, jnp.float32)
        if x.ndim == 3:
            raise ValueError(f"predict: expected NHWC with a batch axis, got shape {x.shape}")
        return self._apply(self.variables, x)

    @property
    def num_params(self) -> int:
        """Learnable parameters."""
        return count(self.variables["params"])


def load(directory: str | Path) -> Predictor:
    """Load an exported model directory as a jitted `Predictor`."""
    spec, module, variables = load_variables(directory)
    return Predictor(module, variables, spec)
