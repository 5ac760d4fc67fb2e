"""Trained models that ship with the package: one folder per model (docs/ZOO.md). The index is
hrg_jax.shipped; the command line ``python -m hrg_jax.zoo`` lists, adds and scores them."""
