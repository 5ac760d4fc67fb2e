"""The exact rectangle metric against shapely (docs/FACTS.md §2)."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shapely.geometry import Polygon

from hrg_jax.grasp import rect_to_corners
from hrg_jax.metrics import angle_difference, grasp_correct, rect_iou


def _polygon(rect: np.ndarray) -> Polygon:
    corners = rect_to_corners(np.asarray(rect, np.float64))
    return Polygon(corners[:, ::-1])  # shapely (x, y) = (col, row)


def _shapely_iou(a: np.ndarray, b: np.ndarray) -> float:
    pa, pb = _polygon(a), _polygon(b)
    union = pa.union(pb).area
    return pa.intersection(pb).area / union if union > 0 else 0.0


def _random_rects(rng: np.random.Generator, n: int) -> np.ndarray:
    centre = rng.uniform(0, 600, (n, 2))
    angle = rng.uniform(-math.pi / 2, math.pi / 2, n)
    sides = np.exp(rng.uniform(0.0, math.log(500.0), (n, 2)))  # 1..500 px, log-uniform
    return np.concatenate([centre, angle[:, None], sides], 1).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1])
def test_rect_iou_matches_shapely_on_random_pairs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 3000
    a, b = _random_rects(rng, n), _random_rects(rng, n)
    # Two thirds of the pairs overlap: centres close, some sharing angle or centre.
    b[: 2 * n // 3, :2] = a[: 2 * n // 3, :2] + rng.normal(0, 15, (2 * n // 3, 2))
    b[: n // 6, 2] = a[: n // 6, 2]
    b[n // 6 : n // 3, :2] = a[n // 6 : n // 3, :2]
    ours = np.asarray(jax.jit(rect_iou)(a, b))
    ref = np.array([_shapely_iou(x, y) for x, y in zip(a, b)])
    assert (ref > 0).mean() > 0.5
    np.testing.assert_allclose(ours, ref, atol=1e-5, rtol=0)


SPECIAL = {
    "identical": ([100, 100, 0.3, 50, 20], [100, 100, 0.3, 50, 20]),
    "identical_axis": ([5, 5, 0.0, 10, 10], [5, 5, 0.0, 10, 10]),
    "identical_half_turn": ([50, 60, -math.pi / 2, 80, 12], [50, 60, -math.pi / 2, 80, 12]),
    "rotated_90": ([100, 100, 0.3, 50, 20], [100, 100, 0.3 + math.pi / 2, 50, 20]),
    "square_rotated_90": ([100, 100, 0.0, 30, 30], [100, 100, math.pi / 2, 30, 30]),
    "nested": ([100, 100, 0.3, 50, 20], [100, 100, 0.3, 10, 5]),
    "nested_rotated": ([100, 100, 0.0, 400, 400], [120, 90, 0.7, 10, 3]),
    "nested_sharing_edge": ([0, 0, 0.0, 10, 10], [0, 2.5, 0.0, 5, 10]),
    "disjoint": ([100, 100, 0.3, 50, 20], [400, 400, 0.3, 10, 5]),
    "touching_edge": ([0, 0, 0.0, 10, 10], [0, 10, 0.0, 10, 10]),
    "touching_corner": ([0, 0, 0.0, 10, 10], [10, 10, 0.0, 10, 10]),
    "half_overlap": ([0, 0, 0.0, 10, 10], [0, 5, 0.0, 10, 10]),
    "cross": ([50, 50, 0.0, 400, 1], [50, 50, math.pi / 2, 400, 1]),
    "thin_vs_big": ([250, 250, 0.2, 1, 1], [250, 250, -0.9, 500, 500]),
}


@pytest.mark.parametrize("name", sorted(SPECIAL))
def test_rect_iou_special_cases(name: str) -> None:
    a, b = (np.asarray(r, np.float32) for r in SPECIAL[name])
    ref = _shapely_iou(a, b)
    assert abs(float(rect_iou(a, b)) - ref) <= 1e-5, (name, float(rect_iou(a, b)), ref)
    assert abs(float(rect_iou(b, a)) - ref) <= 1e-5  # symmetric


def test_rect_iou_broadcasts_and_vmaps() -> None:
    rng = np.random.default_rng(3)
    a = _random_rects(rng, 6)
    b = _random_rects(rng, 4)
    full = np.asarray(rect_iou(a[:, None], b[None, :]))
    assert full.shape == (6, 4)
    via_vmap = np.asarray(jax.jit(jax.vmap(jax.vmap(rect_iou, (None, 0)), (0, None)))(a, b))
    np.testing.assert_allclose(full, via_vmap, atol=1e-6)
    assert rect_iou(jnp.asarray(a[0]), jnp.asarray(b)).dtype == jnp.float32


def test_rect_iou_bad_input_is_defined() -> None:
    good = np.array([10, 10, 0.0, 10, 10], np.float32)
    bad = [
        [np.nan, 10, 0.0, 10, 10],
        [10, 10, np.inf, 10, 10],
        [10, 10, 0.0, 0.0, 10],
        [10, 10, 0.0, 10, 0.0],
        [10, 10, 0.0, 0.0, 0.0],
    ]
    for r in bad:
        r = np.asarray(r, np.float32)
        for x, y in ((good, r), (r, good), (r, r)):
            v = float(rect_iou(x, y))
            assert v == 0.0, (x, y, v)


def test_angle_difference_wraps_modulo_pi() -> None:
    d = np.asarray(angle_difference(jnp.radians(89.0), jnp.radians(-89.0)))
    np.testing.assert_allclose(np.degrees(d), 2.0, atol=1e-4)
    np.testing.assert_allclose(np.degrees(np.asarray(angle_difference(jnp.radians(10.0), jnp.radians(190.0)))), 0.0, atol=1e-4)
    np.testing.assert_allclose(np.degrees(np.asarray(angle_difference(0.0, jnp.radians(90.0)))), 90.0, atol=1e-4)


def _one(rect: list[float]) -> np.ndarray:
    return np.asarray(rect, np.float32)[None, None]


def test_grasp_correct_angle_and_iou_thresholds() -> None:
    gt = _one([50, 50, math.radians(89), 40, 20])
    yes = np.ones((1, 1), bool)
    # Same box at -89 deg: 2 degrees apart -> correct (the old abs(d) % pi test rejected it).
    assert bool(grasp_correct(_one([50, 50, math.radians(-89), 40, 20]), yes, gt, yes)[0])
    # 31 degrees apart -> wrong even with a large IoU.
    assert not bool(grasp_correct(_one([50, 50, math.radians(89 - 31), 40, 20]), yes, gt, yes)[0])
    # 29 degrees apart with high IoU -> correct.
    assert bool(grasp_correct(_one([50, 50, math.radians(89 - 29), 40, 20]), yes, gt, yes)[0])
    # IoU exactly 0.25 is not enough (strict): a box whose area is a quarter, nested.
    inner = _one([50, 50, 0.0, 20, 10])
    outer = _one([50, 50, 0.0, 40, 20])
    assert abs(float(rect_iou(inner[0, 0], outer[0, 0])) - 0.25) < 1e-6
    assert not bool(grasp_correct(inner, yes, outer, yes)[0])
    assert bool(grasp_correct(_one([50, 50, 0.0, 21, 10]), yes, outer, yes)[0])


def test_grasp_correct_masks_padding_and_empty_predictions() -> None:
    gt = np.zeros((3, 4, 5), np.float32)
    gt_valid = np.zeros((3, 4), bool)
    gt[:, 0] = [50, 50, 0.0, 40, 20]
    gt_valid[:, 0] = True
    gt[:, 1] = [10, 10, 0.0, 10, 10]  # padding slot with a real-looking rectangle: must be ignored
    pred = np.zeros((3, 2, 5), np.float32)
    pred_valid = np.zeros((3, 2), bool)
    pred[0, 0] = [50, 50, 0.1, 40, 20]
    pred_valid[0, 0] = True  # image 0: valid, correct
    pred[1, 1] = [50, 50, 0.1, 40, 20]  # image 1: correct rectangle but marked invalid
    pred[2, 0] = [10, 10, 0.0, 10, 10]
    pred_valid[2, 0] = True  # image 2: matches only the padding slot
    out = np.asarray(jax.jit(grasp_correct)(pred, pred_valid, gt, gt_valid))
    assert out.tolist() == [True, False, False]


def test_grasp_correct_any_of_top_n_and_nan_never_counts() -> None:
    gt = _one([50, 50, 0.0, 40, 20])
    yes = np.ones((1, 1), bool)
    pred = np.array([[[np.nan, 50, 0.0, 40, 20], [200, 200, 0.0, 40, 20], [52, 49, 0.05, 38, 19]]], np.float32)
    assert bool(grasp_correct(pred, np.ones((1, 3), bool), gt, yes)[0])
    assert not bool(grasp_correct(pred[:, :2], np.ones((1, 2), bool), gt, yes)[0])
    gt_nan = gt.copy()
    gt_nan[..., 0] = np.nan
    assert not bool(grasp_correct(pred, np.ones((1, 3), bool), gt_nan, yes)[0])
    acc = jnp.mean(grasp_correct(pred, np.ones((1, 3), bool), gt_nan, yes).astype(jnp.float32))
    assert np.isfinite(float(acc))
