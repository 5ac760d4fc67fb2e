"""Synthetic data: geometrically valid labels, MuJoCo depth conventions, determinism."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hrg_jax.world import scene_config as wconfig  # noqa: E402
from hrg_jax.data import synthetic  # noqa: E402
from hrg_jax.data.jacquard import JacquardSource  # noqa: E402

RC = synthetic.RenderConfig(size=64, rgb="raycast")


def test_labels_are_geometrically_valid():
    n_rects, tips_off, near_far = 0, [], []
    primitives = wconfig.SceneConfig(kinds=wconfig.PRIMITIVE_KINDS)  # convex tops: the centre depth is the top
    top_down = synthetic.RenderConfig(size=64, rgb="raycast", tilt_deg=(0.0, 0.0))  # no foreshortening
    for i in range(6):
        s = synthetic.render_sample(0, i, top_down, primitives)
        depth, mask, rects = s["depth"], s["mask"], s["rects"]
        assert depth.dtype == np.float32 and depth.min() > 0 and mask.dtype == np.uint8
        near_far.append(np.median(depth))
        if not len(rects):
            continue
        r, c = np.round(rects[:, :2]).astype(int).T
        assert np.all(mask[r, c] == 255), "every rectangle centre lies on an object"
        f = s["camera"]["fx"]
        opening_m = rects[:, 3] * depth[r, c] / f  # drawn on the top: the open span, <= the gripper's
        assert np.all(opening_m <= wconfig.SceneConfig().gripper_max_opening + 1e-4)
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
    cfg = wconfig.SceneConfig(min_objects=1, max_objects=1, kinds=("box",))
    top_down = synthetic.RenderConfig(size=64, rgb="raycast", tilt_deg=(0.0, 0.0), table_half=(0.8, 0.8))
    s = synthetic.render_sample(4, 0, top_down, cfg)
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


def _world_points(s, rows, cols, depth):
    """Back-project pixels with z-depth through the sample's camera into the world frame."""
    cam = s["camera"]
    x = (cols - cam["cx"]) / cam["fx"] * depth
    y = -(rows - cam["cy"]) / cam["fy"] * depth  # image up is camera +y; the camera looks along -z
    p_cam = np.stack([x, y, -depth], -1)
    return p_cam @ np.asarray(cam["rotation"]).T + np.asarray(cam["position"])


def test_tilted_camera_depth_and_labels_land_on_their_objects():
    rc = synthetic.RenderConfig(size=64, rgb="raycast", tilt_deg=(25.0, 35.0), table_half=(0.8, 0.8))
    on_object, n = [], 0
    for i in range(6):
        s = synthetic.render_sample(2, i, rc)
        assert 25 <= s["camera"]["tilt_deg"] <= 35
        depth, mask = s["depth"].astype(np.float64), s["mask"] > 0
        rows, cols = np.nonzero(~mask)
        table = _world_points(s, rows, cols, depth[rows, cols])
        on_table = np.abs(table[:, 2] - wconfig.TABLE_TOP_Z) < 1e-3
        on_floor = np.abs(table[:, 2] - (wconfig.TABLE_TOP_Z - rc.floor_below)) < 1e-3
        assert np.all(on_table | on_floor) and on_table.mean() > 0.5, "background pixels lie on table or floor"
        assert np.ptp(depth[~mask]) > 0.02, "a tilted camera sees the table as a depth slope"
        rects = s["rects"]
        if not len(rects):
            continue
        r, c = np.round(rects[:, :2]).astype(int).T
        assert np.all(mask[r, c]), "every rectangle centre lies on an object"
        # ... and on the object whose grasp it is: the back-projected centre is within that
        # object's footprint circle (labels follow the camera model, not a top-down shortcut).
        pts = _world_points(s, rects[:, 0], rects[:, 1], depth[r, c])
        objs = s["scene"].objects
        dist = np.array([[np.hypot(*(p[:2] - np.asarray(o.pos[:2]))) - o.radius for o in objs] for p in pts])
        on_object.append(dist.min(axis=1) < 0.005)
        n += len(rects)
    assert n > 20 and np.concatenate(on_object).mean() > 0.97


def test_sensor_model_is_deterministic_and_realistic():
    from hrg_jax.data.sensor import SensorConfig, sensor_depth

    a, b = synthetic.render_sample(9, 1, RC), synthetic.render_sample(9, 1, RC)
    np.testing.assert_array_equal(a["stereo"], b["stereo"])
    assert not np.array_equal(a["stereo"], synthetic.render_sample(9, 2, RC)["stereo"])
    z = np.full((32, 32), 1.0)
    z[8:16, 8:16] = 0.9
    ranges = z * 1.05
    noisy = sensor_depth(z, ranges, np.random.default_rng(0), SensorConfig(range_prob=0.0, hole_blobs=0,
                                                                         inpaint_prob=0.0))
    valid = noisy > 0
    assert 0 < (~valid).mean() < 0.2 and not valid[7:9, 7:17].all(), "holes at the depth edges"
    err = (noisy - z)[valid & (z == 1.0)]
    assert 0.0005 < err.std() < 0.005, "noise of a few mm at 1 m"
    step = 0.0028  # quantised: values sit on the z^2-scaled grid
    assert np.allclose(np.round(noisy[valid & (z == 1.0)] / step) * step, noisy[valid & (z == 1.0)], atol=1e-6)
    rng_img = sensor_depth(z, ranges, np.random.default_rng(0),
                           SensorConfig(range_prob=1.0, noise_k=0, quant_k=0, edge_hole_prob=0, hole_blobs=0))
    np.testing.assert_allclose(rng_img, ranges, rtol=1e-6)  # Cornell's convention: range, not z
    filled = sensor_depth(z, ranges, np.random.default_rng(0), SensorConfig(range_prob=0.0, hole_blobs=0,
                                                                          inpaint_prob=1.0))
    assert (filled > 0).all() and np.abs(filled - z).max() < 0.11, "holes inpainted from their neighbours"


def test_cli_builds_a_dataset_from_a_folder_of_user_meshes(tmp_path):
    """--objects DIR: the user's meshes (here a box written as OBJ) become labelled scenes."""
    import json

    folder = tmp_path / "meshes"
    folder.mkdir()
    v = [(x, y, z) for x in (0, 3) for y in (0, 2) for z in (0, 1.5)]
    faces = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    (folder / "brick.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v)
                                      + "".join("f " + " ".join(map(str, f)) + "\n" for f in faces))
    out = tmp_path / "data"
    synthetic.main(["--out", str(out), "--num", "4", "--size", "48", "--kinds", "meshes", "--objects", str(folder),
                    "--rgb", "raycast", "--workers", "1"])
    meta = json.loads((out / "synthetic.json").read_text())
    assert meta["scene"]["kinds"] == ["mesh"] and meta["mean_grasps"] > 0
    src = JacquardSource(out)
    assert len(src) >= 2 and all(len(src.load(i).grasps) for i in range(len(src)))
    assert (src.prefixes[0].parent / f"{src.names[0]}_camera.json").is_file()


def test_label_margin_widens_openings_up_to_the_gripper(tmp_path):
    """--synthetic-label-margin reaches the renderer: wider openings, same centres, none over 8 cm."""
    from hrg_jax.config import TrainConfig
    from hrg_jax.pipeline import synthetic_dir

    top_down = dict(synthetic_num=3, synthetic_size=48, synthetic_rgb="raycast", synthetic_tilt_max=0.0)
    dirs = [synthetic_dir(TrainConfig(**top_down, synthetic_label_margin=m).validate(), tmp_path / "c")
            for m in (0.008, 0.025)]
    assert dirs[0] != dirs[1]  # its own cache entry
    narrow, wide = (np.concatenate([s.grasps for s in map(JacquardSource(d).load, range(3))]) for d in dirs)
    assert np.array_equal(narrow[:, :3], wide[:, :3]) and np.all(wide[:, 3] >= narrow[:, 3] - 1e-3)
    assert np.median(wide[:, 3] - narrow[:, 3]) > 1.0  # px: 3.4 cm more span at ~5 mm a pixel, below the cap
    with pytest.raises(ValueError, match="label-margin"):
        TrainConfig(synthetic_label_margin=0.2).validate()


def test_scale_mode_fixes_pixel_size_across_fields_of_view(tmp_path):
    """--synthetic-scale-*-mm: the camera distance follows the drawn lens, metres per pixel stay in range."""
    import dataclasses
    import json

    from hrg_jax.config import PRESETS, TrainConfig
    from hrg_jax.pipeline import synthetic_dir

    rc = synthetic.RenderConfig(size=64, fovy_deg=(20.0, 70.0), scale=(0.003, 0.004))
    rng = np.random.default_rng(0)
    for _ in range(50):
        pos, rot, fovy, _tilt = synthetic.sample_camera(rng, rc)
        fy = 32 / np.tan(np.deg2rad(fovy) / 2)
        assert 0.003 <= np.linalg.norm(synthetic._target_of(pos, rot) - pos) / fy <= 0.004 + 1e-12
    # without a scale the draws (and so every cached set) are those of the camera heights
    default = synthetic.RenderConfig(size=64)
    assert "scale" not in synthetic.render_settings(default)
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    target = (*a.uniform(-default.xy_offset, default.xy_offset, 2),)
    distance = a.uniform(*default.height)
    pos, *_ = synthetic.sample_camera(b, default)
    assert np.isclose(np.linalg.norm(pos - np.array([*target, synthetic.TABLE_TOP_Z])), distance)
    cfg = TrainConfig(synthetic_num=2, synthetic_size=48, synthetic_rgb="raycast", synthetic_fovy_min=25.0,
                      synthetic_fovy_max=30.0, synthetic_scale_min_mm=4.0, synthetic_scale_max_mm=4.5).validate()
    cams = [json.loads(p.read_text()) for p in sorted(synthetic_dir(cfg, tmp_path).glob("*/*_camera.json"))]
    assert cams and all(25 <= c["fovy_deg"] <= 30 and 0.004 <= c["m_per_px"] <= 0.0045 + 1e-9 for c in cams)
    thin = dataclasses.replace(cfg, synthetic_min_size_mm=12.0).validate()
    scene = json.loads((synthetic_dir(thin, tmp_path) / "synthetic.json").read_text())["scene"]
    assert scene["half_height"] == [0.006, wconfig.SceneConfig.half_height[1]] and scene["radius"][0] == 0.006
    assert scene["thickness"][0] == scene["irregular_height"][0] == 0.012
    flat = dataclasses.replace(cfg, synthetic_max_height_mm=30.0).validate()
    assert json.loads((synthetic_dir(flat, tmp_path) / "synthetic.json").read_text())["scene"]["max_height"] == 0.03
    tall = dataclasses.replace(thin, synthetic_tall_mm=160.0).validate()  # upper bounds raised, lower kept
    scene = json.loads((synthetic_dir(tall, tmp_path) / "synthetic.json").read_text())["scene"]
    assert scene["half_height"] == [0.006, 0.08] and scene["irregular_height"] == [0.012, 0.16]
    with pytest.raises(ValueError, match="tall-mm"):
        TrainConfig(synthetic_tall_mm=50.0).validate()
    # no limit: the key and the saved scene settings of sets made before the field existed
    assert "max_height" not in synthetic.scene_settings(wconfig.SceneConfig())
    quick = TrainConfig(**PRESETS["quick"]).validate()  # the main job's set, as cached since 2026-12-18
    assert synthetic_dir(quick, tmp_path, generate=False).name == "synthetic_n2400_s0_px96_cf09c430"
    with pytest.raises(ValueError, match="max-height"):
        TrainConfig(synthetic_min_size_mm=25.0, synthetic_max_height_mm=20.0).validate()
    with pytest.raises(ValueError, match="min-size"):
        TrainConfig(synthetic_min_size_mm=5.0).validate()
    with pytest.raises(ValueError, match="scale"):
        TrainConfig(synthetic_scale_min_mm=3.0).validate()
    with pytest.raises(ValueError, match="fovy"):
        TrainConfig(synthetic_fovy_min=80.0, synthetic_fovy_max=60.0).validate()
