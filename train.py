"""Train a grasp network: `python train.py --preset quick` (see `--help`)."""
from hrg_jax.train import main

if __name__ == "__main__":
    main()
