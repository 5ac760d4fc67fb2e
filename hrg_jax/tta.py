"""Test-time symmetry: the network run on turned and mirrored copies of an image, its maps
turned back and averaged (pure, under ``jit``).

A grasp map is equivariant under the square's symmetries up to its angle: turning the image by
``k`` quarter turns adds ``k pi/2`` to every grasp angle, so (cos 2a, sin 2a) change sign
``k`` times; a left-right mirror takes ``a`` to ``-a``, so sin 2a changes sign. Q and the
opening do not change. Averaging the maps over a group of these transforms gives maps that are
exactly equivariant under the group, whatever the network (tests/test_tta.py checks it).

A group may also zoom (``d4_zoom``, or ``G@S/S/...`` for any group G and zooms S): each
transform's image is magnified by S about its centre (bilinear, edges replicated as the
training augmentation's), its maps taken back (an opening seen S times as wide is S times
narrower) and averaged with weights where they cover the image (a zoom above 1 sees only
the image's centre). A zoom is not a symmetry of the maps: averaged maps are not equivariant
under it, it only averages the network over the scales the training augmentation drew.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np



class Transform(NamedTuple):
    """Quarter turns counter-clockwise as displayed, mirrored left-right first, then magnified
    ``zoom`` times about the centre."""

    turns: int
    mirror: bool
    zoom: float = 1.0


def _times(group: tuple[Transform, ...], zooms: tuple[float, ...]) -> tuple[Transform, ...]:
    return tuple(Transform(t.turns, t.mirror, z) for z in zooms for t in group)


_D4 = tuple(Transform(k, m) for m in (False, True) for k in range(4))
GROUPS: dict[str, tuple[Transform, ...]] = {
    "none": (Transform(0, False),),
    "mirror": (Transform(0, False), Transform(0, True)),
    "rot4": tuple(Transform(k, False) for k in range(4)),
    "d4": _D4,
    # d4 at the training augmentation's scales, its 0.9-1.1 (hrg_jax.data.augment.AffineRanges)
    "d4_zoom": _times(_D4, (1.0, 0.9, 1.1)),
}


def check_group(name: str) -> tuple[Transform, ...]:
    """The transforms of a group name (or ``G@S/S/...``: group G at the zooms 1, S, S, ...),
    or a clear error naming the choices."""
    base, sep, zooms = name.partition("@")
    if base not in GROUPS:
        raise ValueError(f"test-time symmetry {name!r}: expected one of {', '.join(GROUPS)} "
                         "(or G@S/S/...: group G at zooms S)")
    if not sep:
        return GROUPS[base]
    try:
        scales = tuple(float(z) for z in zooms.split("/"))
    except ValueError:
        scales = ()
    if not scales or not all(0.25 <= z <= 4 for z in scales) or any(t.zoom != 1 for t in GROUPS[base]):
        raise ValueError(f"test-time symmetry {name!r}: expected {base}@S/S/... with zooms S in [0.25, 4] "
                         f"of a group without zooms ({', '.join(n for n, g in GROUPS.items() if all(t.zoom == 1 for t in g))})")
    return _times(GROUPS[base], tuple(dict.fromkeys((1.0, *scales))))


def zoom_matrix(size: int, zoom: float, inverse: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """[size, size] bilinear weights that magnify a row (or column) of ``size`` px ``zoom``
    times about its centre, and which output pixels they cover ([size] bool). ``inverse``:
    the map back, from the magnified row to the image's; its pixels seen outside the
    magnified row are not covered (zero weights). Forward, a sample outside the row takes the
    edge pixel (cv2's BORDER_REPLICATE, as the training augmentation)."""
    c = (size - 1) / 2.0
    out = np.arange(size, dtype=np.float64)
    src = c + (out - c) * zoom if inverse else c + (out - c) / zoom
    covered = (src >= -1e-6) & (src <= size - 1 + 1e-6)
    src = np.clip(src, 0.0, size - 1.0)
    lo = np.floor(src).astype(np.int64)
    hi = np.minimum(lo + 1, size - 1)
    frac = src - lo
    mat = np.zeros((size, size), np.float64)
    np.add.at(mat, (np.arange(size), lo), 1.0 - frac)
    np.add.at(mat, (np.arange(size), hi), frac)
    if inverse:
        mat[~covered] = 0.0
    else:
        covered[:] = True
    return mat.astype(np.float32), covered


def transform_images(images: Any, k: int, mirror: bool, zoom: float = 1.0) -> Any:
    """Images [N, H, W, C] mirrored left-right (if ``mirror``), turned ``k`` quarter turns,
    then magnified ``zoom`` times about the centre (square images)."""
    import jax.numpy as jnp  # on use: the config imports GROUPS without jax

    x = images[:, :, ::-1] if mirror else images
    x = jnp.rot90(x, k % 4, axes=(1, 2))
    if zoom == 1.0:
        return x
    mat = jnp.asarray(zoom_matrix(x.shape[1], zoom)[0])
    return jnp.einsum("ip,jq,npqc->nijc", mat, mat, x.astype(jnp.float32)).astype(x.dtype)


def unzoom_maps(maps: Mapping[str, Any], zoom: float) -> tuple[dict[str, Any], Any]:
    """Maps [N, H, W] of an image magnified ``zoom`` times, back at the image's scale (the
    opening ``zoom`` times narrower), and the weight [H, W] of each pixel (1 where the
    magnified image saw it, 0 where it did not)."""
    import jax.numpy as jnp

    size = next(iter(maps.values())).shape[1]
    mat, covered = zoom_matrix(size, zoom, inverse=True)
    mat = jnp.asarray(mat)
    out = {n: jnp.einsum("ip,jq,npq->nij", mat, mat, m) for n, m in maps.items()}
    out["width"] = out["width"] / zoom
    return out, jnp.asarray(np.outer(covered, covered).astype(np.float32))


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
    if transforms == (Transform(0, False),):
        return dict(forward(images))  # the plain forward pass, bit for bit
    if all(t.zoom == 1.0 for t in transforms):  # a symmetry group: the plain mean, as it always was
        total: dict[str, Any] | None = None
        for k, mirror, _ in transforms:
            out = forward(transform_images(images, k, mirror))
            maps = untransform_maps({n: out[n] for n in ("pos", "cos", "sin", "width")}, k, mirror)
            total = maps if total is None else {n: total[n] + maps[n] for n in maps}
        assert total is not None
        return {n: v / len(transforms) for n, v in total.items()}
    sums: dict[str, Any] = {}
    weight: Any = 0.0
    for k, mirror, zoom in transforms:
        out = forward(transform_images(images, k, mirror, zoom))
        maps = {n: out[n] for n in ("pos", "cos", "sin", "width")}
        cover: Any = 1.0
        if zoom != 1.0:
            maps, cover = unzoom_maps(maps, zoom)
        maps = untransform_maps(maps, k, mirror)  # the zoom is about the centre: it commutes
        sums = {n: sums.get(n, 0.0) + cover * maps[n] for n in maps}
        weight = weight + cover
    return {n: v / weight for n, v in sums.items()}
