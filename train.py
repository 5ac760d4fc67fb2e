"""Train a grasp network: `python train.py --preset quick` (see `--help`)."""
from hrg_jax.config import parse_args
from hrg_jax.train import train

if __name__ == "__main__":
    train(parse_args())
