"""Cornell RGB crops: the label convention on the real files, id-block splits, bad input, the
"affine" augmentation, and a tiny train + evaluate through the command lines."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import REPO_ROOT, shared_path

from hrg_jax import shipped
from hrg_jax.config import parse_args
from hrg_jax.data import DatasetError, build_dataset
from hrg_jax.data.augment import sample_affine, warp_image, warp_rects
from hrg_jax.data.base import write_rgb
from hrg_jax.data.cornell_crops import CornellCropsSource, class_angle, crop_splits, parse_crop_rects
from hrg_jax.data.check import inspect_dataset


@pytest.fixture(scope="module")
def real_crops() -> CornellCropsSource:
    """The 997 real Cornell crops of ../shared/data/cornell_crops."""
    return CornellCropsSource(shared_path("cornell_crops"))


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles modulo pi, into [-pi/2, pi/2)."""
    return (a + np.pi / 2) % np.pi - np.pi / 2


def test_angle_sign_two_crops_of_one_id(real_crops: CornellCropsSource) -> None:
    # The two crops of an id are one scene rotated: the rotation carrying crop 1's rectangle
    # centres onto crop 2's must equal every rectangle's change of angle, sign included.
    by_id: dict[int, list[int]] = {}
    for i, image_id in enumerate(real_crops.ids):
        by_id.setdefault(int(image_id), []).append(i)
    residual, flipped = [], []
    for pair in by_id.values():
        if len(pair) != 2:
            continue
        a, b = (real_crops.load(i, depth=False).grasps.astype(np.float64) for i in pair)
        if len(a) != len(b) or len(a) < 3:
            continue
        # (x, y) with y up: a counter-clockwise turn as displayed is a positive angle
        pa = np.c_[a[:, 1], -a[:, 0]] - np.c_[a[:, 1], -a[:, 0]].mean(0)
        pb = np.c_[b[:, 1], -b[:, 0]] - np.c_[b[:, 1], -b[:, 0]].mean(0)
        if np.linalg.norm(pa) < 5:
            continue
        h = pa.T @ pb
        turn = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
        residual.append(np.median(np.abs(_wrap(b[:, 2] - a[:, 2] - turn))))
        flipped.append(np.median(np.abs(_wrap(-(b[:, 2] - a[:, 2]) - turn))))
    assert len(residual) > 400
    assert np.degrees(np.median(residual)) < 5.0          # the 10 degree bins: up to 5 off
    assert np.degrees(np.median(flipped)) > 20.0          # the other sign does not fit


def test_opening_and_jaw_order(real_crops: CornellCropsSource) -> None:
    # Annotators place several grasps side by side along an object: consecutive rectangles of
    # one angle are displaced along the jaw, i.e. across the opening. With the opening and the
    # jaw swapped (or the angle off by 90 degrees) the displacement would run along it.
    across = []
    for i in range(len(real_crops)):
        r = real_crops.load(i, depth=False).grasps.astype(np.float64)
        for k in range(len(r) - 1):
            d = r[k + 1, :2] - r[k, :2]  # (d_row, d_col)
            if abs(r[k + 1, 2] - r[k, 2]) > 1e-6 or np.hypot(*d) < 4:
                continue
            opening = np.array([-np.sin(r[k, 2]), np.cos(r[k, 2])])  # (d_row, d_col), docs/CONTRACTS.md
            across.append(np.degrees(np.arccos(abs(d @ opening) / np.hypot(*d))))
    assert len(across) > 1000
    assert np.median(across) > 75.0 and np.mean(np.asarray(across) < 30) < 0.1


def test_class_angles_and_parse() -> None:
    assert class_angle(10) == 0.0
    assert np.isclose(class_angle(1), -np.pi / 2) and np.isclose(class_angle(19), -np.pi / 2)
    assert np.isclose(class_angle(13), np.radians(30))


def _crops(root: Path, ids: list[int], size: int = 32) -> Path:
    """A folder in the crops layout: one crop per id, two rectangles each."""
    (root / "Images").mkdir(parents=True, exist_ok=True)
    (root / "Annotations").mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    for i in ids:
        name = f"pcd{i:04d}r_preprocessed_1"
        write_rgb(root / "Images" / f"{name}.png", rng.integers(0, 255, (size, size, 3)).astype(np.uint8))
        (root / "Annotations" / f"{name}.txt").write_text("10 8 12 20 18\n13 10 10 22 16\n")
    return root


def test_bad_files_are_named_and_skipped(tmp_path: Path) -> None:
    root = _crops(tmp_path, [200, 201, 202, 203])
    ann = root / "Annotations" / "pcd0201r_preprocessed_1.txt"
    ann.write_text("10 8 12 20 18\n3 12 abc 40 50\n")
    png = root / "Images" / "pcd0202r_preprocessed_1.png"
    png.write_bytes(png.read_bytes()[:-30])  # truncated
    (root / "Annotations" / "pcd0203r_preprocessed_1.txt").write_text("")  # empty, as in the original set
    src = CornellCropsSource(root)
    with pytest.raises(DatasetError, match=r"pcd0201r_preprocessed_1\.txt, line 2: non-numeric field"):
        src.load(1, depth=False)
    with pytest.raises(DatasetError) as e:
        build_dataset("cornell_crops", root, input_mode="rgb", output_size=32, split="image")
    msg = str(e.value)
    assert "3 of 4 samples are unusable" in msg and "truncated image file" in msg and "no grasp rectangles" in msg
    train, val = build_dataset("cornell_crops", root, input_mode="rgb", output_size=32, split="image", skip_bad=True)
    assert len(train) + len(val) == 2 and len(train.source.bad) == 3  # 201 keeps its good line
    assert len(parse_crop_rects(ann, skip_bad=True)) == 1
    with pytest.raises(ValueError, match="RGB images only"):
        build_dataset("cornell_crops", root, input_mode="rgbd", output_size=32)
    with pytest.raises(ValueError, match="takes --split fixed or image or cv"):
        build_dataset("cornell_crops", root, input_mode="rgb", output_size=32, split="object")


def test_splits_keep_id_blocks_together(real_crops: CornellCropsSource) -> None:
    ids = real_crops.ids
    train, val = crop_splits(ids)
    assert set(ids[train] // 10).isdisjoint(ids[val] // 10)
    assert 0.08 < len(val) / len(ids) < 0.16 and np.all(ids[val] % 100 // 10 == 4)
    seen = []
    for fold in range(5):
        tr, va = crop_splits(ids, "image", fold, seed=3)
        assert set(ids[tr] // 10).isdisjoint(ids[va] // 10) and len(tr) + len(va) == len(ids)
        seen.append(va)
    assert np.array_equal(np.sort(np.concatenate(seen)), np.arange(len(ids)))  # every crop in one fold
    assert not np.array_equal(crop_splits(ids, "image", 0, seed=3)[1], crop_splits(ids, "image", 0, seed=4)[1])


def test_cv_folds_leave_the_held_out_blocks_out(real_crops: CornellCropsSource) -> None:
    # Recipes are chosen on the cv folds: they partition the fixed split's training side by id
    # blocks, never touch its held-out blocks, and do not move with a training seed.
    ids = real_crops.ids
    fixed_train, fixed_val = crop_splits(ids)
    seen = []
    for fold in range(5):
        tr, va = crop_splits(ids, "cv", fold, seed=fold + 7)
        assert set(ids[tr] // 10).isdisjoint(ids[va] // 10)
        assert np.intersect1d(np.r_[tr, va], fixed_val).size == 0
        assert np.array_equal(np.sort(np.r_[tr, va]), fixed_train)
        assert np.array_equal(va, crop_splits(ids, "cv", fold, seed=0)[1])  # the seed does not move them
        assert 0.15 < len(va) / len(fixed_train) < 0.25
        seen.append(va)
    assert np.array_equal(np.sort(np.concatenate(seen)), fixed_train)  # every training crop in one fold
    with pytest.raises(ValueError, match="'fixed', 'image' or 'cv'"):
        crop_splits(ids, "object")


def test_affine_augmentation_moves_labels_with_the_pixels() -> None:
    # A bar drawn along a rectangle's opening: after any draw of the policy, the warped image
    # is bright at the warped centre and its bar runs along the warped angle.
    size = 64
    rect = np.array([[30.0, 26.0, np.radians(20.0), 24.0, 6.0]], np.float32)
    img = np.zeros((size, size), np.float32)
    d = np.array([np.cos(rect[0, 2]), -np.sin(rect[0, 2])])  # (d_col, d_row) of the opening
    p0, p1 = rect[0, [1, 0]] - 12 * d, rect[0, [1, 0]] + 12 * d
    cv2.line(img, tuple(np.round(p0).astype(int)), tuple(np.round(p1).astype(int)), 1.0, 3)
    checked = 0
    for k in range(8):
        aug = sample_affine(np.random.default_rng(k), size)
        out, r = warp_image(img, aug), warp_rects(rect, aug, size)[0]
        row, col = int(round(r[0])), int(round(r[1]))
        if not (2 <= row < size - 2 and 2 <= col < size - 2):
            continue  # the centre left the image: nothing to compare
        checked += 1
        assert out[row, col] > 0.5
        ys, xs = np.nonzero(out > 0.5)
        cov = np.cov(np.c_[xs, -ys].T)  # principal axis, y up
        axis = np.linalg.eigh(cov)[1][:, -1]
        bar = np.arctan2(axis[1], axis[0])
        assert abs(_wrap(np.array(bar - r[2]))) < np.radians(8), (k, aug)
        assert np.isclose(r[3], 24.0 * aug.scale, rtol=1e-5)
    assert checked >= 6


def test_inspect_round_trip_on_real_crops(tmp_path: Path) -> None:
    src = shared_path("cornell_crops")
    for sub in ("Images", "Annotations"):
        (tmp_path / sub).mkdir()
    for f in sorted((src / "Annotations").iterdir())[:24]:
        (tmp_path / "Annotations" / f.name).write_bytes(f.read_bytes())
        (tmp_path / "Images" / (f.stem + ".png")).write_bytes((src / "Images" / (f.stem + ".png")).read_bytes())
    s = inspect_dataset(tmp_path, "cornell_crops", size=112)
    assert s["n_samples"] == 24 and s["n_bad"] == 0 and s["depth_range_m"] is None
    assert s["roundtrip_accuracy"] == 1.0


def test_preset_and_tiny_train_evaluate_cli(tmp_path: Path) -> None:
    cfg = parse_args(["--preset", "cornell_rgb", "--data-dir", "D"])
    assert (cfg.dataset, cfg.input, cfg.augment, cfg.model) == ("cornell_crops", "rgb", "affine", "hrgnet_w18_small")
    assert cfg.init_from == "builtin-rgb" and "builtin-rgb" in shipped.names()  # the shipped start
    with pytest.raises(ValueError, match="RGB images only"):
        parse_args(["--preset", "cornell_rgb", "--data-dir", "D", "--input", "d"])
    data = _crops(tmp_path / "crops", [200, 201, 202, 203, 240, 241, 242, 243])
    work = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO_ROOT / ".cache" / "jax"))
    subprocess.run([sys.executable, "train.py", "--preset", "cornell_rgb", "--data-dir", str(data), "--workdir",
                    str(work), "--model", "hrgnet_tiny", "--init-from", "", "--image-size", "32", "--batch-size", "2",
                    "--epochs", "1", "--num-workers", "0", "--tta", "none"], check=True, cwd=REPO_ROOT, capture_output=True, env=env)
    spec = json.loads((work / "model.json").read_text())
    assert spec["width_scale"] == 75.0  # the preset's, recorded for decoding
    pre = spec["preprocess"]
    assert {k: pre[k] for k in ("dataset", "input", "image_size", "crop", "crop_size")} == {
        "dataset": "cornell_crops", "input": "rgb", "image_size": 32, "crop": "center", "crop_size": None}
    # the crops' pixel scale: a 224 px crop is a 321 px window of a 480x640 Cornell frame
    assert pre["frame"] == {"dataset": "cornell", "shape": [480, 640], "window": 321}
    assert pre["m_per_px"] == pytest.approx(1.6e-3 * 321 / 32)
    other = _crops(tmp_path / "other", [500, 501, 502])
    out = subprocess.run([sys.executable, "evaluate.py", str(work), "--dataset", "cornell_crops", "--data-dir",
                          str(other), "--split", "all", "--out", str(tmp_path / "ev")], check=True, cwd=REPO_ROOT,
                         capture_output=True, text=True, env=env)
    res = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert res["n_images"] == 3 and res["dataset"] == "cornell_crops" and res["cornell_split"] == "fixed"
    assert "accuracy" in out.stdout
    # Full Cornell frames with evaluate.py's defaults: the centred window at the crops' scale.
    frames = shared_path("cornell_samples")
    out = subprocess.run([sys.executable, "evaluate.py", str(work), "--dataset", "cornell", "--data-dir",
                          str(frames), "--split", "all", "--out", str(tmp_path / "frames")], check=True,
                         cwd=REPO_ROOT, capture_output=True, text=True, env=env)
    res = json.loads((tmp_path / "frames" / "results.json").read_text())
    assert res["n_images"] == 20 and res["crop_size"] == 321 and res["image_size"] == 32
    assert "centred 321 px window" in out.stdout
