"""HRG-Net: HRNetV2 with a grasp head (docs/FACTS.md §4, paper §II-B, Fig. 4).

Module names mirror the PyTorch state_dict keys of HRNet's official code (conv1, layer1.0,
transition1.1.0.0, stage2.0.branches.0.0.conv1, stage2.0.fuse_layers.1.0.0.0, last_layer.3,
pos_output, ...), so a flax path joined by '.' is the PyTorch key prefix.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from hrg_jax.models.layers import (
    BatchNorm,
    Conv,
    Dtype,
    WIDTH_MAPS,
    UpsampledConcatConv1x1,
    check_input,
    conv,
    head_maps,
    materialize,
    resize_bilinear,
    split_heads,
    width_from_log,
)
from hrg_jax.models.registry import make_config, register

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class HRNetConfig:
    """Widths, modules and blocks of an HRNet; defaults are HRNetV2-W48 (the authors')."""

    stem_channels: int = 64
    stage1_planes: int = 64  # Bottleneck planes; stage 1 outputs 4x this
    stage1_blocks: int = 4
    widths: tuple[int, ...] = (48, 96, 192, 384)  # branch channels; stage s has s branches
    num_modules: tuple[int, ...] = (1, 4, 3)  # per stage 2..4
    num_blocks: tuple[int, ...] = (4, 4, 4)  # BasicBlocks per branch per module, stage 2..4
    head_channels: int = 19  # last_layer output (HRNet's 19 Cityscapes classes)
    layer_fusion: bool = True  # paper §III-E: concat all branches (True) or branch 0 only
    # "linear": the width head is the map itself (paper §II-B); "log": the head gives the map's
    # log in LOG_WIDTH_UNITS and the model returns exp of it (train.py's --width-loss grasp_log).
    width_map: str = "linear"
    # 0: the paper's head (§II-B: last_layer at 1/4 resolution, resized to the input). 1 or 2:
    # not in the paper: the head's features upsampled 2x per stage and corrected by a 3x3 conv
    # over them and a finer skip (stage 1: the stem's first conv at 1/2, stage 2: the input),
    # the correction's last conv zero at start (a pretrained start's maps are kept); the heads
    # then run at the finest stage's resolution (docs/RESULTS.md "Heads at full resolution").
    refine_stages: int = 0
    refine_channels: int = 16  # the 3x3 conv's width in each refine stage
    dtype: Dtype | None = None  # compute dtype; parameters stay float32

    def __post_init__(self) -> None:
        n = len(self.widths) - 1
        if n < 1 or len(self.num_modules) != n or len(self.num_blocks) != n:
            raise ValueError(
                f"HRNetConfig: need len(num_modules) == len(num_blocks) == len(widths) - 1, got "
                f"widths={self.widths}, num_modules={self.num_modules}, num_blocks={self.num_blocks}"
            )
        if self.width_map not in WIDTH_MAPS:
            raise ValueError(f"HRNetConfig: width_map {self.width_map!r} is not one of {WIDTH_MAPS}")
        if self.refine_stages not in (0, 1, 2) or self.refine_channels < 1:
            raise ValueError(f"HRNetConfig: refine_stages must be 0, 1 or 2 (the stem's two strides) and "
                             f"refine_channels positive, got {self.refine_stages} and {self.refine_channels}")


class BasicBlock(nn.Module):
    """Two 3x3 conv+BN with an identity shortcut (stages 2-4)."""

    planes: int
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array, train: bool) -> Array:
        y = conv(self.planes, 3, bias=False, name="conv1", dtype=self.dtype)(x)
        y = nn.relu(BatchNorm(name="bn1", dtype=self.dtype)(y, train))
        y = conv(self.planes, 3, bias=False, name="conv2", dtype=self.dtype)(y)
        y = BatchNorm(name="bn2", dtype=self.dtype)(y, train)
        return nn.relu(y + x)


class Bottleneck(nn.Module):
    """1x1 -> 3x3 -> 1x1 (4x planes) with BN, and a 1x1 conv+BN projection when needed (stage 1)."""

    planes: int
    downsample: bool = False
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array, train: bool) -> Array:
        d = self.dtype
        y = nn.relu(BatchNorm(name="bn1", dtype=d)(conv(self.planes, 1, bias=False, name="conv1", dtype=d)(x), train))
        y = nn.relu(BatchNorm(name="bn2", dtype=d)(conv(self.planes, 3, bias=False, name="conv2", dtype=d)(y), train))
        y = BatchNorm(name="bn3", dtype=d)(conv(4 * self.planes, 1, bias=False, name="conv3", dtype=d)(y), train)
        if self.downsample:
            x = conv(4 * self.planes, 1, bias=False, name="downsample.0", dtype=d)(x)
            x = BatchNorm(name="downsample.1", dtype=d)(x, train)
        return nn.relu(y + x)


class HRModule(nn.Module):
    """High-resolution module: BasicBlocks per branch, then the fuse layers (docs/FACTS.md §4)."""

    widths: tuple[int, ...]
    num_blocks: int
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, xs: list[Array], train: bool) -> list[Array]:
        d = self.dtype
        xs = list(xs)
        for i, width in enumerate(self.widths):
            for b in range(self.num_blocks):
                xs[i] = BasicBlock(width, dtype=d, name=f"branches.{i}.{b}")(xs[i], train)
        if len(xs) == 1:
            return xs
        out = []
        for i, width in enumerate(self.widths):
            y = None
            for j, xj in enumerate(xs):
                pre = f"fuse_layers.{i}.{j}"
                if j == i:
                    z = xj
                elif j > i:  # lower resolution: 1x1 conv + BN, bilinear upsample (half-pixel)
                    z = BatchNorm(name=f"{pre}.1", dtype=d)(conv(width, 1, bias=False, name=f"{pre}.0", dtype=d)(xj), train)
                    z = resize_bilinear(z, xs[i].shape[1:3])
                else:  # higher resolution: (i-j) 3x3 stride-2 convs, ReLU between them
                    z = xj
                    for k in range(i - j):
                        last = k == i - j - 1
                        c = width if last else self.widths[j]
                        z = conv(c, 3, 2, bias=False, name=f"{pre}.{k}.0", dtype=d)(z)
                        z = BatchNorm(name=f"{pre}.{k}.1", dtype=d)(z, train)
                        z = z if last else nn.relu(z)
                y = z if y is None else y + z
            out.append(materialize(nn.relu(y)))  # read by the next module's branches and fuse layers
        return out


class RefineStage(nn.Module):
    """Upsample `x` to `skip`'s size and add a correction from a 3x3 conv over both; the
    correction's 1x1 output conv starts at zero, so the stage starts as a bilinear upsampling."""

    channels: int
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array, skip: Array, train: bool) -> Array:
        d = self.dtype
        y = resize_bilinear(x, skip.shape[1:3])
        r = conv(self.channels, 3, bias=False, name="conv", dtype=d)(jnp.concatenate([y, skip.astype(y.dtype)], -1))
        r = nn.relu(BatchNorm(name="bn", dtype=d)(r, train))
        r = Conv(y.shape[-1], (1, 1), kernel_init=nn.initializers.zeros, dtype=d, name="out")(r)
        return y + r


def transition(
    xs: list[Array], pre: list[int], cur: list[int], name: str, train: bool, dtype: Dtype | None
) -> list[Array]:
    """Transition layer between stages; call inside a compact method (docs/FACTS.md §4)."""
    out = []
    for i, c in enumerate(cur):
        if i < len(pre):
            x = xs[i]
            if c != pre[i]:  # changed width: 3x3 conv + BN + ReLU
                x = conv(c, 3, bias=False, name=f"{name}.{i}.0", dtype=dtype)(x)
                x = nn.relu(BatchNorm(name=f"{name}.{i}.1", dtype=dtype)(x, train))
        else:  # new branch: stride-2 3x3 convs from the lowest-resolution branch
            x = xs[-1]
            for j in range(i + 1 - len(pre)):
                co = c if j == i - len(pre) else pre[-1]
                x = conv(co, 3, 2, bias=False, name=f"{name}.{i}.{j}.0", dtype=dtype)(x)
                x = nn.relu(BatchNorm(name=f"{name}.{i}.{j}.1", dtype=dtype)(x, train))
        out.append(x)
    return out


class HRGNet(nn.Module):
    """HRG-Net on NHWC input -> {pos, cos, sin, width}, each [N, H, W] at the input size."""

    input_channels: int
    config: HRNetConfig = HRNetConfig()

    @nn.compact
    def __call__(self, x: Array, train: bool = False) -> dict[str, Array]:
        check_input(x, self.input_channels, "hrgnet")
        cfg, d = self.config, self.config.dtype
        size = x.shape[1:3]
        x = x.astype(d) if d is not None else x
        skips = [x]  # the refine stages' skips, finest first: the input, then the stem's 1/2
        # Stem: two 3x3 stride-2 convs (1/4 resolution).
        for k in (1, 2):
            x = conv(cfg.stem_channels, 3, 2, bias=False, name=f"conv{k}", dtype=d)(x)
            x = nn.relu(BatchNorm(name=f"bn{k}", dtype=d)(x, train))
            skips.append(x)
        # Stage 1: Bottlenecks, the first with a projection shortcut.
        for b in range(cfg.stage1_blocks):
            proj = b == 0 and cfg.stem_channels != 4 * cfg.stage1_planes
            x = Bottleneck(cfg.stage1_planes, downsample=proj, dtype=d, name=f"layer1.{b}")(x, train)
        xs, pre = [x], [4 * cfg.stage1_planes]
        for s, (modules, blocks) in enumerate(zip(cfg.num_modules, cfg.num_blocks)):
            cur = list(cfg.widths[: s + 2])
            xs = transition(xs, pre, cur, f"transition{s + 1}", train, d)
            for m in range(modules):
                xs = HRModule(tuple(cur), blocks, dtype=d, name=f"stage{s + 2}.{m}")(xs, train)
            pre = cur
        # Head (paper §III-E): layer fusion concatenates all upsampled branches.
        # The 1x1 conv of the concatenation runs per branch before the upsampling (the same
        # map, 8x fewer multiply-adds for W18-small: layers.UpsampledConcatConv1x1).
        fused = xs if cfg.layer_fusion else xs[:1]
        width = sum(y.shape[-1] for y in fused)
        x = UpsampledConcatConv1x1(width, dtype=d, name="last_layer.0")(fused)
        x = nn.relu(BatchNorm(name="last_layer.1", dtype=d)(x, train))
        x = conv(cfg.head_channels, 1, padding=0, name="last_layer.3", dtype=d)(x)
        for k in range(cfg.refine_stages):  # 1/4 -> 1/2 -> 1/1
            x = RefineStage(cfg.refine_channels, dtype=d, name=f"refine.{k}")(x, skips[1 - k], train)
        # The authors upsample last_layer's output to the input size, then apply the 1x1
        # heads. Both are linear and each resized pixel's weights sum to one, so the heads
        # go first here, at 1/4 resolution (or the last refine stage's): the same maps, 4
        # channels resized instead of head_channels and the heads on 16x fewer pixels
        # (docs/PERFORMANCE.md).
        out = split_heads(resize_bilinear(head_maps(x, 1, dtype=d), size))
        return {**out, "width": width_from_log(out["width"])} if cfg.width_map == "log" else out


def _builder(base: HRNetConfig, model: str):  # noqa: ANN202
    def build(input_channels: int, **overrides: Any) -> HRGNet:
        return HRGNet(input_channels, make_config(HRNetConfig, base, overrides, model))

    return register(model)(build)


W48 = HRNetConfig()
# HRNet's small configs (docs/FACTS.md §4): W18-small-v1 and v2.
W18_SMALL = HRNetConfig(stage1_planes=32, stage1_blocks=1, widths=(16, 32, 64, 128),
                        num_modules=(1, 1, 1), num_blocks=(2, 2, 2))
W18_SMALL_V2 = HRNetConfig(stage1_planes=64, stage1_blocks=2, widths=(18, 36, 72, 144),
                           num_modules=(1, 3, 2), num_blocks=(2, 2, 2))
# CPU/test-sized HRNet: same topology, tiny widths, one block per branch.
TINY = HRNetConfig(stem_channels=16, stage1_planes=8, stage1_blocks=1, widths=(8, 16, 32, 64),
                   num_modules=(1, 1, 1), num_blocks=(1, 1, 1), head_channels=8)

_builder(W48, "hrgnet_w48")
_builder(W18_SMALL, "hrgnet_w18_small")
_builder(W18_SMALL_V2, "hrgnet_w18_small_v2")
_builder(TINY, "hrgnet_tiny")
