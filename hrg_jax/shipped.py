"""The index of the trained models that ship with the package (hrg_jax/zoo/), by name
(docs/ZOO.md).

Each model is a folder ``hrg_jax/zoo/NAME/``: ``model.json`` (the exported-model spec, with its
preprocessing record), ``weights.npz`` (parameters stored in float16, batch statistics in
float32; computed in float32) and ``card.json`` (the command and commit that made it, the
data's identity, the CPU, the weights' sha256 and the figures measured on these weights, each
with its command). A name goes wherever a model path goes: ``resolve`` maps it to its folder.
This module imports nothing of the project: it sits below the model loader, which resolves
names through it; ``python -m hrg_jax.zoo`` lists, adds and scores the models.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

ZOO_DIR = Path(__file__).resolve().parent / "zoo"
WEIGHTS = "weights.npz"
CARD = "card.json"


def names() -> list[str]:
    """The shipped models' names."""
    return sorted(p.parent.name for p in ZOO_DIR.glob(f"*/{CARD}"))


def card(name: str) -> dict[str, Any]:
    """A shipped model's card (command, commit, data, CPU, sha256, figures)."""
    return json.loads((model_dir(name) / CARD).read_text())


def model_dir(name: str) -> Path:
    """The folder of a shipped model; a clear error naming the models when there is none."""
    if name not in names():
        raise FileNotFoundError(f"{name!r} is not a model of hrg_jax.zoo (models: {', '.join(names()) or 'none'}); "
                                "python -m hrg_jax.zoo lists them with their figures")
    return ZOO_DIR / name


def resolve(path_or_name: str | Path) -> Path:
    """A model path as given when it exists, else the zoo model of that name. Neither: an error
    that names the zoo's models."""
    path = Path(path_or_name)
    if path.exists():
        return path
    if str(path_or_name) in names():
        return ZOO_DIR / str(path_or_name)
    raise FileNotFoundError(f"{path_or_name}: no such model directory or workdir, and no model of that name in "
                            f"hrg_jax.zoo (models: {', '.join(names()) or 'none'})")


def sha256(path: str | Path) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check(name: str) -> dict[str, Any]:
    """The card of a shipped model after checking its weights against the recorded sha256."""
    info = card(name)
    got = sha256(model_dir(name) / WEIGHTS)
    if got != info["weights"]["sha256"]:
        raise ValueError(f"hrg_jax/zoo/{name}/{WEIGHTS}: sha256 {got} is not the card's {info['weights']['sha256']}")
    return info
