"""GG-CNN (Morrison et al.), the layout of dougsm/ggcnn (docs/FACTS.md §5)."""
from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax

from hrg_jax.models.layers import ConvTranspose, Dtype, check_input, conv, fit_to, head_maps, split_heads
from hrg_jax.models.registry import make_config, register

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class GGCNNConfig:
    """Filters of conv1..3 and convt1..3; kernels, strides and paddings are GG-CNN's."""

    filters: tuple[int, ...] = (32, 16, 8, 8, 16, 32)
    dtype: Dtype | None = None


class GGCNN(nn.Module):
    """Three strided convs, three transposed convs (PyTorch padding/output_padding), 2x2 heads."""

    input_channels: int
    config: GGCNNConfig = GGCNNConfig()

    @nn.compact
    def __call__(self, x: Array, train: bool = False) -> dict[str, Array]:
        check_input(x, self.input_channels, "ggcnn")
        f, d = self.config.filters, self.config.dtype
        size = x.shape[1:3]
        x = nn.relu(conv(f[0], 9, 3, 3, name="conv1", dtype=d)(x))
        x = nn.relu(conv(f[1], 5, 2, 2, name="conv2", dtype=d)(x))
        x = nn.relu(conv(f[2], 3, 2, 1, name="conv3", dtype=d)(x))
        x = nn.relu(ConvTranspose(f[3], 3, 2, 1, 1, dtype=d, name="convt1")(x))
        x = nn.relu(ConvTranspose(f[4], 5, 2, 2, 1, dtype=d, name="convt2")(x))
        x = nn.relu(ConvTranspose(f[5], 9, 3, 3, 1, dtype=d, name="convt3")(x))
        # The 2x2 heads give exactly the input size when it is a multiple of 12 plus 0..2
        # (300 -> 300); otherwise crop/pad at the bottom-right so pixels stay aligned.
        return split_heads(fit_to(head_maps(x, 2, dtype=d), size))


@register("ggcnn")
def ggcnn(input_channels: int, **overrides: Any) -> GGCNN:
    """GG-CNN with optional filter overrides."""
    return GGCNN(input_channels, make_config(GGCNNConfig, GGCNNConfig(), overrides, "ggcnn"))
