"""Convert PyTorch weights (state_dict or whole pickled module) to an exported hrg-jax model.

    python -m hrg_jax.convert SRC --model hrgnet_w48 --input rgbd --out DIR

Flax module paths mirror the PyTorch key prefixes (see hrg_jax/models/hrgnet.py), so the
mapping is generic: `a.b.weight` -> params[a.b].kernel (4-D weights transposed
[O,I,kh,kw] -> [kh,kw,I,O]) or params[a.b].scale (BatchNorm), `running_mean/var` ->
batch_stats[a.b].mean/var. torch is not needed.
"""
from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import flax.linen as nn
import numpy as np
from flax import traverse_util

from hrg_jax import torch_pickle
from hrg_jax.data import registry
from hrg_jax.data.preprocess import preprocess_spec
from hrg_jax.models import INPUT_CHANNELS, abstract_variables, get, save
from hrg_jax.runtime import configure_xla, use_compile_cache

IGNORED_SUFFIXES = (".num_batches_tracked",)


def read_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """A flat {key: array} from a torch.save file: a state_dict, a checkpoint dict holding one,
    or a whole pickled nn.Module (its classes are never imported). Strips 'module.' prefixes."""
    obj = torch_pickle.load(path)
    if isinstance(obj, torch_pickle.Placeholder):
        sd = torch_pickle.module_state_dict(obj)
    elif isinstance(obj, dict):
        for key in ("state_dict", "model_state_dict", "model", "net"):
            if key in obj and isinstance(obj[key], (dict, torch_pickle.Placeholder)):
                inner = obj[key]
                obj = torch_pickle.module_state_dict(inner) if isinstance(inner, torch_pickle.Placeholder) else inner
                break
        sd = dict(obj)
    else:
        raise ValueError(f"{path}: expected a state_dict or a pickled nn.Module, got {type(obj).__name__}")
    bad = [k for k, v in sd.items() if not isinstance(v, np.ndarray)]
    if bad:
        raise ValueError(f"{path}: entries that are not tensors: {bad[:10]}")
    return {k.removeprefix("module."): v for k, v in sd.items()}


def infer_overrides(name: str, state_dict: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Config values implied by the weights (HRG-Net: head with or without layer fusion)."""
    w = state_dict.get("last_layer.0.weight")
    if name.startswith("hrgnet") and w is not None and w.ndim == 4:
        first = state_dict.get("transition1.0.0.weight")
        return {"layer_fusion": bool(first is None or w.shape[1] != first.shape[0])}
    return {}


def _expected_keys(abstract: Mapping[str, Any]) -> dict[str, tuple[str, tuple[str, ...], tuple[int, ...]]]:
    """torch key -> (collection, flax path, flax shape) for every variable of a model."""
    out = {}
    leaf_names = {("params", "kernel"): "weight", ("params", "bias"): "bias", ("params", "scale"): "weight",
                  ("batch_stats", "mean"): "running_mean", ("batch_stats", "var"): "running_var"}
    for col in ("params", "batch_stats"):
        for path, leaf in traverse_util.flatten_dict(dict(abstract.get(col, {}))).items():
            tname = leaf_names.get((col, path[-1]))
            if tname is None:
                raise ValueError(f"no PyTorch name for flax variable {col}/{'/'.join(path)}")
            out[".".join(path[:-1]) + "." + tname] = (col, path, tuple(leaf.shape))
    return out


def to_variables(state_dict: Mapping[str, np.ndarray], module: nn.Module, input_channels: int) -> dict[str, Any]:
    """Map a PyTorch state_dict onto `module`'s variables; clear errors for key/shape mismatches."""
    expected = _expected_keys(abstract_variables(module, input_channels))
    given = {k: v for k, v in state_dict.items() if not k.endswith(IGNORED_SUFFIXES)}
    missing = sorted(set(expected) - set(given))
    unexpected = sorted(set(given) - set(expected))
    if missing or unexpected:
        raise ValueError(
            f"state_dict does not match {type(module).__name__}: missing keys {missing[:20]}"
            f"{' ...' if len(missing) > 20 else ''} ({len(missing)}), unexpected keys {unexpected[:20]}"
            f"{' ...' if len(unexpected) > 20 else ''} ({len(unexpected)})"
        )
    flat: dict[str, dict[tuple[str, ...], np.ndarray]] = {"params": {}, "batch_stats": {}}
    for key, (col, path, shape) in expected.items():
        value = np.asarray(given[key], np.float32)
        if value.ndim == 4:  # conv [O,I,kh,kw] and conv-transpose [I,O,kh,kw] -> [kh,kw,.,.]
            value = value.transpose(2, 3, 1, 0)
        if value.shape != shape:
            raise ValueError(f"shape mismatch for {key}: PyTorch {tuple(given[key].shape)} -> {value.shape}, "
                             f"model expects {shape}")
        flat[col][path] = np.ascontiguousarray(value)
    return {col: traverse_util.unflatten_dict(v) for col, v in flat.items() if v}


def convert(src: str | Path, model: str, input_mode: str, out: str | Path,
            overrides: Mapping[str, Any] | None = None, *, dataset: str = "cornell",
            image_size: int | None = None, crop_size: int | None = None) -> Path:
    """Convert a PyTorch weights file to an exported model directory `out`; returns it.

    ``dataset``/``image_size``/``crop_size`` say how the weights were trained (the released
    GG-CNN: Cornell, 300 px at native resolution); they are recorded in model.json as
    ``preprocess`` so evaluation and prediction feed the model inputs at its own scale.
    ``image_size`` None: the public code's size for the model (GG-CNN 300, others 224).
    """
    image_size = default_image_size(model) if image_size is None else int(image_size)
    if input_mode not in INPUT_CHANNELS:
        raise ValueError(f"--input must be one of {sorted(INPUT_CHANNELS)}, got {input_mode!r}")
    channels = INPUT_CHANNELS[input_mode]
    sd = read_state_dict(src)
    overrides = {**infer_overrides(model, sd), **(overrides or {})}
    module = get(model, input_channels=channels, **overrides)
    variables = to_variables(sd, module, channels)
    return save(out, model, channels, variables, input_mode=input_mode, overrides=overrides,
                extra={"source": f"converted from PyTorch {Path(src).name}", "image_size": int(image_size),
                       "preprocess": preprocess_spec(dataset, input_mode, image_size, "center", crop_size)})


def default_image_size(model: str) -> int:
    """The input size the public code trains a model at: GG-CNN 300 px, GR-ConvNet/HRG-Net 224."""
    return 300 if model.startswith("ggcnn") else 224


def _parse_override(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"override {text!r} is not KEY=VALUE")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def main(argv: list[str] | None = None) -> None:
    """CLI entry point."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    use_compile_cache()  # a second call loads its programs instead of compiling them
    p = argparse.ArgumentParser(prog="python -m hrg_jax.convert", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", type=Path, help="PyTorch .pt/.pth: a state_dict or torch.save(net)")
    p.add_argument("--model", required=True, help="registered model name, e.g. hrgnet_w48, ggcnn")
    p.add_argument("--input", required=True, choices=sorted(INPUT_CHANNELS), help="input modality")
    p.add_argument("--out", required=True, type=Path, help="output model directory")
    p.add_argument("--set", dest="overrides", action="append", type=_parse_override, default=[],
                   metavar="KEY=VALUE", help="config override (JSON value), e.g. layer_fusion=false")
    p.add_argument("--dataset", choices=registry.names(), default="cornell",
                   help="what the weights were trained on, which sets the input protocol (default: cornell)")
    p.add_argument("--image-size", type=int, default=None,
                   help="the network input size the weights were trained at (default: GG-CNN 300, others 224)")
    p.add_argument("--crop-size", type=int, default=None,
                   help="source-pixel window, resized to --image-size (default: the dataset's protocol)")
    args = p.parse_args(argv)
    out = convert(args.src, args.model, args.input, args.out, dict(args.overrides), dataset=args.dataset,
                  image_size=args.image_size, crop_size=args.crop_size)
    pre = json.loads((out / "model.json").read_text())["preprocess"]
    window = f"{pre['crop_size']} px window" if pre["crop_size"] else "whole image"
    print(f"wrote {out} ({args.model}, input {args.input}; trained on {args.dataset}: {window} -> "
          f"{pre['image_size']} px)")


if __name__ == "__main__":
    main()
