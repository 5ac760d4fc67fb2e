"""`python -m hrg_jax.models`: the table of registered models and their parameter counts."""
from __future__ import annotations

import argparse

from hrg_jax.models import INPUT_CHANNELS, names, param_count
from hrg_jax.runtime import configure_xla


def main(argv: list[str] | None = None) -> None:
    """Print each registered model's learnable parameters for depth, RGB and RGB-D inputs."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    parser = argparse.ArgumentParser(prog="python -m hrg_jax.models", description=__doc__)
    parser.add_argument("--models", nargs="*", default=None, help="subset of registered names")
    args = parser.parse_args(argv)
    print(f"{'model':<22}" + "".join(f"{m:>14}" for m in INPUT_CHANNELS))
    for name in args.models or [n for n in names() if n != "ensemble"]:  # an ensemble's count is its members'
        counts = [param_count(name, input_channels=c) for c in INPUT_CHANNELS.values()]
        print(f"{name:<22}" + "".join(f"{n:>14,}" for n in counts))
    fused = param_count("hrgnet_w48", 4, layer_fusion=False)
    print(f"{'hrgnet_w48 (no fusion)':<22}{'':>14}{'':>14}{fused:>14,}")


if __name__ == "__main__":
    main()
