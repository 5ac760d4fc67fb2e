"""Grasp representation: corners, target maps, decoding (paper §II-A, docs/FACTS.md §1)."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrg_jax.grasp import (
    ANGLE_POWER,
    JAW_RATIO,
    Q_SIGMA,
    WIDTH_SCALE,
    Decoding,
    corners_to_rect,
    decode,
    decode_batch,
    decode_with_scores,
    draw_targets,
    gaussian_blur,
    rect_to_corners,
    spec_decoding,
    wrap_angle,
)
from hrg_jax.metrics import grasp_correct, rect_iou


def test_wrap_angle_range_and_values() -> None:
    a = np.array([-math.pi / 2, math.pi / 2, math.pi, 3.0, -3.0, 0.1])
    w = wrap_angle(a)
    assert np.all(w >= -math.pi / 2) and np.all(w < math.pi / 2)
    np.testing.assert_allclose(w, [-math.pi / 2, -math.pi / 2, 0.0, 3.0 - math.pi, math.pi - 3.0, 0.1], atol=1e-12)


def test_opening_direction_convention() -> None:
    # angle = +pi/4 is counter-clockwise on the displayed image: the opening points up-right.
    rect = np.array([50.0, 50.0, math.pi / 4, 20.0, 4.0])
    c = rect_to_corners(rect)
    opening = c[1] - c[0]  # Cornell order: edge 0->1 along the opening, 1->2 a jaw
    jaw = c[2] - c[1]
    np.testing.assert_allclose(np.linalg.norm(opening), 20.0)
    np.testing.assert_allclose(np.linalg.norm(jaw), 4.0)
    unit = opening / 20.0
    np.testing.assert_allclose(unit, [-math.sin(math.pi / 4), math.cos(math.pi / 4)], atol=1e-12)
    assert unit[0] < 0 and unit[1] > 0  # row decreases (up), col increases (right)


def test_corners_roundtrip_numpy_and_jax() -> None:
    rng = np.random.default_rng(0)
    rects = np.stack(
        [rng.uniform(0, 200, 100), rng.uniform(0, 200, 100), rng.uniform(-math.pi / 2, math.pi / 2, 100),
         rng.uniform(1, 100, 100), rng.uniform(1, 100, 100)], -1)
    back = corners_to_rect(rect_to_corners(rects))
    np.testing.assert_allclose(back[:, [0, 1, 3, 4]], rects[:, [0, 1, 3, 4]], atol=1e-9)
    np.testing.assert_allclose(np.cos(2 * back[:, 2]), np.cos(2 * rects[:, 2]), atol=1e-9)
    back_j = jax.jit(lambda r: corners_to_rect(rect_to_corners(r)))(jnp.asarray(rects, jnp.float32))
    np.testing.assert_allclose(np.asarray(back_j), back, atol=1e-3)
    # Any cyclic shift by two corners (the other jaw first) is the same rectangle.
    shifted = corners_to_rect(np.roll(rect_to_corners(rects), 2, axis=-2))
    np.testing.assert_allclose(shifted, back, atol=1e-9)


def test_draw_targets_centre_third_and_values() -> None:
    rect = np.array([[30.0, 40.0, 0.0, 30.0, 6.0]])  # horizontal opening, 30 px long, jaws 6 px
    maps = draw_targets(rect, (64, 80))
    pos = maps["pos"]
    rows, cols = np.nonzero(pos)
    # centre third: |d_col| <= 5, |d_row| <= 3
    assert cols.min() == 35 and cols.max() == 45
    assert rows.min() == 27 and rows.max() == 33
    np.testing.assert_allclose(maps["cos"][pos > 0], 1.0)
    np.testing.assert_allclose(maps["sin"][pos > 0], 0.0, atol=1e-7)
    np.testing.assert_allclose(maps["width"][pos > 0], 30.0 / WIDTH_SCALE)
    assert maps["pos"].dtype == np.float32


def test_draw_targets_overwrite_clip_and_bad_rects() -> None:
    rects = np.array(
        [[20.0, 20.0, 0.0, 60.0, 10.0],
         [20.0, 20.0, math.pi / 4, 400.0, 10.0],  # later overwrites; width clipped to 1
         [np.nan, 5.0, 0.0, 5.0, 5.0],
         [10.0, 10.0, 0.0, 0.0, 5.0]])
    maps = draw_targets(rects, (40, 40))
    assert maps["width"][20, 20] == 1.0
    np.testing.assert_allclose(maps["sin"][20, 20], 1.0, atol=1e-6)  # sin(2*pi/4)
    assert maps["pos"][10, 10] == 0.0  # zero-length rectangle ignored
    # a sub-pixel rectangle still marks its centre pixel
    tiny = draw_targets(np.array([[7.2, 9.4, 0.3, 0.5, 0.5]]), (16, 16))
    assert tiny["pos"].sum() == 1.0 and tiny["pos"][7, 9] == 1.0


def _third(row: float, col: float, angle: float, length: float, jaw: float,
           shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One rectangle's centre third (its centre pixel always in), and each pixel's offset along
    the opening and across it."""
    height, width = shape
    rr, cc = np.meshgrid(np.arange(height) - row, np.arange(width) - col, indexing="ij")
    along = rr * -np.sin(angle) + cc * np.cos(angle)
    across = rr * np.cos(angle) + cc * np.sin(angle)
    inside = (np.abs(along) <= length / 6 + 1e-9) & (np.abs(across) <= jaw / 2 + 1e-9)
    ri, ci = int(round(row)), int(round(col))
    if 0 <= ri < height and 0 <= ci < width:
        inside[ri, ci] = True
    return inside, along, across


def _draw_targets_loop(rects: np.ndarray, shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """The rule of draw_targets written one rectangle at a time, later ones painted over."""
    maps = {k: np.zeros(shape, np.float32) for k in ("pos", "cos", "sin", "width")}
    for row, col, angle, length, jaw in np.asarray(rects, np.float64):
        if not (np.isfinite([row, col, angle, length, jaw]).all() and length > 0 and jaw > 0):
            continue
        inside, along, across = _third(row, col, angle, length, jaw, shape)
        values = (1.0, np.cos(2 * angle), np.sin(2 * angle), min(max(length / WIDTH_SCALE, 0.0), 1.0))
        for key, value in zip(("pos", "cos", "sin", "width"), values):
            maps[key][inside] = value
    return maps


def test_draw_targets_equals_painting_one_rectangle_at_a_time() -> None:
    rng = np.random.default_rng(3)
    shape = (48, 56)
    for n in (1, 7, 150):  # 150: several chunks, overlaps across chunk borders
        rects = np.stack([rng.uniform(-8, 60, n), rng.uniform(-8, 64, n), rng.uniform(-2, 2, n),
                          rng.uniform(0.2, 80, n), rng.uniform(0.2, 20, n)], axis=1)
        rects[::11, 3] = -1.0  # ignored
        rects[::13, 0] = np.nan
        rects[::17, :2] = np.round(rects[::17, :2]) + 0.5  # centres on pixel halves: rounding ties
        got, want = draw_targets(rects, shape), _draw_targets_loop(rects, shape)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key], err_msg=f"{key}, {n} rectangles")
    assert draw_targets(np.zeros((0, 5)), shape)["pos"].sum() == 0


def _gaussian_q_loop(rects: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """q_target "gaussian" written one rectangle at a time: the largest bump over the pixels
    each rectangle fills (sigma a twelfth of the opening along it, a quarter of the jaw across)."""
    q = np.zeros(shape, np.float64)
    for row, col, angle, length, jaw in np.asarray(rects, np.float64):
        if not (np.isfinite([row, col, angle, length, jaw]).all() and length > 0 and jaw > 0):
            continue
        inside, along, across = _third(row, col, angle, length, jaw, shape)
        bump = np.exp(-0.5 * ((along / max(length / 12, 0.5)) ** 2 + (across / max(jaw / 4, 0.5)) ** 2))
        q = np.where(inside, np.maximum(q, bump), q)
    return q.astype(np.float32)


def test_gaussian_q_target_peaks_at_the_centres_on_the_same_pixels() -> None:
    rng = np.random.default_rng(4)
    shape = (48, 56)
    for n in (1, 9, 150):
        rects = np.stack([rng.uniform(-8, 60, n), rng.uniform(-8, 64, n), rng.uniform(-2, 2, n),
                          rng.uniform(0.2, 80, n), rng.uniform(0.2, 20, n)], axis=1)
        rects[::11, 3] = -1.0
        third, gauss = draw_targets(rects, shape), draw_targets(rects, shape, q_target="gaussian")
        for key in ("cos", "sin", "width"):  # the angle and opening targets are the third's
            np.testing.assert_array_equal(gauss[key], third[key], err_msg=key)
        np.testing.assert_array_equal(gauss["pos"] > 0, third["pos"] > 0)
        np.testing.assert_allclose(gauss["pos"], _gaussian_q_loop(rects, shape), rtol=1e-6, atol=1e-7)
    one = draw_targets(np.array([[30.0, 40.0, 0.0, 30.0, 6.0]]), (64, 80), q_target="gaussian")["pos"]
    assert one[30, 40] == 1.0 and one.max() == 1.0
    np.testing.assert_allclose(one[30, 45], np.exp(-2.0), rtol=1e-6)  # the third's end: 5 px = 2 sigma
    np.testing.assert_allclose(one[33, 40], np.exp(-2.0), rtol=1e-6)  # the jaw's edge: 3 px = 2 sigma
    with pytest.raises(ValueError, match="q_target 'disc'"):
        draw_targets(np.array([[30.0, 40.0, 0.0, 30.0, 6.0]]), (64, 80), q_target="disc")


def test_gaussian_blur_matches_reference_and_preserves_mass() -> None:
    img = np.zeros((41, 41), np.float32)
    img[20, 20] = 1.0
    out = np.asarray(gaussian_blur(jnp.asarray(img), 2.0))
    np.testing.assert_allclose(out.sum(), 1.0, atol=1e-5)
    x = np.arange(-20, 21)
    g = np.exp(-0.5 * (x / 2.0) ** 2)
    g /= g[np.abs(x) <= 8].sum()
    expected = np.outer(g, g) * (np.abs(x)[:, None] <= 8) * (np.abs(x)[None, :] <= 8)
    np.testing.assert_allclose(out, expected, atol=1e-6)


def _decode_and_score(rects: np.ndarray, shape: tuple[int, int], max_grasps: int) -> tuple[np.ndarray, np.ndarray]:
    maps = draw_targets(rects, shape)
    out = jax.jit(lambda m: decode(**m, max_grasps=max_grasps))({k: jnp.asarray(v) for k, v in maps.items()})
    return np.asarray(out[0]), np.asarray(out[1])


@pytest.mark.parametrize("angle", [-1.5, -0.7, 0.0, 0.4, 1.2, math.pi / 2 - 1e-3])
def test_decode_of_encode_single_rect_is_correct(angle: float) -> None:
    rect = np.array([[40.0, 52.0, angle, 45.0, 18.0]])
    pred, valid = _decode_and_score(rect, (96, 112), max_grasps=1)
    assert valid[0]
    np.testing.assert_allclose(pred[0, :2], rect[0, :2], atol=1.0)
    diff = abs(wrap_angle(pred[0, 2] - angle))
    assert diff < math.radians(3)
    np.testing.assert_allclose(pred[0, 3], 45.0, rtol=0.05)
    correct = grasp_correct(pred[None], valid[None], rect[None].astype(np.float32), np.ones((1, 1), bool))
    assert bool(correct[0])


def test_decode_jaw_is_the_openings_given_share() -> None:
    """jaw = opening / 2 by default (the field's decoder); jaw_ratio moves the jaw alone."""
    rect = np.array([[40.0, 52.0, 0.4, 20.0, 17.0]])  # a small opening with a Cornell-like jaw
    maps = {k: jnp.asarray(v) for k, v in draw_targets(rect, (96, 112)).items()}
    half, half_ok = (np.asarray(a) for a in decode(**maps, max_grasps=1))
    wide, wide_ok = (np.asarray(a) for a in decode(**maps, max_grasps=1, jaw_ratio=0.85))
    assert half_ok[0] and wide_ok[0]
    np.testing.assert_allclose(half[0, 4], half[0, 3] / 2, rtol=1e-6)
    np.testing.assert_allclose(wide[0, 4], wide[0, 3] * 0.85, rtol=1e-6)
    assert np.array_equal(half[0, :4], wide[0, :4])
    # the label's jaw is 0.85 of its opening: half of it overlaps the label by about 10/17
    iou = [float(np.asarray(rect_iou(p[0], rect[0].astype(np.float32)))) for p in (half, wide)]
    assert iou[0] < 0.65 and iou[1] > 0.85


def test_decode_of_encode_multiple_rects_finds_each() -> None:
    rects = np.array([[25.0, 25.0, 0.3, 40.0, 12.0], [90.0, 30.0, -1.0, 30.0, 15.0], [60.0, 100.0, 1.3, 50.0, 20.0]])
    pred, valid = _decode_and_score(rects, (128, 128), max_grasps=5)
    assert valid.sum() == 3  # exactly three peaks, the other slots invalid
    for r in rects:
        ok = grasp_correct(pred[None], valid[None], r[None, None].astype(np.float32), np.ones((1, 1), bool))
        assert bool(ok[0]), f"no decoded grasp matches {r}"
    assert np.all(pred[~valid] == 0)


def test_decode_threshold_min_distance_and_order() -> None:
    pos = np.zeros((64, 64), np.float32)
    pos[10:15, 10:15] = 0.9
    pos[10:15, 20:25] = 0.8  # within min_distance of the first: suppressed
    pos[50:55, 50:55] = 0.6
    pos[50:55, 5:10] = 0.05  # below threshold
    z = np.zeros_like(pos)
    out = decode_with_scores(jnp.asarray(pos), jnp.asarray(z + 1), jnp.asarray(z), jnp.asarray(z + 0.2), max_grasps=4)
    valid = np.asarray(out.valid)
    assert valid.tolist() == [True, True, False, False]
    scores = np.asarray(out.scores)
    assert scores[0] > scores[1] > 0.2
    rects = np.asarray(out.rects)
    assert abs(rects[0, 0] - 12) <= 1 and abs(rects[0, 1] - 12) <= 2
    assert abs(rects[1, 0] - 52) <= 1 and abs(rects[1, 1] - 52) <= 1
    np.testing.assert_allclose(rects[:2, 3], 0.2 * WIDTH_SCALE, rtol=1e-5)
    np.testing.assert_allclose(rects[:2, 4], 0.1 * WIDTH_SCALE, rtol=1e-5)


def test_angle_power_ranks_a_peak_whose_angle_maps_agree_first() -> None:
    """Two peaks: A with the higher Q where the cos/sin maps cancel (rho ~0.1), B a little lower
    with one clear angle. By Q alone A is first; with angle_power 1 B is, its score still its Q."""
    size = 64
    rows, cols = np.mgrid[0:size, 0:size]
    bump = lambda r, c: np.exp(-((rows - r) ** 2 + (cols - c) ** 2) / 18.0)
    pos = (0.9 * bump(16, 16) + 0.8 * bump(46, 46)).astype(np.float32)
    cos = np.where(cols < 32, 0.1, 1.0).astype(np.float32)
    sin = np.zeros_like(cos)
    width = np.full_like(cos, 0.2)
    maps = [jnp.asarray(m) for m in (pos, cos, sin, width)]
    by_q = decode_with_scores(*maps, max_grasps=2)
    plain = decode_with_scores(*maps, max_grasps=2, angle_power=0.0)
    traced = jax.jit(lambda p: decode_with_scores(*maps, max_grasps=2, angle_power=p))
    by_q_jit = jax.jit(lambda: decode_with_scores(*maps, max_grasps=2))()
    # 0, given or traced, is the field's ranking exactly (eager against eager, jit against jit)
    for got, want in ((plain, by_q), (traced(jnp.float32(0.0)), by_q_jit)):
        for a, b in zip(got, want):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert tuple(np.asarray(by_q.rects[0, :2])) == (16.0, 16.0)
    for ranked in (decode_with_scores(*maps, max_grasps=2, angle_power=1.0), traced(jnp.float32(1.0))):
        assert tuple(np.asarray(ranked.rects[0, :2])) == (46.0, 46.0)
        assert tuple(np.asarray(ranked.rects[1, :2])) == (16.0, 16.0)
        np.testing.assert_allclose(np.asarray(ranked.scores), np.asarray(by_q.scores)[::-1], rtol=1e-6)


def test_decoding_is_read_from_model_json_as_a_run_writes_it() -> None:
    """A model.json without the fields reads as the field's decoder (150, 1/2, Q alone); one
    with them reads as written, and a run's config gives the record its model.json holds."""
    from hrg_jax.config import TrainConfig

    assert spec_decoding({}) == Decoding() == Decoding(WIDTH_SCALE, JAW_RATIO, ANGLE_POWER)
    assert (WIDTH_SCALE, JAW_RATIO, ANGLE_POWER) == (150.0, 0.5, 0.0)
    read = spec_decoding({"width_scale": 75, "jaw_ratio": 0.7, "angle_power": 0.25, "tta": "d4"})
    assert read == Decoding(75.0, 0.7, 0.25) and all(type(v) is float for v in read)
    cfg = TrainConfig(width_scale=75, jaw_ratio=0.7, angle_power=0.25)
    assert cfg.decoding == read and spec_decoding(cfg.decoding._asdict()) == read
    # the record's fields are decode_with_scores' own keywords, so **decoding._asdict() reaches it
    maps = [jnp.zeros((16, 16)).at[6:10, 6:10].set(1.0), jnp.ones((16, 16)), jnp.zeros((16, 16)),
            jnp.full((16, 16), 0.2)]
    got = decode_with_scores(*maps, max_grasps=1, min_distance=2, **read._asdict())
    field = decode_with_scores(*maps, max_grasps=1, min_distance=2, **Decoding()._asdict())
    assert bool(got.valid[0]) and bool(field.valid[0])
    length, jaw = (float(v) for v in got.rects[0, 3:])
    np.testing.assert_allclose([length, jaw], [float(field.rects[0, 3]) * 75 / 150, 0.7 * length], rtol=1e-6)


def test_decode_no_peak_and_nan_maps_are_invalid() -> None:
    z = jnp.zeros((32, 32))
    _, valid = decode(z, z, z, z, max_grasps=2)
    assert not np.asarray(valid).any()
    nan = jnp.full((32, 32), jnp.nan)
    rects, valid = decode(nan, nan, nan, nan, max_grasps=2)
    assert not np.asarray(valid).any() and np.isfinite(np.asarray(rects)).all()


def test_decode_batch_vmap_shapes() -> None:
    rng = np.random.default_rng(1)
    maps = {k: jnp.asarray(rng.uniform(0, 1, (3, 48, 48)).astype(np.float32)) for k in ("pos", "cos", "sin", "width")}
    out = jax.jit(lambda m: decode_batch(m, max_grasps=4))(maps)
    assert out.rects.shape == (3, 4, 5) and out.valid.shape == (3, 4) and out.scores.shape == (3, 4)
    single = decode_with_scores(maps["pos"][1], maps["cos"][1], maps["sin"][1], maps["width"][1], max_grasps=4)
    np.testing.assert_allclose(np.asarray(out.rects[1]), np.asarray(single.rects), atol=1e-5)


def test_decode_peaks_follow_the_square_window_rule() -> None:
    """Peaks = local maxima of smoothed Q over the full (2d+1)^2 window (computed here the slow
    way, with scipy), above threshold, taken greedily with Chebyshev spacing > d. The decoder
    computes the window max as a row max then a column max; the peaks must be the same."""
    from scipy import ndimage

    rng = np.random.default_rng(7)
    for h, w, d in ((64, 80, 6), (96, 96, 20), (40, 30, 3)):
        pos = ndimage.gaussian_filter(rng.random((h, w)), 3).astype(np.float32)
        pos = (pos - pos.min()) / (pos.max() - pos.min())
        zeros = np.zeros_like(pos)
        dec = decode_with_scores(jnp.asarray(pos), jnp.asarray(zeros), jnp.asarray(zeros), jnp.asarray(zeros + 0.2),
                                 max_grasps=8, min_distance=d, threshold=0.2)
        q = np.asarray(gaussian_blur(jnp.asarray(pos), Q_SIGMA))
        local = ndimage.maximum_filter(q, size=2 * d + 1, mode="constant", cval=-np.inf)
        score = np.where((q >= local) & (q > 0.2), q, -np.inf)
        want = []
        for _ in range(8):
            i = int(np.argmax(score))
            if not np.isfinite(score.flat[i]):
                break
            r, c = divmod(i, w)
            want.append((r, c))
            score[max(r - d, 0): r + d + 1, max(c - d, 0): c + d + 1] = -np.inf
        got = [(int(r), int(c)) for (r, c), v in zip(np.asarray(dec.rects)[:, :2], np.asarray(dec.valid)) if v]
        assert got == want, (h, w, d)
        assert len(want) >= 2
