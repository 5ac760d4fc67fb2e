"""Layers with PyTorch numerics: convolutions with explicit padding, transposed convolutions
with PyTorch's padding/output_padding, BatchNorm with PyTorch's running-statistics update,
and half-pixel bilinear resizing (docs/FACTS.md §4)."""
from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array
Dtype = Any

# PyTorch's default init: kaiming_uniform(a=sqrt(5)) = U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
torch_kernel_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")

# Names of the four output maps, in the order of the PyTorch heads (docs/FACTS.md §1).
HEADS = ("pos", "cos", "sin", "width")


def conv(
    features: int,
    kernel: int,
    stride: int = 1,
    padding: int | None = None,
    *,
    bias: bool = True,
    name: str,
    dtype: Dtype | None = None,
) -> nn.Conv:
    """A 2-D convolution padded like PyTorch (symmetric `padding`, default (k-1)//2)."""
    pad = (kernel - 1) // 2 if padding is None else padding
    return nn.Conv(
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


def conv_transpose_subpixel(x: Array, kernel: Array, s: int, p: int, op: int, dtype: Dtype) -> Array:
    """PyTorch ConvTranspose2d as one stride-1 convolution and a depth-to-space interleave.

    Output o, t = o + p = s*m + phase: y[o] = sum_j x[m - j] w[phase + s*j]. All s*s phases
    become output channels of one J x J convolution (J = ceil(k/s)): XLA runs a plain dense
    conv with s^2 fewer multiply-adds than the input-dilated form. The input is padded
    explicitly and the conv is VALID: XLA:CPU's weight gradient is 50-100x slower when a
    conv's own padding exceeds (k-1)/2 (measured, benchmarks/models.py docstring).
    """
    n, h, w, _ = x.shape
    k, o = kernel.shape[0], kernel.shape[2]
    jt = -(-k // s)
    hout, wout = (h - 1) * s - 2 * p + k + op, (w - 1) * s - 2 * p + k + op
    m0 = p // s  # first needed m; last needed m is ceil((p + out) / s) - 1
    m1h, m1w = -(-(p + hout) // s), -(-(p + wout) // s)
    wt = jnp.pad(kernel, ((0, jt * s - k), (0, jt * s - k), (0, 0), (0, 0)))  # [J*s, J*s, out, in]
    wt = wt.reshape(jt, s, jt, s, o, -1)[::-1, :, ::-1]  # [ju, phase_h, jv, phase_w, out, in], taps flipped
    rhs = wt.transpose(0, 2, 5, 1, 3, 4).reshape(jt, jt, -1, s * s * o)  # HWIO, O = (phase_h, phase_w, out)
    pads = [(jt - 1 - m0, m1h - h), (jt - 1 - m0, m1w - w)]
    x = jnp.pad(x.astype(dtype), [(0, 0)] + [(max(lo, 0), max(hi, 0)) for lo, hi in pads] + [(0, 0)])
    x = x[:, max(-pads[0][0], 0): x.shape[1] - max(-pads[0][1], 0), max(-pads[1][0], 0): x.shape[2] - max(-pads[1][1], 0)]
    z = lax.conv_general_dilated(x, rhs.astype(dtype), (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
    mh, mw = z.shape[1], z.shape[2]
    z = z.reshape(n, mh, mw, s, s, o).transpose(0, 1, 3, 2, 4, 5).reshape(n, mh * s, mw * s, o)
    off = p - m0 * s
    return z[:, off: off + hout, off: off + wout]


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
        else:
            mean, var = ra_mean.value, ra_var.value
        mul = scale * lax.rsqrt(var + self.epsilon)
        add = bias - mean * mul
        dtype = self.dtype or x.dtype
        return x * mul.astype(dtype) + add.astype(dtype)


def resize_bilinear(x: Array, size: tuple[int, int]) -> Array:
    """Bilinear resize of NHWC to `size` with half-pixel centres and no antialiasing.

    Equals PyTorch's F.interpolate(mode='bilinear', align_corners=False) (docs/FACTS.md §4).
    """
    n, h, w, c = x.shape
    if (h, w) == tuple(size):
        return x
    return jax.image.resize(x, (n, size[0], size[1], c), "bilinear", antialias=False)


def fit_to(x: Array, size: tuple[int, int]) -> Array:
    """Crop (bottom/right) or edge-pad an NHWC map to `size`; top-left pixels stay aligned."""
    h, w = size
    x = x[:, :h, :w]
    ph, pw = h - x.shape[1], w - x.shape[2]
    if ph or pw:
        x = jnp.pad(x, ((0, 0), (0, ph), (0, pw), (0, 0)), mode="edge")
    return x


def heads(x: Array, kernel: int, dtype: Dtype | None = None) -> dict[str, Array]:
    """The four linear grasp heads (pos, cos, sin, width), each [N, H, W] float32."""
    return {
        k: conv(1, kernel, padding=0, name=f"{k}_output", dtype=dtype)(x)[..., 0].astype(jnp.float32)
        for k in HEADS
    }


def check_input(x: Array, input_channels: int, model: str) -> None:
    """Fail early on an input that is not NHWC with the model's channel count."""
    if x.ndim != 4 or x.shape[-1] != input_channels:
        raise ValueError(
            f"{model}: expected NHWC input with {input_channels} channels, got shape {tuple(x.shape)}"
        )
