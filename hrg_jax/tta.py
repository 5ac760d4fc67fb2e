"""Test-time symmetry: the network run on turned and mirrored copies of an image, its maps
turned back and averaged (pure, under ``jit``).

A grasp map is equivariant under the square's symmetries up to its angle: turning the image by
``k`` quarter turns adds ``k pi/2`` to every grasp angle, so (cos 2a, sin 2a) change sign
``k`` times; a left-right mirror takes ``a`` to ``-a``, so sin 2a changes sign. Q and the
opening do not change. Averaging the maps over a group of these transforms gives maps that are
exactly equivariant under the group, whatever the network (tests/test_tta.py checks it).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

# (quarter turns counter-clockwise as displayed, mirrored left-right first)
Transform = tuple[int, bool]
GROUPS: dict[str, tuple[Transform, ...]] = {
    "none": ((0, False),),
    "mirror": ((0, False), (0, True)),
    "rot4": tuple((k, False) for k in range(4)),
    "d4": tuple((k, m) for m in (False, True) for k in range(4)),
}


def check_group(name: str) -> tuple[Transform, ...]:
    """The transforms of a group name, or a clear error naming the choices."""
    if name not in GROUPS:
        raise ValueError(f"test-time symmetry {name!r}: expected one of {', '.join(GROUPS)}")
    return GROUPS[name]


def transform_images(images: Any, k: int, mirror: bool) -> Any:
    """Images [N, H, W, C] mirrored left-right (if ``mirror``), then turned ``k`` quarter turns."""
    import jax.numpy as jnp  # on use: the config imports GROUPS without jax

    x = images[:, :, ::-1] if mirror else images
    return jnp.rot90(x, k % 4, axes=(1, 2))


def untransform_maps(maps: Mapping[str, Any], k: int, mirror: bool) -> dict[str, Any]:
    """Maps {pos, cos, sin, width} [N, H, W] of a transformed image, back in the image's frame
    with its angles: the inverse of ``transform_images`` on the pixels, and on the angle."""
    import jax.numpy as jnp

    def back(m: Any) -> Any:
        m = jnp.rot90(m, -(k % 4), axes=(1, 2))
        return m[:, :, ::-1] if mirror else m

    turn = -1.0 if k % 2 else 1.0  # 2a shifted by k pi
    out = {name: back(m) for name, m in maps.items()}
    out["cos"] = turn * out["cos"]
    out["sin"] = (-turn if mirror else turn) * out["sin"]
    return out


def symmetric_forward(forward: Callable[[Any], Mapping[str, Any]], images: Any, group: str) -> dict[str, Any]:
    """The mean over ``group`` of the maps ``forward`` gives on each transformed copy, each
    turned back (``forward`` maps images [N, H, W, C] to {pos, cos, sin, width} [N, H, W]).
    Square images only (a quarter turn must keep the shape); "none" is ``forward`` itself."""
    transforms = check_group(group)
    if len(transforms) > 1 and images.shape[1] != images.shape[2]:
        raise ValueError(f"test-time symmetry {group!r} needs square images, got {images.shape[1]}x{images.shape[2]}")
    if transforms == ((0, False),):
        return dict(forward(images))  # the plain forward pass, bit for bit
    total: dict[str, Any] | None = None
    for k, mirror in transforms:
        out = forward(transform_images(images, k, mirror))
        maps = untransform_maps({n: out[n] for n in ("pos", "cos", "sin", "width")}, k, mirror)
        total = maps if total is None else {n: total[n] + maps[n] for n in maps}
    assert total is not None
    return {n: v / len(transforms) for n, v in total.items()}
