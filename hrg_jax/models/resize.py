"""Half-pixel bilinear resizing with PyTorch's numerics (docs/FACTS.md §4), integer factors as a
two-tap stencil with its adjoint written out, and map size fitting."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array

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
