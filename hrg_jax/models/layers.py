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
        n, h, wd = x.shape[:3]
        macs = n * ((h + sum(padding[0]) - kh) // stride + 1) * ((wd + sum(padding[1]) - kw) // stride + 1) * kh * kw * cin * cout
        # jax.export's symbolic batch cannot be compared; the forward is the same either way.
        symbolic = not all(isinstance(d, int) for d in (n, h, wd))
        run = xla_conv if symbolic or macs >= MIN_PRODUCT_GRAD_MACS else _lax_conv
        return run(xc, kernel.astype(xc.dtype), stride, padding).astype(x.dtype)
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


# Convolutions with fewer multiply-adds per call keep XLA's own gradient: on test-sized
# networks the written-out one is no faster (hrgnet_tiny at 96 px, batch 8: 156 vs 171 img/s)
# and its slices double the train step's compile time (16 vs 9 s).
MIN_PRODUCT_GRAD_MACS = 16_000_000

# im2col's patches cost about this many times their bytes against the shifted output
# gradient's: XLA copies each tap's slice, then concatenates the copies, where the shifted
# gradient's padding fuses into its concatenation (W18-small train step, batch 8: 5-20% faster
# in three alternating pairs of runs at 2.5 than at 1).
IM2COL_COST = 2.5

# A conv on the network's input (depth, RGB, RGB-D) gets its output gradient stored before the
# kernel gradient's product: XLA:CPU otherwise fuses the BatchNorm backward into that skinny
# product ([k*k*cin, rows] x [rows, cout]), and at W18-small batch 32 it re-read the 100 MB
# full-resolution maps so often that the product took 210 ms instead of 11.
NARROW_INPUT_CHANNELS = 4


def _lax_conv(x: Array, w: Array, stride: int, padding: Padding) -> Array:
    return lax.conv_general_dilated(x, w, (stride, stride), padding, dimension_numbers=("NHWC", "HWIO", "NHWC"))


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def xla_conv(x: Array, w: Array, stride: int, padding: Padding) -> Array:
    """XLA's NHWC convolution by an HWIO kernel, with the kernel gradient as one dot.

    XLA:CPU's own kernel gradient is a convolution whose window is the whole image, on
    activations first transposed to channels-major: 5 GFLOP/s and 40-60% of a training
    step (docs/PERFORMANCE.md). Here it is a per-image matrix product (`batched_gram`) of
    the input's patches, or of its padded self with the shifted output gradient; the input
    gradient is `_conv_input_grad`.
    """
    return _lax_conv(x, w, stride, padding)


def _xla_conv_fwd(x: Array, w: Array, stride: int, padding: Padding) -> tuple[Array, tuple[Array, Array]]:
    return _lax_conv(x, w, stride, padding), (x, w)


def _xla_conv_bwd(stride: int, padding: Padding, res: tuple[Array, Array], g: Array) -> tuple[Array, Array]:
    x, w = res
    kh, kw, cin, cout = w.shape
    if cin <= NARROW_INPUT_CHANNELS:
        g = materialize(g)
    dx = _conv_input_grad(g, w, x, stride, padding)
    (pt, pb), (pl, pr) = padding
    xp = jnp.pad(x, ((0, 0), (pt, pb), (pl, pr), (0, 0))) if pt or pb or pl or pr else x
    n, ho, wo = g.shape[:3]
    hp, wp = xp.shape[1:3]
    if cout * hp * wp < IM2COL_COST * cin * ho * wo:
        # Fewer bytes to shift the output gradient than to gather input patches (a narrow or
        # equal-width output): tap (i, j) pairs xp[p] with g placed at offset (i, j) on xp's
        # grid (every stride-th position), so dw[i, j] = sum_p xp[p]^T g_ij[p].
        taps = [lax.pad(g, jnp.zeros((), g.dtype),
                        ((0, 0, 0), (i, hp - i - (ho - 1) * stride - 1, stride - 1),
                         (j, wp - j - (wo - 1) * stride - 1, stride - 1), (0, 0, 0)))
                for i in range(kh) for j in range(kw)]
        shifted = jnp.concatenate(taps, axis=-1).reshape(n, hp * wp, kh * kw * cout)
        dw = batched_gram(xp.reshape(n, hp * wp, cin), shifted)  # [cin, (i, j, o)]
        return dx, dw.reshape(cin, kh, kw, cout).transpose(1, 2, 0, 3).astype(w.dtype)
    patches = im2col(xp, kh, kw, stride)[:, :ho, :wo]
    dw = batched_gram(patches.reshape(n, ho * wo, -1), g.reshape(n, ho * wo, cout))
    return dx, dw.reshape(kh, kw, cin, cout).astype(w.dtype)


xla_conv.defvjp(_xla_conv_fwd, _xla_conv_bwd)


def _conv_input_grad(g: Array, w: Array, x: Array, stride: int, padding: Padding) -> Array:
    """The input gradient of `_lax_conv`: for a strided square conv with symmetric padding,
    the transposed convolution in its sub-pixel form (one stride-1 conv, then depth-to-space);
    otherwise XLA's own transpose. XLA:CPU's input gradient of a strided conv is an
    input-dilated convolution on a slow path: 14% of a W18-small train step at batch 32
    (docs/PERFORMANCE.md)."""
    (pt, pb), (pl, pr) = padding
    k = w.shape[0]
    if stride > 1 and w.shape[1] == k and pt == pb == pl == pr and pt <= k - 1:
        op_h = x.shape[1] - ((g.shape[1] - 1) * stride - 2 * pt + k)
        op_w = x.shape[2] - ((g.shape[2] - 1) * stride - 2 * pt + k)
        if 0 <= op_h < stride and 0 <= op_w < stride:
            return conv_transpose_subpixel(g, w, stride, pt, op_h, g.dtype, op_w)
    (dx,) = jax.linear_transpose(lambda x_: _lax_conv(x_, w, stride, padding), x)(g)
    return dx


def batched_gram(a: Array, b: Array, max_bytes: int = 64 << 20) -> Array:
    """sum_n a[n]^T @ b[n] for a [n, m, k], b [n, m, o]: one product per chunk of images, then
    their sum, with the wider of k and o as the product's minor dimension. XLA:CPU runs the
    single product that contracts all n*m rows 2-5x slower, and the narrow-minor one up to 4x
    slower (measured on the shapes of a training step, docs/PERFORMANCE.md)."""
    n, m, k = a.shape
    o = b.shape[-1]
    chunks = n
    while chunks > 1 and (chunks * k * o * 4 > max_bytes or n % chunks):
        chunks -= 1
    a, b = a.reshape(chunks, -1, k), b.reshape(chunks, -1, o)
    if k >= o:
        return jnp.einsum("cmo,cmk->cok", b, a).sum(0).T
    return jnp.einsum("cmk,cmo->cko", a, b).sum(0)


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


def materialize(x: Array) -> Array:
    """x, stored once where it is computed, and in a gradient its cotangent too.

    XLA:CPU fuses an elementwise sum into every consumer and recomputes it there. For a sum
    of upsampled maps read by BatchNorm's statistics, its normalisation, the ReLU and, in the
    backward pass, by each map's adjoint, that meant 5-10 re-reads of every term: 20% of a
    W18-small train step (docs/PERFORMANCE.md). The barrier keeps the sum a buffer of its own.
    """
    return lax.optimization_barrier(x)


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


def conv_transpose_subpixel(x: Array, kernel: Array, s: int, p: int, op: int, dtype: Dtype,
                            op_w: int | None = None) -> Array:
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
    op_w = op if op_w is None else op_w  # output_padding along the width, if it differs
    hout, wout = (h - 1) * s - 2 * p + k + op, (w - 1) * s - 2 * p + k + op_w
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
    if size[0] % h == 0 and size[1] % w == 0:
        return _upsample_axis(_upsample_axis(x, size[0] // h, 1), size[1] // w, 2)
    return jax.image.resize(x, (n, size[0], size[1], c), "bilinear", antialias=False)


def _phase_offset(r: int, s: int) -> float:
    """Where output s*i + r of a half-pixel upsampling by s samples, relative to input i."""
    return (r + 0.5) / s - 0.5


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def _upsample_axis(x: Array, s: int, axis: int) -> Array:
    """Half-pixel bilinear upsampling by an integer factor `s` along `axis`, as a two-tap
    stencil: output s*i + r samples input i + f_r, f_r = (r + 0.5)/s - 0.5, so it blends x[i]
    with x[i-1] (f_r < 0) or x[i+1] (f_r > 0); the edges repeat (PyTorch clamps the source
    coordinate there). jax.image.resize computes the same values as a dense [out, in] matrix
    product per axis, 8-56 multiply-adds per output instead of 2 (docs/PERFORMANCE.md).

    The gradient is the adjoint stencil, written out: autodiff of the edge padding and the
    phase interleave made several full-size passes over the cotangent.
    """
    if s == 1:
        return x
    n = x.shape[axis]
    xp = jnp.pad(x, _axis_pad(x.ndim, axis, 1, 1), mode="edge")
    prev, nxt = lax.slice_in_dim(xp, 0, n, axis=axis), lax.slice_in_dim(xp, 2, n + 2, axis=axis)
    phases = []
    for r in range(s):
        f = _phase_offset(r, s)
        phases.append(x if f == 0 else (1 - abs(f)) * x + abs(f) * (prev if f < 0 else nxt))
    y = jnp.stack(phases, axis=axis + 1)
    return y.reshape(*x.shape[:axis], n * s, *x.shape[axis + 1:])


def _axis_pad(ndim: int, axis: int, lo: int, hi: int) -> list[tuple[int, int]]:
    pad = [(0, 0)] * ndim
    pad[axis] = (lo, hi)
    return pad


def _upsample_axis_fwd(x: Array, s: int, axis: int) -> tuple[Array, None]:
    return _upsample_axis(x, s, axis), None


def _upsample_axis_bwd(s: int, axis: int, _: None, g: Array) -> tuple[Array]:
    if s == 1:
        return (g,)
    n = g.shape[axis] // s
    g = g.reshape(*g.shape[:axis], n, s, *g.shape[axis + 1:])
    centre = to_prev = to_next = 0.0
    for r in range(s):
        f = _phase_offset(r, s)
        gr = lax.index_in_dim(g, r, axis=axis + 1, keepdims=False)
        centre = centre + (1 - abs(f)) * gr
        if f < 0:
            to_prev = to_prev + abs(f) * gr  # belongs to x[i-1]; x[0] itself at i = 0
        elif f > 0:
            to_next = to_next + f * gr  # belongs to x[i+1]; x[n-1] itself at i = n-1
    nd, sl = centre.ndim, lax.slice_in_dim
    dx = (centre
          + jnp.pad(sl(to_prev, 1, n, axis=axis), _axis_pad(nd, axis, 0, 1))
          + jnp.pad(sl(to_prev, 0, 1, axis=axis), _axis_pad(nd, axis, 0, n - 1))
          + jnp.pad(sl(to_next, 0, n - 1, axis=axis), _axis_pad(nd, axis, 1, 0))
          + jnp.pad(sl(to_next, n - 1, n, axis=axis), _axis_pad(nd, axis, n - 1, 0)))
    return (dx,)


_upsample_axis.defvjp(_upsample_axis_fwd, _upsample_axis_bwd)


def fit_to(x: Array, size: tuple[int, int]) -> Array:
    """Crop (bottom/right) or edge-pad an NHWC map to `size`; top-left pixels stay aligned."""
    h, w = size
    x = x[:, :h, :w]
    ph, pw = h - x.shape[1], w - x.shape[2]
    if ph or pw:
        x = jnp.pad(x, ((0, 0), (0, ph), (0, pw), (0, 0)), mode="edge")
    return x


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
