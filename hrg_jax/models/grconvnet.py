"""GR-ConvNet-style generative residual network (skumra/robotic-grasping, docs/FACTS.md §5)."""
from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax

from hrg_jax.models.layers import BatchNorm, ConvTranspose, Dtype, check_input, conv, fit_to, head_maps, split_heads
from hrg_jax.models.registry import make_config, register

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class GRConvNetConfig:
    """Channel size (32 in the paper's baseline), number of residual blocks, head dropout."""

    channel_size: int = 32
    num_res_blocks: int = 5
    dropout: float = 0.0
    dtype: Dtype | None = None


class ResidualBlock(nn.Module):
    """conv3x3+BN+ReLU, conv3x3+BN, plus the input (convs with bias, as in GR-ConvNet)."""

    channels: int
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array, train: bool) -> Array:
        y = nn.relu(BatchNorm(name="bn1", dtype=self.dtype)(conv(self.channels, 3, name="conv1", dtype=self.dtype)(x), train))
        y = BatchNorm(name="bn2", dtype=self.dtype)(conv(self.channels, 3, name="conv2", dtype=self.dtype)(y), train)
        return y + x


class GRConvNet(nn.Module):
    """9x9 conv, two 4x4 stride-2 convs, residual blocks, two transposed convs, 9x9, 2x2 heads."""

    input_channels: int
    config: GRConvNetConfig = GRConvNetConfig()

    @nn.compact
    def __call__(self, x: Array, train: bool = False) -> dict[str, Array]:
        check_input(x, self.input_channels, "grconvnet")
        c, d = self.config.channel_size, self.config.dtype
        size = x.shape[1:3]
        x = nn.relu(BatchNorm(name="bn1", dtype=d)(conv(c, 9, 1, 4, name="conv1", dtype=d)(x), train))
        x = nn.relu(BatchNorm(name="bn2", dtype=d)(conv(2 * c, 4, 2, 1, name="conv2", dtype=d)(x), train))
        x = nn.relu(BatchNorm(name="bn3", dtype=d)(conv(4 * c, 4, 2, 1, name="conv3", dtype=d)(x), train))
        for r in range(self.config.num_res_blocks):
            x = ResidualBlock(4 * c, dtype=d, name=f"res{r + 1}")(x, train)
        x = nn.relu(BatchNorm(name="bn4", dtype=d)(ConvTranspose(2 * c, 4, 2, 1, 1, dtype=d, name="conv4")(x), train))
        x = nn.relu(BatchNorm(name="bn5", dtype=d)(ConvTranspose(c, 4, 2, 2, 1, dtype=d, name="conv5")(x), train))
        x = ConvTranspose(c, 9, 1, 4, 0, dtype=d, name="conv6")(x)
        if self.config.dropout > 0:
            x = nn.Dropout(self.config.dropout, deterministic=not train)(x)
        return split_heads(fit_to(head_maps(x, 2, dtype=d), size))


@register("grconvnet")
def grconvnet(input_channels: int, **overrides: Any) -> GRConvNet:
    """GR-ConvNet with ~1.9M parameters at channel_size 32."""
    return GRConvNet(input_channels, make_config(GRConvNetConfig, GRConvNetConfig(), overrides, "grconvnet"))
