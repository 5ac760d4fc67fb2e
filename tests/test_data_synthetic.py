"""Synthetic data: geometrically valid labels, MuJoCo depth conventions, determinism."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hrg_jax import camera, scenes  # noqa: E402
from hrg_jax.data import synthetic  # noqa: E402
from hrg_jax.data.jacquard import JacquardSource  # noqa: E402

RC = synthetic.RenderConfig(size=64, rgb="raycast")


def test_labels_are_geometrically_valid():
    n_rects, tips_off, near_far = 0, [], []
    for i in range(6):
        s = synthetic.render_sample(0, i, RC)
        depth, mask, rects = s["depth"], s["mask"], s["rects"]
        assert depth.dtype == np.float32 and depth.min() > 0 and mask.dtype == np.uint8
        near_far.append(np.median(depth))
        if not len(rects):
            continue
        r, c = np.round(rects[:, :2]).astype(int).T
        assert np.all(mask[r, c] == 255), "every rectangle centre lies on an object"
        f = camera.CameraIntrinsics(64, 64).fx
        opening_m = rects[:, 3] * depth[r, c] / f  # the grasp point lies below the top: <= opening
        assert np.all(opening_m <= scenes.SceneConfig().gripper_max_opening)
        assert np.all((rects[:, 2] >= -np.pi / 2) & (rects[:, 2] < np.pi / 2))
        d = np.stack([-np.sin(rects[:, 2]), np.cos(rects[:, 2])], 1) * (rects[:, 3:4] / 2 + 1.5)
        for tip in (rects[:, :2] + d, rects[:, :2] - d):
            tr, tc = np.clip(np.round(tip).astype(int), 0, 63).T
            tips_off.append(mask[tr, tc] == 0)
        n_rects += len(rects)
    assert n_rects > 20
    assert np.mean(np.concatenate(tips_off)) > 0.6, "fingertips should mostly land beside objects"
    assert max(near_far) - min(near_far) > 0.15, "camera heights must vary (near and far views)"


def test_depth_is_z_depth_of_the_scene():
    cfg = scenes.SceneConfig(min_objects=1, max_objects=1, kinds=("box",))
    s = synthetic.render_sample(4, 0, RC, cfg)
    box = s["scene"].objects[0]
    mask = s["mask"] > 0
    table_z, top_z = np.median(s["depth"][~mask]), np.median(s["depth"][mask])
    assert abs((table_z - top_z) - box.height) < 2e-3
    # the table is flat and the camera looks straight down: z-depth is constant over the table
    assert np.percentile(s["depth"][~mask], 95) - np.percentile(s["depth"][~mask], 5) < 1e-4


def test_same_seed_same_images_and_format_round_trip(tmp_path):
    a = synthetic.render_sample(7, 3, RC)
    b = synthetic.render_sample(7, 3, RC)
    for k in ("rgb", "depth", "stereo", "mask", "rects"):
        np.testing.assert_array_equal(a[k], b[k])
    out = synthetic.generate(tmp_path / "s", 4, seed=7, rc=RC, progress=False, workers=1)
    src = JacquardSource(out)
    names = src.names
    assert "0_scene000003" in names
    loaded = src.load(names.index("0_scene000003"))
    np.testing.assert_allclose(loaded.grasps, a["rects"], atol=2e-3)
    np.testing.assert_array_equal(loaded.depth, a["depth"])
    stereo = JacquardSource(out, depth="stereo").load(names.index("0_scene000003")).depth
    assert (stereo == 0).any() and not np.array_equal(stereo, a["depth"])
    assert synthetic.ensure(tmp_path / "cache", 2, 7, RC) == synthetic.ensure(tmp_path / "cache", 2, 7, RC)
