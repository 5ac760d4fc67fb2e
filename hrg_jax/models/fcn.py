"""FCN baselines of the paper's ablation (§III-E): a plain encoder-decoder, and the same with
residual blocks (`fcn_res`); one family, the residual connection is a config value."""
from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax

from hrg_jax.models.layers import BatchNorm, ConvTranspose, Dtype, check_input, conv, fit_to, heads
from hrg_jax.models.registry import make_config, register

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class FCNConfig:
    """Encoder widths (full, 1/2, 1/4 resolution), middle blocks, residual shortcuts or not."""

    channels: tuple[int, int, int] = (32, 64, 128)
    num_blocks: int = 5
    residual: bool = False
    dtype: Dtype | None = None


class Block(nn.Module):
    """Two 3x3 conv+BN; plain: ReLU after each; residual: the input added after the second."""

    channels: int
    residual: bool
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array, train: bool) -> Array:
        y = nn.relu(BatchNorm(name="bn1", dtype=self.dtype)(conv(self.channels, 3, bias=False, name="conv1", dtype=self.dtype)(x), train))
        y = BatchNorm(name="bn2", dtype=self.dtype)(conv(self.channels, 3, bias=False, name="conv2", dtype=self.dtype)(y), train)
        return y + x if self.residual else nn.relu(y)


class FCN(nn.Module):
    """9x9 conv, two 4x4 stride-2 convs, blocks at 1/4, two exact 2x transposed convs, 9x9, 1x1 heads."""

    input_channels: int
    config: FCNConfig = FCNConfig()

    @nn.compact
    def __call__(self, x: Array, train: bool = False) -> dict[str, Array]:
        check_input(x, self.input_channels, "fcn")
        (c0, c1, c2), d = self.config.channels, self.config.dtype
        size = x.shape[1:3]

        def cbr(y: Array, layer: nn.Module, k: int) -> Array:
            return nn.relu(BatchNorm(name=f"bn{k}", dtype=d)(layer(y), train))

        x = cbr(x, conv(c0, 9, 1, 4, bias=False, name="conv1", dtype=d), 1)
        x = cbr(x, conv(c1, 4, 2, 1, bias=False, name="conv2", dtype=d), 2)
        x = cbr(x, conv(c2, 4, 2, 1, bias=False, name="conv3", dtype=d), 3)
        for r in range(self.config.num_blocks):
            x = Block(c2, self.config.residual, dtype=d, name=f"block{r + 1}")(x, train)
        x = cbr(x, ConvTranspose(c1, 4, 2, 1, 0, use_bias=False, dtype=d, name="up1"), 4)
        x = cbr(x, ConvTranspose(c0, 4, 2, 1, 0, use_bias=False, dtype=d, name="up2"), 5)
        x = fit_to(x, size)  # sizes not divisible by 4
        x = conv(c0, 9, 1, 4, name="conv6", dtype=d)(x)
        return heads(x, 1, dtype=d)


@register("fcn")
def fcn(input_channels: int, **overrides: Any) -> FCN:
    """Plain fully convolutional encoder-decoder (no residuals, no skips)."""
    return FCN(input_channels, make_config(FCNConfig, FCNConfig(), overrides, "fcn"))


@register("fcn_res")
def fcn_res(input_channels: int, **overrides: Any) -> FCN:
    """The FCN with residual middle blocks."""
    return FCN(input_channels, make_config(FCNConfig, FCNConfig(residual=True), overrides, "fcn_res"))
