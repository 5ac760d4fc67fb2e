"""Cornell format on files the tests write: rectangles with NaN, point clouds, 5-fold splits."""
from __future__ import annotations

import logging

import numpy as np
import pytest

from hrg_jax.data.base import write_rgb
from hrg_jax.data.cornell import CornellSource, cornell_folds, parse_rects
from hrg_jax.data.cornell_depth import main as depth_main
from hrg_jax.data.cornell_depth import read_pcd

H, W = 480, 640


def _write_pcd(path, step=7):
    """A PCD text file with a point every ``step`` pixels of a tilted plane (others missing)."""
    rows, cols = np.mgrid[0:H:step, 0:W:step]
    z = 600 + rows * 0.1
    x, y = (cols - W / 2) * 1.5, (rows - H / 2) * 1.5
    idx = rows * W + cols
    head = "# .PCD v.7\nFIELDS x y z rgb index\nSIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1\n" \
           f"WIDTH {idx.size}\nHEIGHT 1\nPOINTS {idx.size}\nDATA ascii\n"
    body = "\n".join(f"{a:.3f} {b:.3f} {c:.3f} 4.2e+06 {i}" for a, b, c, i in
                     zip(x.ravel(), y.ravel(), z.ravel(), idx.ravel()))
    path.write_text(head + body + "\n")
    return rows, cols, np.sqrt(x ** 2 + y ** 2 + z ** 2) / 1000


def _rect_lines(r0, c0, length=40.0, jaw=20.0):
    """Four 'x y' lines of an axis-aligned rectangle in Cornell order: edge 0->1 the opening
    (along cols), edge 1->2 a jaw (along rows)."""
    pts = [(r0, c0), (r0, c0 + length), (r0 + jaw, c0 + length), (r0 + jaw, c0)]
    return "".join(f"{c:.2f} {r:.2f}\n" for r, c in pts)


@pytest.fixture
def cornell_dir(tmp_path):
    """Ten images of five objects in two folders; image 2 has a NaN rectangle."""
    rng = np.random.default_rng(0)
    for k in range(10):
        folder = tmp_path / f"{1 + k // 5:02d}"
        folder.mkdir(exist_ok=True)
        num = 100 + k
        write_rgb(folder / f"pcd{num:04d}r.png", rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        text = _rect_lines(200, 300) + _rect_lines(220, 280)
        if k == 2:
            text += "NaN NaN\n" * 4
        (folder / f"pcd{num:04d}cpos.txt").write_text(text)
    return tmp_path


def test_point_cloud_conversion_and_skip(cornell_dir, capsys):
    txt = cornell_dir / "01" / "pcd0100.txt"
    rows, cols, rng_m = _write_pcd(txt)
    raw = read_pcd(txt)
    np.testing.assert_allclose(raw[rows, cols], rng_m, rtol=1e-6)
    assert (raw == 0).mean() > 0.9
    depth_main([str(cornell_dir)])
    assert "converted 1, already done 0" in capsys.readouterr().out
    import cv2

    d = cv2.imread(str(cornell_dir / "01" / "pcd0100d.tiff"), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.float32 and d.shape == (H, W)
    np.testing.assert_allclose(d[rows, cols], rng_m, rtol=1e-4)
    assert d.min() > 0.5 and d.max() < 1.0, "holes must be inpainted from their neighbours"
    depth_main([str(cornell_dir)])
    assert "converted 0, already done 1" in capsys.readouterr().out


def test_rectangles_and_nan_skipped_silently(cornell_dir, caplog):
    r = parse_rects(cornell_dir / "01" / "pcd0102cpos.txt")
    assert r.shape == (2, 5)
    np.testing.assert_allclose(r[0], [210, 320, 0.0, 40, 20], atol=1e-4)  # opening along columns
    assert not caplog.records


def test_source_loads_with_converted_depth(cornell_dir):
    import cv2

    for p in cornell_dir.rglob("pcd*r.png"):
        cv2.imwrite(str(p.with_name(p.name.replace("r.png", "d.tiff"))), np.full((H, W), 0.7, np.float32))
    src = CornellSource(cornell_dir)
    assert len(src) == 10 and src.names[0] == "pcd0100"
    s = src.load(2)
    assert s.rgb.shape == (H, W, 3) and s.depth.shape == (H, W) and len(s.grasps) == 2


def test_image_wise_folds_partition_and_are_seeded(cornell_dir):
    src = CornellSource(cornell_dir)
    folds = cornell_folds(src, 5, "image", seed=1)
    tests = np.concatenate([t for _, t in folds])
    assert sorted(tests) == list(range(10))
    for tr, te in folds:
        assert not set(tr) & set(te) and len(tr) + len(te) == 10
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(folds, cornell_folds(src, 5, "image", seed=1)))
    assert any(not np.array_equal(a[1], b[1]) for a, b in zip(folds, cornell_folds(src, 5, "image", seed=2)))


def test_object_wise_folds_from_z_txt(cornell_dir):
    (cornell_dir / "z.txt").write_text("".join(f"{100 + k} {k // 2} object{k // 2}\n" for k in range(10)))
    src = CornellSource(cornell_dir)
    for tr, te in cornell_folds(src, 5, "object", seed=0):
        assert not {src.objects[i] for i in tr} & {src.objects[i] for i in te}
        assert len(te) == 2


def test_object_wise_folds_without_z_txt_warn(cornell_dir, caplog):
    src = CornellSource(cornell_dir)
    with caplog.at_level(logging.WARNING, logger="hrg_jax.data"):
        folds = cornell_folds(src, 5, "object")
    assert "no z.txt" in caplog.text
    assert [list(te) for _, te in folds] == [[0, 1], [2, 3], [4, 5], [6, 7], [8, 9]]
