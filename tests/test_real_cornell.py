"""The real Cornell samples in ../shared/data: reader, corner order, protocol, released GG-CNN.

Reference figure (../shared/data/README.md): the public GG-CNN evaluation code, with the
released Cornell weights and its label-centred 300 px crop, gets 13 of these 20 images right.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hrg_jax.data import CornellSource, build_dataset
from hrg_jax.data.cornell import parse_rects
from hrg_jax.evaluate import main as evaluate_main
from hrg_jax.grasp import rect_to_corners

PUBLIC_LABEL_CENTRED = 13  # of 20, the public code's figure (label-centred crop)
# Corner permutations that keep edge 0->1 along the opening: identity, half turn, two mirrors.
SAME_OPENING = ([0, 1, 2, 3], [2, 3, 0, 1], [1, 0, 3, 2], [3, 2, 1, 0])


def _file_groups(path: Path) -> list[np.ndarray]:
    """The 4-corner groups of a rectangle file as (row, col), NaN groups included."""
    vals = [[float(v) for v in ln.split()] for ln in path.read_text().splitlines() if ln.strip()]
    pts = np.asarray(vals)[:, ::-1]  # lines are 'x y' = (col, row)
    return [pts[k:k + 4] for k in range(0, len(pts), 4)]


def test_reader_counts_order_and_negatives(real_cornell_dir: Path) -> None:
    src = CornellSource(real_cornell_dir)
    assert len(src) == 20 and src.names[0] == "pcd0100" and src.names[-1] == "pcd0119"
    longer = []
    for i in range(len(src)):
        s = src.load(i)
        groups = [g for g in _file_groups(Path(f"{src.prefixes[i]}cpos.txt")) if np.isfinite(g).all()]
        assert len(s.grasps) == len(groups), src.names[i]  # positives only: cneg is not read
        assert Path(f"{src.prefixes[i]}cneg.txt").is_file()
        # Corners written back from the rectangles are the file's corners with edge 0->1 still an
        # opening edge (up to the half turn and the mirror images a rectangle cannot tell apart);
        # reading edge 0->1 as the jaw would move every corner by tens of pixels.
        corners, file_corners = rect_to_corners(s.grasps.astype(np.float64)), np.stack(groups)
        err = [np.abs(corners[:, perm] - file_corners).max(axis=(1, 2)) for perm in SAME_OPENING]
        assert np.min(err, axis=0).max() < 0.5, src.names[i]  # labels are near-rectangles, to 0.4 px
        longer.extend(s.grasps[:, 3] > s.grasps[:, 4])
        assert s.rgb.shape == (480, 640, 3) and s.rgb.dtype == np.uint8
        assert s.depth.shape == (480, 640) and s.depth.dtype == np.float32
        # Depth in metres, holes inpainted; every grasp centre is on the object, i.e. nearer the
        # camera than the table around it (x = column, y = row, same pixel grid as the RGB).
        assert 0.0 < s.depth.min() and s.depth.max() < 3.0 and 0.5 < np.median(s.depth) < 1.6
        rows, cols = np.round(s.grasps[:, 0]).astype(int), np.round(s.grasps[:, 1]).astype(int)
        assert np.all(s.depth[rows, cols] < np.median(s.depth) - 0.005), src.names[i]
    assert 0.75 < np.mean(longer) < 0.95  # the opening is the longer edge in most Cornell labels


def test_nan_rectangle_in_a_real_file_is_skipped_rectangle_wise(real_cornell_dir: Path, tmp_path: Path) -> None:
    real = real_cornell_dir / "01" / "pcd0100cpos.txt"
    lines = real.read_text().splitlines(keepends=True)
    (tmp_path / "pcd0100cpos.txt").write_text("".join(lines[:4]) + "NaN NaN\n" * 4 + "".join(lines[4:]))
    np.testing.assert_array_equal(parse_rects(tmp_path / "pcd0100cpos.txt"), parse_rects(real))
    for suffix in ("r.png", "d.tiff"):
        shutil.copy(real_cornell_dir / "01" / f"pcd0100{suffix}", tmp_path / f"pcd0100{suffix}")
    assert len(CornellSource(tmp_path).load(0).grasps) == len(parse_rects(real))


def test_protocol_window_is_native_resolution(real_cornell_dir: Path) -> None:
    """Cornell: a window of image_size px, not resized; --crop-size N: N px resized."""
    src = CornellSource(real_cornell_dir)
    _, val = build_dataset("cornell", real_cornell_dir, input_mode="d", output_size=300, fold=0)
    image, rects = val.example(0)
    raw = src.load(int(val.indices[0])).grasps
    assert image.shape == (300, 300, 1) and val.source_window(0) == (90, 170, 300)
    np.testing.assert_allclose(rects[:, 3:], raw[:, 3:], rtol=1e-6)  # same pixel scale as the sensor
    np.testing.assert_allclose(rects[:, :2], raw[:, :2] - [90, 170], atol=1e-4)
    _, wide = build_dataset("cornell", real_cornell_dir, input_mode="d", output_size=300, crop_size=450)
    _, wide_rects = wide.example(0)
    np.testing.assert_allclose(wide_rects[:, 3:], raw[:, 3:] * 300 / 450, rtol=1e-5)


@pytest.mark.parametrize("crop, low, high", [("label_center", PUBLIC_LABEL_CENTRED, PUBLIC_LABEL_CENTRED + 1),
                                             ("center", 8, 12)])
def test_released_ggcnn_scores_the_public_figure(converted_ggcnn: Path, real_cornell_dir: Path, tmp_path: Path,
                                                 crop: str, low: int, high: int) -> None:
    """The released weights through this pipeline, defaults only but the crop (measured: 13 and 10 of 20).

    With the corner order read the other way these weights score 1-2 of 20.
    """
    res = evaluate_main([str(converted_ggcnn), "--dataset", "cornell", "--data-dir", str(real_cornell_dir),
                         "--split", "all", "--crop", crop, "--batch-size", "10", "--out", str(tmp_path)])
    assert res["n_images"] == 20 and res["image_size"] == 300 and res["crop_size"] == 300
    assert low <= round(res["accuracy"] * 20) <= high, res["accuracy"]
    assert res["label_crop_leak"] is (crop == "label_center")
    assert json.loads((tmp_path / "results.json").read_text())["accuracy"] == res["accuracy"]


def test_levelling_flattens_the_real_board(real_cornell_dir: Path) -> None:
    """On the real range images (Cornell's steep view), the levelled board is flat to about a
    millimetre where the raw window spans tens of centimetres of depth (docs/DATA.md)."""
    from hrg_jax.data.augment import crop_resize
    from hrg_jax.data.preprocess import crop_window, fill_depth_holes, level_depth

    src = CornellSource(real_cornell_dir)
    for i in range(len(src)):
        d = fill_depth_holes(src.load(i, rgb=False).depth)
        x = crop_resize(d, crop_window(d.shape, "center", 190), 96)
        flat = level_depth(x)
        assert np.median(np.abs(x - np.median(x))) > 0.08  # the raw board's slope
        assert np.median(np.abs(flat)) < 0.002, src.names[i]
