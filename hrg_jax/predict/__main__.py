"""``python -m hrg_jax.predict``: see hrg_jax/predict/cli.py and docs/PREDICT.md."""
from hrg_jax.predict.cli import main

if __name__ == "__main__":
    main()
