"""Loading a trained model: the core below the evaluator and the predictor.

A model path is a training workdir (config.json, checkpoints/, best/, and once training ends the
exported model.json + variables/) or an exported or converted model directory (model.json +
variables/, hrg_jax.models.save). ``load_model`` reads either without importing the trainer,
the data pipeline or the simulator: what a model was trained on (input, window, pixel scale) is
the ``preprocess`` record that training writes at its start (WORKDIR/preprocess.json) and
exports in model.json.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax

from hrg_jax import models, shipped
from hrg_jax.config import TrainConfig, load_config

PREPROCESS_FILE = "preprocess.json"  # a workdir's preprocessing record, written when training starts


def write_preprocess(workdir: str | Path, record: dict[str, Any]) -> Path:
    """Write a run's preprocessing record (hrg_jax.data.preprocess.preprocess_spec) atomically."""
    import os

    path = Path(workdir) / PREPROCESS_FILE
    tmp = path.with_name(f".{PREPROCESS_FILE}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


def workdir_preprocess(path: Path, cfg: TrainConfig) -> dict[str, Any] | None:
    """The preprocessing record of a workdir's checkpoints: model.json's (an exported run), else
    the one written when training started; runs made before that record existed get it rebuilt
    from their config and cached built-in data (the one path that imports the data pipeline)."""
    if (path / "model.json").is_file():
        return models.read_spec(path).get("preprocess")
    if (path / PREPROCESS_FILE).is_file():
        return json.loads((path / PREPROCESS_FILE).read_text())
    from hrg_jax.data.preprocess import preprocess_spec
    from hrg_jax.pipeline import config_pixel_scale

    return preprocess_spec(cfg.dataset, cfg.input, cfg.image_size, cfg.crop, cfg.crop_size,
                           config_pixel_scale(cfg, path), cfg.level_depth)


def load_model(path: str | Path, checkpoint: str = "final") -> tuple[dict[str, Any], Any, dict[str, Any], TrainConfig | None]:
    """(spec, module, variables, config or None) of a workdir, an exported model directory or a
    model of hrg_jax.zoo by name.

    checkpoint: "final" (the model exported at the end of training, else the latest
    checkpoint), "latest" (newest checkpoint) or "best" (best validation accuracy; reported as
    such: it is selected on the validation split).
    """
    if checkpoint not in ("final", "latest", "best"):
        raise ValueError(f"checkpoint must be final, latest or best, got {checkpoint!r}")
    path = shipped.resolve(path).resolve()  # a zoo model's name goes wherever a model path does
    cfg = load_config(path) if (path / "config.json").is_file() else None
    if cfg is None or (checkpoint == "final" and (path / "model.json").is_file()):
        spec, module, variables = models.load_variables(path)
        return spec, module, variables, cfg
    import orbax.checkpoint as ocp

    sub = {"best": "best", "latest": "checkpoints", "final": "checkpoints"}[checkpoint]
    mgr = ocp.CheckpointManager(path / sub, item_names=("state", "meta"),
                                options=ocp.CheckpointManagerOptions(read_only=True))
    step = mgr.latest_step() if sub == "checkpoints" else (mgr.best_step() if hasattr(mgr, "best_step") else None)
    if step is None:
        step = mgr.latest_step()
    if step is None:
        raise FileNotFoundError(f"{path / sub}: no checkpoint to evaluate")
    tree = mgr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))["state"]
    mgr.close()
    channels = models.INPUT_CHANNELS[cfg.input]
    module = models.get(cfg.model, input_channels=channels, **cfg.model_kwargs())
    variables = {"params": tree["params"]}
    if jax.tree_util.tree_leaves(tree.get("batch_stats", {})):
        variables["batch_stats"] = tree["batch_stats"]
    spec = {"model": cfg.model, "input_channels": channels, "input": cfg.input,
            "overrides": cfg.model_kwargs(), "width_scale": cfg.width_scale,
            "jaw_ratio": cfg.jaw_ratio, "angle_power": cfg.angle_power, "tta": cfg.tta, "step": int(step),
            "source": f"{sub} checkpoint", "preprocess": workdir_preprocess(path, cfg)}
    return spec, module, variables, cfg
