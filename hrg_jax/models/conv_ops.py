"""Convolution kernels of the models: how each convolution is lowered for XLA:CPU, and the
gradients written out where XLA's own are slow (docs/PERFORMANCE.md).

`conv2d` is the one entry point the layers call; `conv_form` picks XLA's convolution or one
oneDNN dot (bfloat16 on CPU), `xla_conv` and `shift_conv` carry written-out gradients, and
`conv_transpose_subpixel` is PyTorch's ConvTranspose2d as a stride-1 conv.
"""
from __future__ import annotations

import contextlib
import contextvars
import functools
from typing import Any, Iterator

import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array
Dtype = Any
Padding = tuple[tuple[int, int], tuple[int, int]]

# A 16-bit convolution with fewer input or output channels than this runs as a float32 XLA
# convolution instead of a oneDNN dot: narrow dots leave the matrix unit mostly idle (GG-CNN's
# 8-32 channels ran 2-3x slower as dots, docs/PERFORMANCE.md; HRG-Net W48's are all wider), and a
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
        run = xla_conv if symbolic or macs >= MIN_PRODUCT_GRAD_MACS else lax_conv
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
# networks the written-out one is no faster and its slices double the train step's compile
# time (docs/PERFORMANCE.md, item 5).
MIN_PRODUCT_GRAD_MACS = 16_000_000

# im2col's patches cost about this many times their bytes against the shifted output
# gradient's: XLA copies each tap's slice, then concatenates the copies, where the shifted
# gradient's padding fuses into its concatenation (docs/PERFORMANCE.md, item 7).
IM2COL_COST = 2.5

# A conv on the network's input (depth, RGB, RGB-D) gets its output gradient stored before the
# kernel gradient's product: XLA:CPU otherwise fuses the BatchNorm backward into that skinny
# product ([k*k*cin, rows] x [rows, cout]) and re-reads the full-resolution maps for it many
# times over (docs/PERFORMANCE.md, item 9).
NARROW_INPUT_CHANNELS = 4

# With XLA's Eigen convolutions (hrg_jax.runtime.route_convolutions: CPUs without AVX-512) a
# k x k conv (k > 1, any stride) whose input and output are both wider than this keeps XLA's
# own kernel gradient, faster there than the product for HRNet's 3x3 convs (strided ones too)
# and for U-Net-sized ones, about even for GG-CNN's transposed conv (docs/PERFORMANCE.md, item
# 10). 1x1 convs, the input conv and GG-CNN's 4-channel heads keep the product (XLA's slower
# there), and so does everything under YNNPACK's convolutions, where XLA's is several times
# slower on large maps.
NARROW_CHANNELS = 4

# Which kernel gradient `xla_conv` writes for those wide k x k convs: "product" (the written-out
# one, every conv) or "xla" (XLA's own there). The caller that takes the gradient chooses, for
# the convolution library its process runs (training: hrg_jax.runtime.kernel_gradient_form), by
# tracing the gradient inside `kernel_gradients(form)`; nothing here reads the process's flags.
KERNEL_GRADIENTS = ("product", "xla")
_kernel_gradient: contextvars.ContextVar[str] = contextvars.ContextVar("kernel_gradient", default="product")


@contextlib.contextmanager
def kernel_gradients(form: str) -> Iterator[None]:
    """Gradients of `xla_conv` traced inside this block take the kernel-gradient ``form``
    ("product" or "xla", see KERNEL_GRADIENTS). Put it inside the traced function (around its
    jax.grad), so that the form is part of what the jitted function was traced with."""
    if form not in KERNEL_GRADIENTS:
        raise ValueError(f"kernel gradient form {form!r}: choose from {KERNEL_GRADIENTS}")
    token = _kernel_gradient.set(form)
    try:
        yield
    finally:
        _kernel_gradient.reset(token)


def lax_conv(x: Array, w: Array, stride: int, padding: Padding) -> Array:
    """XLA's own NHWC convolution by an HWIO kernel (with XLA's own gradient)."""
    return lax.conv_general_dilated(x, w, (stride, stride), padding, dimension_numbers=("NHWC", "HWIO", "NHWC"))


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def xla_conv(x: Array, w: Array, stride: int, padding: Padding) -> Array:
    """XLA's NHWC convolution by an HWIO kernel, with written-out gradients.

    XLA:CPU's own kernel gradient is a convolution whose window is the whole image: under
    YNNPACK's convolutions 5-30 GFLOP/s and 40-60% of a training step, and slow for 1x1 convs
    under Eigen's too (docs/PERFORMANCE.md items 5, 10). Those take a per-image matrix product
    (`batched_gram`) of the input's patches, or of its padded self with the shifted output
    gradient; under Eigen's, k x k convs of more than NARROW_CHANNELS channels keep XLA's own.
    The input gradient is `_conv_input_grad`.
    """
    return lax_conv(x, w, stride, padding)


def _xla_conv_fwd(x: Array, w: Array, stride: int, padding: Padding) -> tuple[Array, tuple[Array, Array]]:
    return lax_conv(x, w, stride, padding), (x, w)


def _xla_conv_bwd(stride: int, padding: Padding, res: tuple[Array, Array], g: Array) -> tuple[Array, Array]:
    x, w = res
    kh, kw, cin, cout = w.shape
    xla_kernel_grad = (kh > 1 or kw > 1) and min(cin, cout) > NARROW_CHANNELS and _kernel_gradient.get() == "xla"
    if xla_kernel_grad:
        # XLA transposes x and g to channels-major for this gradient; as stored buffers each is
        # one plain transpose, where XLA would fuse their producers (BatchNorm, ReLU, residual
        # sums) into the transposing copy (docs/PERFORMANCE.md, item 12).
        x, g = materialize(x), materialize(g)
    elif cin <= NARROW_INPUT_CHANNELS:
        g = materialize(g)
    dx = _conv_input_grad(g, w, x, stride, padding)
    if xla_kernel_grad:
        (dw,) = jax.linear_transpose(lambda w_: lax_conv(x, w_, stride, padding), w)(g)
        return dx, dw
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
    """The input gradient of `lax_conv`: for a strided square conv with symmetric padding,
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
    (dx,) = jax.linear_transpose(lambda x_: lax_conv(x_, w, stride, padding), x)(g)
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


def materialize(x: Array) -> Array:
    """x, stored once where it is computed, and in a gradient its cotangent too.

    XLA:CPU fuses an elementwise sum into every consumer and recomputes it there. For a sum
    of upsampled maps read by BatchNorm's statistics, its normalisation, the ReLU and, in the
    backward pass, by each map's adjoint, that meant 5-10 re-reads of every term: 20% of a
    W18-small train step (docs/PERFORMANCE.md). The barrier keeps the sum a buffer of its own.
    """
    return lax.optimization_barrier(x)
