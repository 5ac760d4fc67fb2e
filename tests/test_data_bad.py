"""Bad input: clear errors naming file and line by default; skipped and counted with skip_bad."""
from __future__ import annotations

import numpy as np
import pytest

from hrg_jax.data import DatasetError, GraspDataset, JacquardSource, Loader
from hrg_jax.data.base import write_depth, write_rgb
from hrg_jax.data.cornell import parse_rects
from hrg_jax.data.inspect import inspect_dataset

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
