"""Layers with PyTorch numerics: convolutions with explicit padding, transposed convolutions
with PyTorch's padding/output_padding, BatchNorm with PyTorch's running-statistics update,
and half-pixel bilinear resizing (docs/FACTS.md §4)."""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax.numpy as jnp
from jax import lax

from hrg_jax.models.conv_ops import Array, Dtype, Padding, conv2d, conv_transpose_subpixel, materialize, pack_kernel
from hrg_jax.models.resize import fit_to, resize_bilinear

__all__ = ["HEADS", "LOG_WIDTH_UNITS", "WIDTH_MAPS", "Array", "Dtype", "Padding", "BatchNorm", "Conv", "ConvParams", "ConvTranspose",
           "UpsampledConcatConv1x1", "check_input", "conv", "conv_params", "fit_to", "head_maps", "heads",
           "materialize", "resize_bilinear", "split_heads", "torch_kernel_init", "width_from_log", "zero_heads"]

# PyTorch's default init: kaiming_uniform(a=sqrt(5)) = U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
torch_kernel_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")

# Names of the four output maps, in the order of the PyTorch heads (docs/FACTS.md §1).
HEADS = ("pos", "cos", "sin", "width")


def conv_params(module: nn.Module, shape: tuple[int, int, int, int], bias: bool = True,
                kernel_init: Any = torch_kernel_init) -> tuple[Array, Array | None]:
    """Declare a conv's "kernel" (HWIO `shape`) and, if `bias`, its zero-initialised "bias" on
    `module` (call inside its compact method): the one parameter layout every conv here shares."""
    kernel = module.param("kernel", kernel_init, shape)
    return kernel, module.param("bias", nn.initializers.zeros, (shape[-1],)) if bias else None


class Conv(nn.Module):
    """A 2-D convolution with flax nn.Conv's parameters ("kernel" HWIO, "bias"), run by `conv2d`.

    `prepare_inference` (hrg_jax/models) stores each kernel's `pack_kernel` form in the
    "packed" collection; when it is present the layer uses it instead of re-laying-out and
    casting its float32 kernel on every call.
    """

    features: int
    kernel_size: tuple[int, int]
    strides: tuple[int, int] = (1, 1)
    padding: Padding = ((0, 0), (0, 0))
    use_bias: bool = True
    kernel_init: Any = torch_kernel_init
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array) -> Array:
        shape = (*self.kernel_size, x.shape[-1], self.features)
        kernel, bias = conv_params(self, shape, self.use_bias, self.kernel_init)
        dtype = self.dtype or x.dtype
        if self.has_variable("packed", "kernel"):
            w = self.get_variable("packed", "kernel")
        else:
            w = pack_kernel(kernel, self.strides[0], dtype)
            if self.is_mutable_collection("packed") and not self.is_initializing():
                self.put_variable("packed", "kernel", w)
        y = conv2d(x.astype(dtype), w, self.strides[0], self.padding, shape)
        return y if bias is None else y + bias.astype(dtype)


class UpsampledConcatConv1x1(nn.Module):
    """A 1x1 `Conv` of the channel concatenation of maps bilinearly resized to the first one's
    size, computed as sum_j resize(x_j @ kernel_j) + bias: both are linear and each resized
    pixel's weights sum to one, so this equals conv(concat(x_0, resize(x_1), ...)) while
    multiplying every map at its own resolution. The parameters are `Conv`'s ("kernel"
    [1, 1, sum c_j, features], "bias"), so a checkpoint does not tell the two apart."""

    features: int
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, xs: list[Array]) -> Array:
        kernel, bias = conv_params(self, (1, 1, sum(x.shape[-1] for x in xs), self.features))
        dtype = self.dtype or xs[0].dtype
        hw, start, acc = xs[0].shape[1:3], 0, None
        for x in xs:
            k = kernel[:, :, start: start + x.shape[-1]]
            start += x.shape[-1]
            z = conv2d(x.astype(dtype), pack_kernel(k, 1, dtype), 1, ((0, 0), (0, 0)), k.shape)
            z = resize_bilinear(z.astype(jnp.float32), hw)
            acc = z if acc is None else acc + z
        return materialize((acc + bias).astype(dtype))


def conv(
    features: int,
    kernel: int,
    stride: int = 1,
    padding: int | None = None,
    *,
    bias: bool = True,
    name: str,
    dtype: Dtype | None = None,
) -> Conv:
    """A 2-D convolution padded like PyTorch (symmetric `padding`, default (k-1)//2)."""
    pad = (kernel - 1) // 2 if padding is None else padding
    return Conv(
        features,
        (kernel, kernel),
        strides=(stride, stride),
        padding=((pad, pad), (pad, pad)),
        use_bias=bias,
        kernel_init=torch_kernel_init,
        dtype=dtype,
        name=name,
    )


class ConvTranspose(nn.Module):
    """PyTorch's ConvTranspose2d (padding, output_padding) on NHWC inputs.

    The kernel is stored as [kh, kw, out, in]: the forward convolution that this layer is the
    transpose of, so a PyTorch weight [in, out, kh, kw] converts with the same
    transpose(2, 3, 1, 0) as an ordinary Conv2d weight.
    """

    features: int
    kernel: int
    stride: int = 1
    padding: int = 0
    output_padding: int = 0
    use_bias: bool = True
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array) -> Array:
        k, p, op = self.kernel, self.padding, self.output_padding
        if not 0 <= p <= k - 1 or not 0 <= op < max(self.stride, 1):
            raise ValueError(f"ConvTranspose: unsupported padding={p}, output_padding={op} for kernel {k}")
        kernel = self.param(
            "kernel",
            nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform", in_axis=-2, out_axis=-1),
            (k, k, self.features, x.shape[-1]),
        )
        y = conv_transpose_subpixel(x, kernel, self.stride, p, op, self.dtype or x.dtype)
        if self.use_bias:
            bias = self.param("bias", nn.initializers.zeros, (self.features,))
            y = y + bias.astype(self.dtype or x.dtype)
        return y


class BatchNorm(nn.Module):
    """BatchNorm2d with PyTorch's semantics (momentum 0.1 = decay 0.9, eps 1e-5, docs/FACTS.md §4).

    Training normalises with the biased batch variance and updates the running variance with
    the unbiased one, as PyTorch does; evaluation uses the running statistics.
    """

    momentum: float = 0.9
    epsilon: float = 1e-5
    dtype: Dtype | None = None

    @nn.compact
    def __call__(self, x: Array, train: bool) -> Array:
        c = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (c,))
        bias = self.param("bias", nn.initializers.zeros, (c,))
        ra_mean = self.variable("batch_stats", "mean", jnp.zeros, (c,), jnp.float32)
        ra_var = self.variable("batch_stats", "var", jnp.ones, (c,), jnp.float32)
        if train:
            axes = tuple(range(x.ndim - 1))
            xf = x.astype(jnp.float32)
            mean = jnp.mean(xf, axes)
            var = jnp.mean(jnp.square(xf - mean), axes)
            if not self.is_initializing():
                n = x.size // c
                unbiased = var * (n / max(n - 1, 1))
                m = self.momentum
                ra_mean.value = m * ra_mean.value + (1.0 - m) * lax.stop_gradient(mean)
                ra_var.value = m * ra_var.value + (1.0 - m) * lax.stop_gradient(unbiased)
                # the batch's own moments, read by hrg_jax.precise_bn (a no-op unless that
                # collection is mutable)
                self.sow("batch_moments", "mean", lax.stop_gradient(mean))
                self.sow("batch_moments", "var", lax.stop_gradient(unbiased))
        else:
            mean, var = ra_mean.value, ra_var.value
        mul = scale * lax.rsqrt(var + self.epsilon)
        add = bias - mean * mul
        dtype = self.dtype or x.dtype
        return x * mul.astype(dtype) + add.astype(dtype)


class ConvParams(nn.Module):
    """A `Conv`'s parameters ("kernel" HWIO, "bias", same initialisers) without its call, for
    layers that run several convolutions as one."""

    kernel_shape: tuple[int, int, int, int]

    @nn.compact
    def __call__(self) -> tuple[Array, Array]:
        return conv_params(self, self.kernel_shape)


def head_maps(x: Array, kernel: int, dtype: Dtype | None = None) -> Array:
    """The four linear grasp heads (pos, cos, sin, width; each one `Conv` named "<k>_output"),
    run as one convolution with four output channels: [N, H', W', 4] float32 (VALID).

    One conv instead of four reads the features once, forward and backward (GG-CNN's 300 px
    heads took a third of its training step as four).
    """
    params = [ConvParams((kernel, kernel, x.shape[-1], 1), name=f"{k}_output")() for k in HEADS]
    w = jnp.concatenate([k for k, _ in params], axis=-1)
    b = jnp.concatenate([b for _, b in params])
    d = dtype or x.dtype
    y = conv2d(x.astype(d), pack_kernel(w, 1, d), 1, ((0, 0), (0, 0)), w.shape) + b.astype(d)
    return y.astype(jnp.float32)


def zero_heads(params: Mapping[str, Any]) -> dict[str, Any]:
    """`params` with the kernel of every grasp head (a module named "<k>_output", at any depth)
    set to zero: with the heads' zero biases, the model's first prediction is the all-zero maps."""
    zeroed: list[str] = []

    def walk(tree: Mapping[str, Any], name: str) -> dict[str, Any]:
        out = {}
        for key, value in tree.items():
            if isinstance(value, Mapping):
                out[key] = walk(value, key)
            elif key == "kernel" and name in _HEAD_MODULES:
                out[key] = jnp.zeros_like(value)
                zeroed.append(name)
            else:
                out[key] = value
        return out

    walked = walk(params, "")
    if sorted(zeroed) != sorted(_HEAD_MODULES):
        raise ValueError(f"zero_heads: expected one kernel for each of {sorted(_HEAD_MODULES)}, found {sorted(zeroed)}")
    return walked


_HEAD_MODULES = frozenset(f"{k}_output" for k in HEADS)


# The width map's encodings: "linear", the head is opening / width_scale (paper §II-B); "log",
# the head is ln(opening / width_scale) / LOG_WIDTH_UNITS and the model returns its exp, the
# same map. The rectangle metric judges an opening by its ratio to the label's, which the log
# regresses alike at every size; in units of 4 a pixel's error at an opening of width_scale/4
# (about the Cornell crops' median) costs the loss what it costs the linear map (docs/RESULTS.md).
WIDTH_MAPS = ("linear", "log")
LOG_WIDTH_UNITS = 4.0


def width_from_log(raw: Array) -> Array:
    """The width map of a "log" head: exp(LOG_WIDTH_UNITS * raw), the head clipped to +-20 so
    that neither the map nor its log overflows float32."""
    return jnp.exp(LOG_WIDTH_UNITS * jnp.clip(raw, -20.0, 20.0))


def split_heads(y: Array) -> dict[str, Array]:
    """[..., 4] head maps -> {pos, cos, sin, width}."""
    return {k: y[..., i] for i, k in enumerate(HEADS)}


def heads(x: Array, kernel: int, dtype: Dtype | None = None) -> dict[str, Array]:
    """The four linear grasp heads (pos, cos, sin, width), each [N, H, W] float32."""
    return split_heads(head_maps(x, kernel, dtype))


def check_input(x: Array, input_channels: int, model: str) -> None:
    """Fail early on an input that is not NHWC with the model's channel count."""
    if x.ndim != 4 or x.shape[-1] != input_channels:
        raise ValueError(
            f"{model}: expected NHWC input with {input_channels} channels, got shape {tuple(x.shape)}"
        )
