"""Trained models that ship with the package: one folder per model (docs/ZOO.md); the index is
hrg_jax.shipped, the command line ``python -m hrg_jax.zoo``."""
from hrg_jax.shipped import CARD, WEIGHTS, ZOO_DIR, card, check, model_dir, names, resolve, sha256  # noqa: F401
