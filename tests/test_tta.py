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
from hrg_jax.tta import GROUPS, symmetric_forward, transform_images, untransform_maps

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
    for k, mirror in GROUPS[group][1:]:
        back = untransform_maps(symmetric_forward(lopsided, transform_images(x, k, mirror), group), k, mirror)
        for name in maps:
            np.testing.assert_allclose(np.asarray(back[name]), np.asarray(maps[name]), atol=1e-5,
                                       err_msg=f"{name} under {k} turns, mirror {mirror}")
    # the forward pass alone is not: the same check on it fails by far
    plain, moved = lopsided(x), untransform_maps(lopsided(transform_images(x, *GROUPS[group][1])), *GROUPS[group][1])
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
