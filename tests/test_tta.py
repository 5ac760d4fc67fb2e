"""Test-time symmetry (hrg_jax.tta): maps turned back with the right angle signs, and averaged
maps exactly equivariant under their group whatever the network."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrg_jax import models
from hrg_jax.data.augment import rot90_image, rot90_rects
from hrg_jax.grasp import draw_targets, wrap_angle
from hrg_jax.tta import GROUPS, check_group, symmetric_forward, transform_images, unzoom_maps, untransform_maps

SIZE = 24
RECTS = np.array([[8.0, 12.0, 0.4, 9.0, 4.0], [15.0, 6.0, -1.1, 7.0, 3.0], [17.0, 17.0, 1.3, 6.0, 3.0]], np.float32)


def mirror_rects(rects: np.ndarray, size: int) -> np.ndarray:
    """Rectangles after a left-right mirror: column reflected, angle negated."""
    r = np.array(rects, np.float32, copy=True)
    r[:, 1] = size - 1 - r[:, 1]
    r[:, 2] = wrap_angle(-r[:, 2])
    return r


def batched(maps: dict[str, np.ndarray]) -> dict[str, jax.Array]:
    return {k: jnp.asarray(v)[None] for k, v in maps.items()}


@pytest.mark.parametrize("k", [0, 1, 2, 3])
@pytest.mark.parametrize("mirror", [False, True])
def test_untransform_takes_the_transformed_labels_back_to_the_images_labels(k: int, mirror: bool) -> None:
    rects = mirror_rects(RECTS, SIZE) if mirror else RECTS
    rects = rot90_rects(rects, k, SIZE)  # the labels of transform_images(image, k, mirror)
    seen = draw_targets(rects, (SIZE, SIZE))
    back = untransform_maps(batched(seen), k, mirror)
    want = draw_targets(RECTS, (SIZE, SIZE))
    assert want["pos"].sum() > 20
    for name in want:
        np.testing.assert_allclose(np.asarray(back[name][0]), want[name], atol=1e-5, err_msg=name)


def test_transform_images_turns_like_the_loaders_quarter_turns() -> None:
    img = np.random.default_rng(0).normal(size=(SIZE, SIZE, 3)).astype(np.float32)
    for k in range(4):
        np.testing.assert_array_equal(np.asarray(transform_images(jnp.asarray(img)[None], k, False))[0],
                                      rot90_image(img, k))


def lopsided(images: jax.Array) -> dict[str, jax.Array]:
    """A forward pass that favours one corner and one direction: far from equivariant."""
    n, h, w, _ = images.shape
    rows = jnp.arange(h, dtype=jnp.float32)[None, :, None] / h
    cols = jnp.arange(w, dtype=jnp.float32)[None, None, :] / w
    shifted = jnp.roll(images, 1, axis=2)
    return {"pos": jax.nn.sigmoid(images[..., 0] + 2 * cols - rows), "cos": jnp.tanh(shifted[..., 1] + cols),
            "sin": jnp.tanh(images[..., 2] * rows - 0.5), "width": jax.nn.sigmoid(images[..., 0] * cols + rows)}


@pytest.mark.parametrize("group", ["mirror", "rot4", "d4"])
def test_the_group_average_is_equivariant_under_its_group(group: str) -> None:
    x = jax.random.normal(jax.random.PRNGKey(0), (2, SIZE, SIZE, 3))
    maps = symmetric_forward(lopsided, x, group)
    for k, mirror, _ in GROUPS[group][1:]:
        back = untransform_maps(symmetric_forward(lopsided, transform_images(x, k, mirror), group), k, mirror)
        for name in maps:
            np.testing.assert_allclose(np.asarray(back[name]), np.asarray(maps[name]), atol=1e-5,
                                       err_msg=f"{name} under {k} turns, mirror {mirror}")
    # the forward pass alone is not: the same check on it fails by far
    k1, m1, _ = GROUPS[group][1]
    plain, moved = lopsided(x), untransform_maps(lopsided(transform_images(x, k1, m1)), k1, m1)
    assert max(float(jnp.abs(plain[n] - moved[n]).max()) for n in plain) > 0.3


def test_a_network_runs_under_the_average() -> None:
    module = models.get("ggcnn", 3)
    x = jax.random.normal(jax.random.PRNGKey(0), (2, SIZE, SIZE, 3))
    variables = module.init(jax.random.PRNGKey(1), x, train=False)
    maps = jax.jit(lambda im: symmetric_forward(lambda y: module.apply(variables, y, train=False), im, "d4"))(x)
    assert set(maps) == {"pos", "cos", "sin", "width"}
    assert all(m.shape == (2, SIZE, SIZE) and bool(jnp.isfinite(m).all()) for m in maps.values())


def test_none_is_the_plain_forward_and_bad_names_fail_clearly() -> None:
    x = jnp.ones((1, 8, 8, 3))
    forward = lambda im: {n: im[..., 0] * (i + 1) for i, n in enumerate(("pos", "cos", "sin", "width"))}
    out = symmetric_forward(forward, x, "none")
    for name, want in forward(x).items():
        np.testing.assert_array_equal(np.asarray(out[name]), np.asarray(want))
    with pytest.raises(ValueError, match="expected one of none, mirror, rot4, d4"):
        symmetric_forward(forward, x, "d8")
    with pytest.raises(ValueError, match="square"):
        symmetric_forward(forward, jnp.ones((1, 8, 6, 3)), "rot4")


def pointwise(images: jax.Array) -> dict[str, jax.Array]:
    """A forward pass that reads each pixel alone (equivariant under any turn or zoom, but for its
    angle and opening): Q is channel 0, the opening a constant 0.4."""
    return {"pos": images[..., 0], "cos": jnp.zeros_like(images[..., 0]), "sin": jnp.zeros_like(images[..., 0]),
            "width": jnp.full_like(images[..., 0], 0.4)}


def test_a_zoom_and_its_map_back_take_a_pixel_home() -> None:
    size = 31
    rows, cols = np.mgrid[0:size, 0:size].astype(np.float32)
    ramp = (0.3 * rows - 0.2 * cols + 1.0)[None, :, :, None]  # bilinear sampling is exact on a plane
    for zoom in (0.8, 1.25):
        zoomed = np.asarray(transform_images(jnp.asarray(ramp), 0, False, zoom))
        c = (size - 1) / 2
        inner = slice(int(c - c / 2), int(c + c / 2) + 1)
        want = 1.0 + 0.3 * (c + (rows - c) / zoom) - 0.2 * (c + (cols - c) / zoom)
        np.testing.assert_allclose(zoomed[0, inner, inner, 0], want[inner, inner], atol=1e-4, err_msg=f"zoom {zoom}")
        back, cover = unzoom_maps({"pos": jnp.asarray(zoomed[..., 0]), "width": jnp.asarray(zoomed[..., 0])}, zoom)
        cover = np.asarray(cover)
        assert cover.all() if zoom < 1 else (cover[inner, inner].all() and not cover[0, 0])
        np.testing.assert_allclose(np.asarray(back["pos"])[0, inner, inner], ramp[0, inner, inner, 0], atol=1e-4)
        # an opening seen zoom times as wide is zoom times narrower in the image
        np.testing.assert_allclose(np.asarray(back["width"])[0, inner, inner], ramp[0, inner, inner, 0] / zoom,
                                   atol=1e-4)
    np.testing.assert_array_equal(np.asarray(transform_images(jnp.asarray(ramp), 0, False, 1.0)), ramp)


def test_a_zoomed_group_averages_where_each_zoom_saw_the_pixel() -> None:
    size = 40
    rows, cols = np.mgrid[0:size, 0:size].astype(np.float32)
    smooth = np.sin(rows / 7.0) * np.cos(cols / 9.0)
    x = jnp.asarray(np.stack([smooth] * 3, -1)[None])
    transforms = check_group("d4@0.8/1.25")
    assert len(transforms) == 24 and sorted({t.zoom for t in transforms}) == [0.8, 1.0, 1.25]
    maps = symmetric_forward(pointwise, x, "d4@0.8/1.25")
    # Q back in place (a pointwise network's map is the image itself, from every transform)
    np.testing.assert_allclose(np.asarray(maps["pos"])[0, 4:-4, 4:-4], smooth[4:-4, 4:-4], atol=0.02)
    # the opening: the centre seen by all three zooms, the corner only by 0.8 and 1
    centre, corner = np.asarray(maps["width"])[0, size // 2, size // 2], np.asarray(maps["width"])[0, 0, 0]
    np.testing.assert_allclose(centre, 0.4 * np.mean([1.0, 1 / 0.8, 1 / 1.25]), rtol=1e-5)
    np.testing.assert_allclose(corner, 0.4 * np.mean([1.0, 1 / 0.8]), rtol=1e-5)
    assert GROUPS["d4_zoom"] == check_group("d4@0.9/1.1")


@pytest.mark.parametrize("name", ["d4@", "d4@0.1", "d4@x", "d4_zoom@1.2", "d8"])
def test_bad_zoom_groups_are_refused_by_name(name: str) -> None:
    with pytest.raises(ValueError, match="test-time symmetry"):
        check_group(name)
