"""Layers with PyTorch numerics: convolutions with explicit padding, transposed convolutions
with PyTorch's padding/output_padding, BatchNorm with PyTorch's running-statistics update,
and half-pixel bilinear resizing (docs/FACTS.md §4)."""
from __future__ import annotations

import functools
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


Padding = tuple[tuple[int, int], tuple[int, int]]

# A 16-bit convolution with fewer input or output channels than this runs as a float32 XLA
# convolution instead of a oneDNN dot: narrow dots leave the matrix unit mostly idle (GG-CNN,
# 8-32 channels: 35 ms per 300 px image as dots, 14 ms so; HRG-Net W48's are all wider), and a
# 1-feature grasp head would be a matrix-vector product, which XLA's own dot lacks in bfloat16.
MIN_DOT_FEATURES = 32


def conv_form(kernel_shape: tuple[int, ...], stride: int, dtype: Dtype) -> str:
    """How `conv2d` lowers a convolution: "xla" (XLA's convolution in `dtype`: float32 compute,
    or not on CPU), "xla32" (XLA's convolution in float32: a 16-bit one too narrow for the
    matrix unit), or one oneDNN dot for 16-bit compute on CPU, where XLA's convolution has no
    fast kernel and oneDNN's bfloat16 dot uses AMX (docs/PERFORMANCE.md): "dot" (1x1, stride 1),
    "shift" (stride 1) or "im2col" (strided). float32 keeps XLA's convolution, which beats
    float32 dots here."""
    kh, kw, cin, cout = kernel_shape
    if jnp.dtype(dtype).itemsize != 2 or jax.default_backend() != "cpu":
        return "xla"
    if cin < MIN_DOT_FEATURES or cout < MIN_DOT_FEATURES:
        return "xla32"
    if kh == kw == 1 and stride == 1:
        return "dot"
    return "shift" if stride == 1 else "im2col"


def pack_kernel(kernel: Array, stride: int, dtype: Dtype) -> Array:
    """The HWIO kernel as `conv2d` uses it, cast to `dtype`: for the shifted form the matrix
    [cin, kh*kw*cout] (taps side by side); otherwise the kernel itself."""
    kh, kw, cin, cout = kernel.shape
    form = conv_form(kernel.shape, stride, dtype)
    if form == "shift":
        kernel = kernel.transpose(2, 0, 1, 3).reshape(cin, kh * kw * cout)
    return kernel.astype(dtype)  # "xla32" too: conv2d widens it again, as it does the input


def conv2d(x: Array, kernel: Array, stride: int, padding: Padding, kernel_shape: tuple[int, int, int, int] | None = None) -> Array:
    """NHWC convolution by an HWIO kernel, or by its `pack_kernel` form (then `kernel_shape`
    gives the HWIO shape), lowered as `conv_form` says: a 1x1 conv is one dot; a stride-1 conv
    multiplies the padded input by all kh*kw taps at once and sums the shifted tap slices of
    the product (`shift_conv`); a strided conv gathers its patches first (im2col)."""
    shape = tuple(kernel_shape or kernel.shape)
    kh, kw, cin, cout = shape
    form = conv_form(shape, stride, x.dtype)
    if form in ("xla", "xla32"):
        xc = x.astype(jnp.float32) if form == "xla32" else x
        y = lax.conv_general_dilated(xc, kernel.astype(xc.dtype), (stride, stride), padding,
                                     dimension_numbers=("NHWC", "HWIO", "NHWC"))
        return y.astype(x.dtype)
    w = kernel if kernel.ndim == 2 else pack_kernel(kernel, stride, x.dtype)
    (pt, pb), (pl, pr) = padding
    if pt or pb or pl or pr:
        x = jnp.pad(x, ((0, 0), (pt, pb), (pl, pr), (0, 0)))
    if form == "shift":
        return shift_conv(x, w, kh, kw)
    n, h, wd, _ = x.shape
    ho, wo = (h - kh) // stride + 1, (wd - kw) // stride + 1
    patches = x if form == "dot" else im2col(x, kh, kw, stride)
    return jnp.dot(patches.reshape(-1, kh * kw * cin), w.reshape(kh * kw * cin, cout)).reshape(n, ho, wo, cout)


def im2col(x: Array, kh: int, kw: int, stride: int) -> Array:
    """[n, ho, wo, kh*kw*c] patches of a padded NHWC input, taps (i, j) major, channels minor."""
    n, h, w, _ = x.shape
    ho, wo = (h - kh) // stride + 1, (w - kw) // stride + 1
    cols = [x[:, i: i + stride * (ho - 1) + 1: stride, j: j + stride * (wo - 1) + 1: stride]
            for i in range(kh) for j in range(kw)]
    return cols[0] if len(cols) == 1 else jnp.concatenate(cols, axis=-1)


def _shift_sum(x: Array, w: Array, kh: int, kw: int, flip: bool) -> Array:
    """sum_t (x @ w)[:, p + offset_t, tap t]: a VALID stride-1 conv of x by the taps in w
    ([c, kh*kw*o]); `flip` takes offset (kh-1-i, kw-1-j) for tap (i, j) (the transposed conv)."""
    n, h, wd, c = x.shape
    o = w.shape[1] // (kh * kw)
    ho, wo = h - kh + 1, wd - kw + 1
    z = jnp.dot(x.reshape(-1, c), w).reshape(n, h, wd, kh * kw, o)
    acc = None
    for t in range(kh * kw):
        i, j = divmod(t, kw)
        if flip:
            i, j = kh - 1 - i, kw - 1 - j
        zt = z[:, i: i + ho, j: j + wo, t].astype(jnp.float32)
        acc = zt if acc is None else acc + zt
    return acc.astype(x.dtype)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def shift_conv(x: Array, w: Array, kh: int, kw: int) -> Array:
    """VALID stride-1 convolution of a padded NHWC `x` by a packed [c, kh*kw*o] kernel: one dot
    by all taps, then the sum of the shifted tap slices (accumulated in float32).

    The gradient is written out, because XLA's own derivative of the shifted sum fuses into
    one pass that recomputes its producers for every tap (20x slower than the dots here):
    the input gradient is the same shifted form on the zero-padded output gradient with the
    taps transposed and flipped; the kernel gradient is im2col(x)^T @ g.
    """
    return _shift_sum(x, w, kh, kw, flip=False)


def _shift_conv_fwd(x: Array, w: Array, kh: int, kw: int) -> tuple[Array, tuple[Array, Array]]:
    return _shift_sum(x, w, kh, kw, flip=False), (x, w)


def _shift_conv_bwd(kh: int, kw: int, res: tuple[Array, Array], g: Array) -> tuple[Array, Array]:
    x, w = res
    c = x.shape[-1]
    o = w.shape[1] // (kh * kw)
    g = g.astype(x.dtype)
    # w as [c, t, o] -> [o, t, c]: each tap's transpose, side by side.
    wt = w.reshape(c, kh * kw, o).transpose(2, 1, 0).reshape(o, kh * kw * c)
    gp = jnp.pad(g, ((0, 0), (kh - 1, kh - 1), (kw - 1, kw - 1), (0, 0)))
    dx = _shift_sum(gp, wt, kh, kw, flip=True)
    patches = im2col(x, kh, kw, 1).reshape(-1, kh * kw * c)
    dw = jnp.dot(patches.T, g.reshape(-1, o)).reshape(kh * kw, c, o)  # [t, c, o]
    return dx, dw.transpose(1, 0, 2).reshape(c, kh * kw * o).astype(w.dtype)


shift_conv.defvjp(_shift_conv_fwd, _shift_conv_bwd)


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
        kernel = self.param("kernel", self.kernel_init, shape)
        bias = self.param("bias", nn.initializers.zeros, (self.features,)) if self.use_bias else None
        dtype = self.dtype or x.dtype
        if self.has_variable("packed", "kernel"):
            w = self.get_variable("packed", "kernel")
        else:
            w = pack_kernel(kernel, self.strides[0], dtype)
            if self.is_mutable_collection("packed") and not self.is_initializing():
                self.put_variable("packed", "kernel", w)
        y = conv2d(x.astype(dtype), w, self.strides[0], self.padding, shape)
        return y if bias is None else y + bias.astype(dtype)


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
    z = conv2d(x, rhs.astype(dtype), 1, ((0, 0), (0, 0)))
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
