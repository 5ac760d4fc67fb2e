"""Per-image failure modes (evaluate.py --failures) and depth statistics of network inputs."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hrg_jax.data.depth_stats import image_stats, parse_set
from hrg_jax.failures import CATEGORIES, classify, counts

LABEL = np.array([[40.0, 50.0, 0.3, 30.0, 12.0]])


@pytest.mark.parametrize("pred, valid, correct, category", [
    ([40.0, 50.0, 0.3, 30.0, 15.0], True, True, "correct"),
    ([40.0, 50.0, 0.3, 30.0, 15.0], False, False, "no grasp"),
    ([5.0, 5.0, 0.3, 30.0, 15.0], True, False, "off the labels"),
    ([40.0, 50.0, 0.3 + math.pi / 2, 30.0, 30.0], True, False, "wrong angle"),
    ([40.0, 50.0, 0.3, 9.0, 4.5], True, False, "too narrow"),
    ([40.0, 50.0, 0.3, 100.0, 50.0], True, False, "too wide"),
    ([48.0, 56.0, 0.3, 30.0, 15.0], True, False, "misplaced"),
])
def test_each_failure_mode(pred: list, valid: bool, correct: bool, category: str) -> None:
    row = classify(np.array(pred, np.float32), valid, np.vstack([LABEL, np.zeros((1, 5))]),
                   np.array([True, False]), correct)
    assert row["category"] == category
    if valid:
        assert row["opening_ratio"] == pytest.approx(pred[3] / 30.0)
    assert counts([row])[category] == 1 and sum(counts([row]).values()) == 1 and list(counts([row])) == list(CATEGORIES)


def test_a_grasp_on_an_image_without_labels_is_off_the_labels() -> None:
    row = classify(LABEL[0].astype(np.float32), True, np.zeros((2, 5)), np.array([False, False]), False)
    assert row["category"] == "off the labels"


def test_released_ggcnn_failures_on_real_cornell(converted_ggcnn: Path, real_cornell_dir: Path, tmp_path: Path) -> None:
    from hrg_jax.evaluate import main as evaluate_main

    res = evaluate_main([str(converted_ggcnn), "--dataset", "cornell", "--data-dir", str(real_cornell_dir),
                         "--split", "all", "--failures", "--out", str(tmp_path)])
    with open(tmp_path / "failures.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 20 and sorted(r["sample"] for r in rows) == [f"pcd{n:04d}" for n in range(100, 120)]
    assert res["failures"]["correct"] == round(20 * res["accuracy"]) and sum(res["failures"].values()) == 20
    assert json.loads((tmp_path / "results.json").read_text())["failures"] == res["failures"]


def test_depth_stats_of_a_tilted_table_with_a_box() -> None:
    rows, cols = np.mgrid[:64, :64].astype(np.float64)
    depth = 0.8 + 0.004 * rows  # 4 mm of depth a pixel down the image
    depth[20:30, 20:40] -= 0.03  # a 3 cm box
    stats = image_stats(depth + np.random.default_rng(0).normal(0, 0.0005, depth.shape), LABEL)
    assert stats["slope_mm_px"] == pytest.approx(4.0, rel=0.02)
    assert stats["height_mm"] == pytest.approx(30.0, abs=2.0)
    assert stats["object_px"] == 200 and stats["label_px"] == 30.0
    assert 0.3 < stats["noise_mm"] < 0.6  # 0.5 mm noise less its 3x3 mean
    assert parse_set("c=cornell:some/dir:256").window == 256 and parse_set("b=synthetic:d").window is None
    with pytest.raises(Exception, match="NAME=KIND:DIR"):
        parse_set("nokind")
