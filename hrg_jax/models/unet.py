"""U-Net baseline of the paper's ablation (docs/FACTS.md §5); names follow the authors' PyTorch
U-Net (downs.i.conv.k, bottleneck, ups.2i transposed conv, ups.2i+1 double conv)."""
from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from hrg_jax.models.layers import BatchNorm, ConvTranspose, Dtype, check_input, conv, heads
from hrg_jax.models.registry import make_config, register

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class UNetConfig:
    """Encoder widths; the bottleneck doubles the last one."""

    features: tuple[int, ...] = (64, 128, 256, 512)
    dtype: Dtype | None = None


class DoubleConv(nn.Module):
    """(3x3 conv, no bias) + BN + ReLU, twice; PyTorch Sequential indices 0,1 and 3,4."""

    features: int
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array, train: bool) -> Array:
        for i in (0, 3):
            x = conv(self.features, 3, bias=False, name=f"conv.{i}", dtype=self.dtype)(x)
            x = nn.relu(BatchNorm(name=f"conv.{i + 1}", dtype=self.dtype)(x, train))
        return x


class UNet(nn.Module):
    """U-Net: double convs, 2x2 max-pool, 2x2 transposed-conv up, skip concatenation, 1x1 heads."""

    input_channels: int
    config: UNetConfig = UNetConfig()

    @nn.compact
    def __call__(self, x: Array, train: bool = False) -> dict[str, Array]:
        check_input(x, self.input_channels, "unet")
        feats, d = self.config.features, self.config.dtype
        skips = []
        for i, f in enumerate(feats):
            x = DoubleConv(f, dtype=d, name=f"downs.{i}")(x, train)
            skips.append(x)
            x = nn.max_pool(x, (2, 2), (2, 2))
        x = DoubleConv(2 * feats[-1], dtype=d, name="bottleneck")(x, train)
        for k, f in enumerate(reversed(feats)):
            x = ConvTranspose(f, 2, 2, dtype=d, name=f"ups.{2 * k}")(x)
            skip = skips[-1 - k]
            dh, dw = skip.shape[1] - x.shape[1], skip.shape[2] - x.shape[2]
            if dh or dw:  # odd sizes: zero-pad centred, as the PyTorch U-Net does
                x = jnp.pad(x, ((0, 0), (dh // 2, dh - dh // 2), (dw // 2, dw - dw // 2), (0, 0)))
            x = DoubleConv(f, dtype=d, name=f"ups.{2 * k + 1}")(jnp.concatenate([skip, x], -1), train)
        return heads(x, 1, dtype=d)


@register("unet")
def unet(input_channels: int, **overrides: Any) -> UNet:
    """U-Net with features [64, 128, 256, 512] by default."""
    return UNet(input_channels, make_config(UNetConfig, UNetConfig(), overrides, "unet"))
