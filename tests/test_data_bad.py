"""Bad input: clear errors naming file and line by default; skipped and counted with skip_bad."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from hrg_jax.data import DatasetError, GraspDataset, JacquardSource, Loader
from hrg_jax.data.base import write_depth, write_rgb
from hrg_jax.data.cornell import parse_rects
from hrg_jax.data.check import inspect_dataset

GOOD = "30.0;20.0;10.0;12.0;6.0\r\n25.0;22.0;-40.0;10.0;5.0\r\n"


def _view(folder, name, grasps=GOOD, shape=(32, 32), depth_shape=None):
    folder.mkdir(parents=True, exist_ok=True)
    write_rgb(folder / f"{name}_RGB.png", np.full((*shape, 3), 120, np.uint8))
    write_depth(folder / f"{name}_perfect_depth.tiff", np.full(depth_shape or shape, 0.5, np.float32))
    (folder / f"{name}_grasps.txt").write_bytes(grasps.encode())


@pytest.fixture
def root(tmp_path):
    for k in range(4):
        _view(tmp_path / f"obj{k}", f"0_obj{k}")
    return tmp_path


def _err(fn, *args) -> str:
    with pytest.raises(DatasetError) as e:
        fn(*args)
    return str(e.value)


@pytest.mark.parametrize("line, expect", [
    ("1;2;3;4\r\n", "4 fields, expected 5"),
    ("1;2;nan;4;5\r\n", "NaN"),
    ("1;2;x;4;5\r\n", "non-numeric"),
    ("1;2;3;0;5\r\n", "must be positive"),
])
def test_bad_grasp_lines(root, line, expect):
    path = root / "obj1" / "0_obj1_grasps.txt"
    path.write_bytes((GOOD + line).encode())
    src = JacquardSource(root)
    msg = _err(src.load, 1)
    assert str(path) in msg and "line 3" in msg and expect in msg
    skipping = JacquardSource(root, skip_bad=True)
    assert len(skipping.load(1).grasps) == 2 and len(skipping.bad) == 1
    skipping.load(1)
    assert len(skipping.bad) == 1, "a bad line is reported once"


def test_empty_grasp_file(root):
    (root / "obj2" / "0_obj2_grasps.txt").write_bytes(b"")
    assert "no grasp rectangles" in _err(JacquardSource(root).load, 2)


def test_missing_unreadable_and_misshapen_files(root):
    (root / "obj0" / "0_obj0_RGB.png").unlink()
    (root / "obj1" / "0_obj1_RGB.png").write_bytes(b"not a png")
    _view(root / "obj3", "0_obj3", depth_shape=(16, 32))
    src = JacquardSource(root)
    assert "0_obj0_RGB.png: missing image" in _err(src.load, 0)
    assert "0_obj1_RGB.png: unreadable image" in _err(src.load, 1)
    msg = _err(src.load, 3)
    assert "0_obj3_perfect_depth.tiff" in msg and "32x16, expected 32x32" in msg


def test_folder_without_samples(tmp_path):
    assert "no Jacquard samples found" in _err(JacquardSource, tmp_path)
    assert "does not exist" in _err(JacquardSource, tmp_path / "nope")


def test_cornell_bad_lines(tmp_path):
    p = tmp_path / "pcd0100cpos.txt"
    p.write_text("1 2\n3 4\n5\n7 8\n")
    msg = _err(parse_rects, p)
    assert str(p) in msg and "line 3" in msg and "expected 2" in msg
    p.write_text("1 2\n3 4\n5 6\n7 8\n1 2\n")
    assert "incomplete rectangle" in _err(parse_rects, p)
    assert len(parse_rects(p, skip_bad=True)) == 1


def test_loader_skips_bad_samples_and_counts_them(root):
    (root / "obj1" / "0_obj1_RGB.png").write_bytes(b"junk")
    strict = GraspDataset(JacquardSource(root), np.arange(4), output_size=16)
    with pytest.raises(DatasetError):
        list(Loader(strict, 2, train=False, num_workers=0))
    lenient = GraspDataset(JacquardSource(root, skip_bad=True), np.arange(4), output_size=16)
    ld = Loader(lenient, 2, train=False, num_workers=0)
    batches = list(ld)
    assert ld.skipped == 1 and len(lenient.source.bad) == 1
    assert [int(i) for b in batches for i in b["index"]] == [0, 2, 2, 3]


def test_inspect_reports_bad_files_and_lines(root):
    (root / "obj0" / "0_obj0_grasps.txt").write_bytes((GOOD + "1;2;3\r\n").encode())
    (root / "obj2" / "0_obj2_RGB.png").unlink()
    s = inspect_dataset(root, "jacquard", size=32)
    assert s["n_samples"] == 3 and s["n_bad"] == 2 and s["n_grasps"] == 6
    assert {(b["line"], "fields" in b["reason"] or "missing" in b["reason"]) for b in s["bad"]} == {(3, True), (None, True)}


@pytest.fixture
def bad_root(tmp_path):
    """Eight views of eight objects, four of them bad in the ways real datasets are."""
    for k in range(8):
        _view(tmp_path / f"obj{k}", f"0_obj{k}")
    png = tmp_path / "obj1" / "0_obj1_RGB.png"
    png.write_bytes(png.read_bytes()[:-30])  # truncated mid-write
    (tmp_path / "obj2" / "0_obj2_grasps.txt").write_bytes((GOOD + "12;abc;3;4;5\r\n").encode())
    (tmp_path / "obj3" / "0_obj3_grasps.txt").write_bytes(b"")
    (tmp_path / "obj5" / "0_obj5_perfect_depth.tiff").unlink()
    return tmp_path


def test_startup_scan_fails_at_start_naming_every_bad_file(bad_root):
    from hrg_jax.data import build_dataset

    with pytest.raises(DatasetError) as e:
        build_dataset("jacquard", bad_root, input_mode="rgbd", output_size=16)
    msg = str(e.value)
    assert "4 of 8 samples are unusable" in msg and "--skip-bad" in msg
    for needle in ("0_obj1_RGB.png: truncated image", "0_obj2_grasps.txt, line 3: non-numeric",
                   "0_obj3_grasps.txt: no grasp rectangles", "0_obj5_perfect_depth.tiff: missing depth"):
        assert needle in msg, needle
    # Depth-only training never reads the RGB: the truncated PNG does not count there.
    with pytest.raises(DatasetError, match="3 of 8 samples"):
        build_dataset("jacquard", bad_root, input_mode="d", output_size=16)


def test_skip_bad_drops_bad_samples_and_keeps_bad_lines_out(bad_root):
    from hrg_jax.data import build_dataset

    train, val = build_dataset("jacquard", bad_root, input_mode="rgbd", output_size=16, skip_bad=True)
    kept = sorted(train.source.objects[i] for i in [*train.indices, *val.indices])
    assert kept == ["obj0", "obj2", "obj4", "obj6", "obj7"]
    assert len(train.source.bad) == 4  # three samples and one line of obj2
    assert len(train.source.load(train.source.objects.index("obj2")).grasps) == 2


def test_train_and_evaluate_with_skip_bad_record_what_they_skipped(bad_root, tmp_path):
    import csv
    import json

    from hrg_jax.config import TrainConfig
    from hrg_jax.evaluate import main as evaluate_main
    from hrg_jax.train import train

    cfg = TrainConfig(model="ggcnn", dataset="jacquard", data_dir=str(bad_root), image_size=16, batch_size=2,
                      epochs=1, workdir=str(tmp_path / "run"), num_workers=0, max_grasps=4, top_n=1,
                      skip_bad=True)
    train(cfg, quiet=True)
    listed = json.loads((tmp_path / "run" / "bad_samples.json").read_text())
    # Depth input: the truncated RGB is never read, so two samples and one line are skipped.
    assert {(Path(b["file"]).name, b["line"]) for b in listed} == {
        ("0_obj2_grasps.txt", 3), ("0_obj3_grasps.txt", None), ("0_obj5_perfect_depth.tiff", None)}
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    assert rows[-1]["bad_samples"] == "3"
    # The exported model alone (no training config): strict by default, lenient with --skip-bad.
    exported = tmp_path / "exported"
    exported.mkdir()
    shutil.copy(tmp_path / "run" / "model.json", exported)
    shutil.copytree(tmp_path / "run" / "variables", exported / "variables")
    data = ["--dataset", "jacquard", "--data-dir", str(bad_root), "--split", "all", "--image-size", "16"]
    with pytest.raises(DatasetError, match="3 of 8 samples are unusable"):
        evaluate_main([str(exported), *data, "--out", str(tmp_path / "e0")])
    res = evaluate_main([str(exported), *data, "--skip-bad", "--out", str(tmp_path / "e1")])
    assert res["n_images"] == 6 and res["n_bad"] == 3 and len(res["bad_samples"]) == 3
    assert (tmp_path / "e1" / "bad_samples.json").is_file()


def test_inspect_exit_status_follows_skip_bad(bad_root, capsys):
    from hrg_jax.data.check import main as inspect_main

    args = [str(bad_root), "--dataset", "jacquard", "--size", "16", "--no-roundtrip"]
    with pytest.raises(SystemExit, match="4 bad files or lines"):
        inspect_main(args)
    assert capsys.readouterr().out.count("  bad: ") == 4  # all of them listed before the exit
    assert inspect_main([*args, "--skip-bad"])["n_bad"] == 4
