"""Evaluate a workdir or converted model: `python evaluate.py WORKDIR [--figures 8]` (see `--help`)."""
from hrg_jax.evaluate import main

if __name__ == "__main__":
    main()
