"""Train a grasp network: `python train.py --preset quick` (see `--help`)."""
import os

import jax

from hrg_jax.config import parse_args
from hrg_jax.train import train

if __name__ == "__main__":
    cfg = parse_args()
    if os.environ.get("HRG_DISTRIBUTED") == "1":  # multi-host: see README, "Several devices and hosts"
        jax.distributed.initialize()
    train(cfg)
