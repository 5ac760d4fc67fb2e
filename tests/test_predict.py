"""Deployable prediction (issue 14): cv2-exact JAX preprocessing, real GG-CNN grasps on Jacquard,
camera frame, batching, the exported program in a fresh process, the CLI and bad inputs."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrg_jax import models
from hrg_jax.data.augment import crop_resize, resize_weights, unwindow_rects, window_rects
from hrg_jax.data.base import read_depth, read_rgb
from hrg_jax.data.jacquard import parse_grasps
from hrg_jax.data.preprocess import prepare
from hrg_jax.metrics import grasp_correct
from hrg_jax.predict import GraspPredictor, Protocol, core
from hrg_jax.predict.cli import main as cli_main

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
OBJ = "1a9fa4c269cfcc1b738e43095496b061"
INTR = (1100.0, 1000.0, 511.5, 500.0)  # fx != fy on purpose (Jacquard publishes none)
REPO = Path(__file__).resolve().parents[1]


def _shared(*parts: str) -> Path:
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data not found: {path} (tests read real samples from ../shared/data)")
    return path


def _view(i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(perfect depth, RGB, ground-truth rectangles) of Jacquard view i of OBJ."""
    base = _shared("jacquard_samples", OBJ) / f"{i}_{OBJ}"
    return (read_depth(Path(f"{base}_perfect_depth.tiff")), read_rgb(Path(f"{base}_RGB.png")),
            parse_grasps(Path(f"{base}_grasps.txt")))


@pytest.fixture(scope="module")
def ggcnn_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The released Cornell GG-CNN, converted with its protocol (300 px native window)."""
    from hrg_jax.convert import convert

    weights = _shared("weights", "ggcnn_cornell_epoch23_statedict.pt")
    out = tmp_path_factory.mktemp("ggcnn")
    return convert(weights, "ggcnn", "d", out, dataset="cornell", image_size=300)


@pytest.fixture(scope="module")
def ggcnn(ggcnn_dir: Path) -> GraspPredictor:
    return GraspPredictor.load(ggcnn_dir)


def test_resize_matrices_match_cv2_on_real_images() -> None:
    """R_h @ img @ R_w.T reproduces crop_resize (cv2 AREA/LINEAR, edge padding) on real depth."""
    jac = _view(0)[0]
    cor = read_depth(_shared("cornell_samples", "01", "pcd0100d.tiff"))
    for img in (jac, cor):
        h, w = img.shape
        s = min(h, w)
        for window, out in [((0, (w - s) // 2, s), 224), ((0, (w - s) // 2, s), 96), ((h // 2 - 150, w // 2 - 150, 300), 300),
                            ((-25, -40, s + 50), 224), ((10, 20, 97), 96), ((5, 7, 150), 224)]:
            ref = crop_resize(img, window, out)
            got = resize_weights(h, window[0], window[2], out) @ img.astype(np.float64) @ resize_weights(
                w, window[1], window[2], out).T
            assert np.abs(got - ref).max() < 1e-5, (img.shape, window, out)


def test_jax_network_input_matches_training_pipeline() -> None:
    """The predictor's JAX preprocessing equals prepare() (training/evaluation) on real RGB-D."""
    depth, rgb, rects = _view(1)
    depth = depth.copy()
    depth[100:140, 200:260] = 0.0  # holes as 0 and NaN, filled as in training
    depth[300:310, 300:400] = np.nan
    for proto in (Protocol("rgbd", 224, None), Protocol("d", 300, 300), Protocol("rgbd", 96, 700),
                  Protocol("rgbd", 128, 100), Protocol("d", 96, 380, level=True)):
        ref, _ = prepare(rgb, depth, rects, output_size=proto.image_size, input_mode=proto.input,
                         crop_size=proto.crop_size, level=proto.level)
        got = np.asarray(jax.jit(lambda d, c: core.network_input(d, c, proto))(depth, rgb))
        assert got.shape == ref.shape
        assert np.abs(got[..., 0] - ref[..., 0]).max() < 1e-5  # depth channel
        if proto.needs_rgb:  # shrinking: equal; enlarging: cv2's fixed-point uint8 bilinear, ~1 level
            tol = 1e-6 if proto.crop_size is None or proto.crop_size > proto.image_size else 1.5 / 255
            assert np.abs(got[..., 1:] - ref[..., 1:]).max() <= tol


def test_unwindow_inverts_window_rects() -> None:
    r = np.array([[100.0, 700.0, 0.3, 40.0, 20.0], [512.0, 3.0, -1.2, 10.0, 5.0]], np.float32)
    for window, out in [((0, 128, 768), 224), ((362, 362, 300), 300)]:
        back = unwindow_rects(window_rects(r, window, out), window, out)
        np.testing.assert_allclose(back, r, rtol=1e-5, atol=1e-3)
        jback = unwindow_rects(jnp.asarray(window_rects(r, window, out)), window, out)
        np.testing.assert_allclose(np.asarray(jback), r, rtol=1e-5, atol=1e-3)


def test_real_ggcnn_grasp_on_jacquard_and_camera_frame(ggcnn: GraspPredictor) -> None:
    """Released GG-CNN on a real Jacquard depth image: top grasp correct, centre on the surface."""
    depth, _, gt = _view(0)
    assert ggcnn.protocol == Protocol("d", 300, 300, "cornell")
    grasps = ggcnn(depth, intrinsics=INTR, top_k=5)
    assert 1 <= len(grasps) <= 5 and all(a.quality >= b.quality for a, b in zip(grasps, grasps[1:]))
    g = grasps[0]
    pred = jnp.asarray([[[g.row, g.col, g.angle, g.opening, g.jaw]]], jnp.float32)
    assert bool(grasp_correct(pred, jnp.ones((1, 1), bool), jnp.asarray(gt[None]), jnp.ones((1, len(gt)), bool))[0])
    fx, fy, cx, cy = INTR
    x, y, z = g.camera.centre
    r, c = int(round(g.row)), int(round(g.col))
    surface = np.array([(c - cx) / fx, (r - cy) / fy, 1.0]) * depth[r, c]  # back-projected pixel
    assert np.linalg.norm(np.array([x, y, z]) - surface) < 0.01
    assert abs(fx * x / z + cx - g.col) < 1e-3 and abs(fy * y / z + cy - g.row) < 1e-3  # reprojects
    assert g.camera.approach == (0.0, 0.0, 1.0)
    expected_open = g.opening * z * np.hypot(np.cos(g.angle) / fx, np.sin(g.angle) / fy)
    assert abs(g.camera.opening_m - expected_open) < 1e-6 and 0.01 < g.camera.opening_m < 0.2


def test_camera_frame_conventions() -> None:
    """Flat plane: yaw = -angle (OpenCV y down), opening in metres = px * z / f."""
    rect = jnp.array([[20.0, 30.0, 0.4, 16.0, 8.0]])
    depth = jnp.full((48, 64), 0.5)
    cam = core.camera_grasps(rect, depth, jnp.array([200.0, 200.0, 31.5, 23.5]))
    np.testing.assert_allclose(np.asarray(cam["centre"][0]), [(30 - 31.5) / 400, (20 - 23.5) / 400, 0.5], atol=1e-6)
    assert abs(float(cam["yaw"][0]) + 0.4) < 1e-6
    assert abs(float(cam["opening_m"][0]) - 16 * 0.5 / 200) < 1e-6
    from hrg_jax.world.camera import CameraIntrinsics
    from hrg_jax.predict.exported import check_intrinsics

    mj = CameraIntrinsics(64, 48)  # MuJoCo-style cx, cy (continuous) -> pixel-index units
    np.testing.assert_allclose(check_intrinsics(mj, 2), [[mj.fx, mj.fy, 31.5, 23.5]] * 2, rtol=1e-6)
    hole = depth.at[20, 30].set(0.0).at[19, 30].set(0.45)  # a hole takes the nearest surface nearby
    assert abs(float(core.camera_grasps(rect, hole, jnp.array([200.0, 200.0, 31.5, 23.5]))["centre"][0, 2]) - 0.45) < 1e-6


def test_batched_equals_single(ggcnn: GraspPredictor) -> None:
    d0, d1 = _view(0)[0], _view(2)[0]
    batch = ggcnn(np.stack([d0, d1]), intrinsics=INTR, top_k=3)
    assert len(batch) == 2
    for single, b in zip((ggcnn(d0, intrinsics=INTR, top_k=3), ggcnn(d1, intrinsics=INTR, top_k=3)), batch):
        assert [g.row for g in single] == [g.row for g in b]
        np.testing.assert_allclose([g.quality for g in single], [g.quality for g in b], rtol=1e-5)


def test_exported_program_in_fresh_process(ggcnn: GraspPredictor, tmp_path: Path) -> None:
    """Exported image-to-grasps runs with jax alone (no model code) and equals the predictor; with
    levelled depth, so the table fit (quantiles, a 6x6 solve) is in the program too."""
    import dataclasses

    ggcnn = GraspPredictor(ggcnn.module, ggcnn.variables, ggcnn.spec, dataclasses.replace(ggcnn.protocol, level=True))
    depth = np.stack([_view(0)[0], _view(3)[0]])
    ggcnn.export(tmp_path / "exp", depth.shape[1:], top_k=5)
    assert json.loads((tmp_path / "exp" / "meta.json").read_text())["preprocess"]["level_depth"] is True
    np.save(tmp_path / "depth.npy", depth)
    ref = ggcnn.arrays(depth, intrinsics=INTR, top_k=5)
    script = f"""
import sys, json, numpy as np
sys.path.insert(0, {str(tmp_path / 'exp')!r})
import loader
pred = loader.load({str(tmp_path / 'exp')!r})
out = pred.arrays(np.load({str(tmp_path / 'depth.npy')!r}), intrinsics={INTR!r})
np.savez({str(tmp_path / 'out.npz')!r}, **out)
print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('hrg_jax', 'flax', 'orbax'))))
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads(res.stdout.strip().splitlines()[-1]) == []  # neither hrg_jax nor flax imported
    got = np.load(tmp_path / "out.npz")
    assert got["valid"].any()
    for k, v in ref.items():
        np.testing.assert_allclose(got[k], v, rtol=1e-5, atol=1e-5, err_msg=k)


def test_cli_single_and_folder(ggcnn_dir: Path, tmp_path: Path) -> None:
    d = _shared("jacquard_samples", OBJ)
    rep = cli_main([str(ggcnn_dir), "--depth", str(d / f"0_{OBJ}_perfect_depth.tiff"), "--intrinsics",
                    ",".join(map(str, INTR)), "--top-k", "3", "--out", str(tmp_path / "g.json"),
                    "--figure", str(tmp_path / "g.png")])
    data = json.loads((tmp_path / "g.json").read_text())
    assert data == json.loads(json.dumps(rep)) and (tmp_path / "g.png").stat().st_size > 10_000
    g = data["images"][0]["grasps"][0]
    assert set(g) == {"rank", "row", "col", "angle", "opening", "jaw", "quality", "camera"}
    assert set(g["camera"]) == {"centre", "approach", "opening_axis", "yaw", "opening_m", "jaw_m"}
    rep = cli_main([str(ggcnn_dir), "--depth", str(d), "--pattern", "*perfect_depth.tiff", "--out", str(tmp_path / "f.json")])
    assert len(rep["images"]) == 5 and all(im["grasps"] and im["grasps"][0]["camera"] is None for im in rep["images"])
    with pytest.raises(SystemExit, match="4 values"):
        cli_main([str(ggcnn_dir), "--depth", str(d / f"0_{OBJ}_perfect_depth.tiff"), "--intrinsics", "1,2,3",
                  "--out", str(tmp_path / "x.json")])


def test_cli_tta_overrides_the_models_symmetry(ggcnn_dir: Path, tmp_path: Path) -> None:
    """--tta d4 runs the network on the 8 turned and mirrored copies instead of the model's own
    none: the predictor loaded with tta="d4" gives the same grasps, the plain one others."""
    depth = _shared("jacquard_samples", OBJ) / f"0_{OBJ}_perfect_depth.tiff"
    argv = [str(ggcnn_dir), "--depth", str(depth), "--top-k", "1"]
    d4 = cli_main(argv + ["--tta", "d4", "--out", str(tmp_path / "d4.json")])["images"][0]["grasps"][0]
    plain = cli_main(argv + ["--out", str(tmp_path / "p.json")])["images"][0]["grasps"][0]
    assert d4["quality"] != plain["quality"]
    pred = GraspPredictor.load(ggcnn_dir, tta="d4")
    assert pred.tta == "d4" and pred.with_window(None).tta == "d4"
    top = pred(read_depth(str(depth)), top_k=1)[0]
    assert abs(top.quality - d4["quality"]) < 1e-4
    with pytest.raises(SystemExit):
        cli_main(argv + ["--tta", "d8", "--out", str(tmp_path / "x.json")])


@pytest.fixture(scope="module")
def tiny_rgbd(tmp_path_factory: pytest.TempPathFactory) -> GraspPredictor:
    """A random GG-CNN for RGB-D input at 32 px (bad-input checks happen before any compile)."""
    module = models.get("ggcnn", input_channels=4)
    variables = module.init(jax.random.key(0), jnp.zeros((1, 32, 32, 4)), train=False)
    out = models.save(tmp_path_factory.mktemp("rgbd"), "ggcnn", 4, variables, input_mode="rgbd")
    return GraspPredictor.load(out, image_size=32)


def test_bad_inputs_give_clear_errors(tiny_rgbd: GraspPredictor) -> None:
    depth, rgb = np.full((40, 48), 0.6, np.float32), np.zeros((40, 48, 3), np.uint8)
    cases = [
        (dict(depth=np.zeros((0, 48), np.float32), rgb=rgb), ValueError, "empty"),
        (dict(depth=np.zeros_like(depth), rgb=rgb), ValueError, "no valid depth"),
        (dict(depth=np.full_like(depth, np.nan), rgb=rgb), ValueError, "no valid depth"),
        (dict(depth=(depth * 1000).astype(np.uint16), rgb=rgb), TypeError, "millimetres"),
        (dict(depth=depth[None, None], rgb=rgb), ValueError, r"\[H, W\]"),
        (dict(depth=depth, rgb=rgb.astype(np.float32)), TypeError, "uint8"),
        (dict(depth=depth, rgb=rgb[:, :40]), ValueError, "same size"),
        (dict(depth=depth), ValueError, "reads RGB"),
        (dict(depth=depth, rgb=rgb, intrinsics=(500.0, 500.0, 24.0)), ValueError, "4 values"),
        (dict(depth=depth, rgb=rgb, intrinsics=(500.0, -1.0, 24.0, 20.0)), ValueError, "positive"),
        (dict(depth=depth, rgb=rgb, top_k=0), ValueError, "top_k"),
    ]
    for kwargs, err, msg in cases:
        with pytest.raises(err, match=msg):
            tiny_rgbd(**kwargs)


def test_no_grasp_above_threshold_is_empty(tiny_rgbd: GraspPredictor) -> None:
    """A network whose Q map is zero everywhere returns no grasp, not a garbage one."""
    zero = jax.tree_util.tree_map(jnp.zeros_like, tiny_rgbd.variables)
    pred = GraspPredictor(tiny_rgbd.module, zero, tiny_rgbd.spec, tiny_rgbd.protocol)
    depth = np.random.default_rng(0).uniform(0.5, 0.7, (40, 48)).astype(np.float32)
    rgb = np.zeros((40, 48, 3), np.uint8)
    assert pred(depth, rgb, intrinsics=(50.0, 50.0, 23.5, 19.5)) == []
    assert pred(depth[None].repeat(2, 0), rgb[None].repeat(2, 0)) == [[], []]


def test_missing_preprocess_record_falls_back(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    module = models.get("ggcnn", input_channels=1)
    variables = module.init(jax.random.key(0), jnp.zeros((1, 32, 32, 1)), train=False)
    out = models.save(tmp_path / "m", "ggcnn", 1, variables, input_mode="d", extra={"image_size": 64})
    spec = json.loads((out / "model.json").read_text())
    spec.pop("preprocess", None)
    (out / "model.json").write_text(json.dumps(spec))
    with caplog.at_level("WARNING", logger="hrg_jax.predict"):
        pred = GraspPredictor.load(out)
    assert pred.protocol == Protocol("d", 64, None, "unknown") and "no 'preprocess' record" in caplog.text


def test_simulator_perception_uses_the_predictor_core() -> None:
    """sim.camera's input and decoder are the predictor's, bit-identical to fill+normalise+decode."""
    from hrg_jax import grasp as hgrasp
    from hrg_jax.data import preprocess
    from sim import camera as cam

    depth = jnp.asarray(np.random.default_rng(1).uniform(0.3, 0.5, (32, 32)), jnp.float32).at[3:6, 4:9].set(0.0)
    ref = preprocess.normalise_depth(preprocess.fill_depth_holes(depth, xp=jnp), xp=jnp)[..., None]
    assert np.array_equal(np.asarray(cam.network_input(depth)), np.asarray(ref))
    levelled = preprocess.normalise_depth(preprocess.level_depth(preprocess.fill_depth_holes(depth, xp=jnp), xp=jnp),
                                          xp=jnp)[..., None]
    assert np.array_equal(np.asarray(cam.network_input(depth, level=True)), np.asarray(levelled))
    assert not np.array_equal(np.asarray(levelled), np.asarray(ref))
    maps = {k: jnp.asarray(np.random.default_rng(i).random((32, 32)), jnp.float32) for i, k in enumerate(core.MAPS)}
    ours = core.decode(maps, (32, 32), cam.sim_protocol(32), top_k=3, min_distance=3)
    theirs = hgrasp.decode_with_scores(*(maps[k] for k in core.MAPS), max_grasps=3, min_distance=3)
    for a, b in zip(ours, theirs):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_matched_window_from_depth_and_intrinsics(tmp_path: Path) -> None:
    """A built-in-trained model on a real sensor frame: the window that gives the frame the
    training pixel scale, from fx and the depth (the CLI's --match-scale), levelling kept."""
    from hrg_jax.data.preprocess import preprocess_spec

    module = models.get("ggcnn", input_channels=1)
    variables = module.init(jax.random.key(0), jnp.zeros((1, 32, 32, 1)), train=False)
    out = models.save(tmp_path / "m", "ggcnn", 1, variables, input_mode="d",
                      extra={"preprocess": preprocess_spec("synthetic", "d", 32, m_per_px=3.2e-3, level=True)})
    pred = GraspPredictor.load(out)
    assert pred.protocol.image_size == 32 and pred.protocol.level and pred.protocol.crop_size is None
    flat = np.full((120, 160), 1.0, np.float32)
    flat[30:90, 40:110] = 0.0  # holes, most of the central half: they do not count
    assert pred.matched_window(flat, (625.0, 625.0, 80.0, 60.0)) == round(32 * 3.2e-3 * 625.0 / 1.0)  # 64
    assert pred.matched_window(flat * 2, (625.0, 625.0, 80.0, 60.0)) == 32  # twice as far: half the window
    with pytest.raises(ValueError, match="intrinsics"):
        pred.matched_window(flat, None)
    moved = pred.with_window(64)
    assert moved.protocol.crop_size == 64 and moved.protocol.level and moved.threshold == pred.threshold
    # The CLI on a real Cornell frame (range about 1 m, fx about 640: a window near 65 px at 32 px).
    cornell = _shared("cornell_samples", "01", "pcd0100d.tiff")
    rep = cli_main([str(out), "--depth", str(cornell), "--intrinsics", "640,640,320,240", "--match-scale",
                    "--out", str(tmp_path / "g.json")])
    assert 50 <= rep["crop_size"] <= 80 and rep["image_size"] == 32
    with pytest.raises(SystemExit):
        cli_main([str(out), "--depth", str(cornell), "--match-scale", "--out", str(tmp_path / "x.json")])


def test_crops_model_predicts_full_cornell_frames_at_the_crops_scale(tmp_path: Path) -> None:
    """A model trained on the Cornell crops, given a 480x640 Cornell frame, looks at the centred
    321 px window (the crops' scale): by default in the API, the CLI and the exported program;
    a chosen window and other shapes keep theirs."""
    from hrg_jax.data.preprocess import preprocess_spec

    module = models.get("ggcnn", input_channels=3)
    variables = module.init(jax.random.key(0), jnp.zeros((1, 32, 32, 3)), train=False)
    out = models.save(tmp_path / "m", "ggcnn", 3, variables, input_mode="rgb",
                      extra={"preprocess": preprocess_spec("cornell_crops", "rgb", 32)})
    pred = GraspPredictor.load(out, threshold=0.0)
    assert pred.protocol.crop_size is None  # a crop: the whole image
    assert pred.for_shape((480, 640)).protocol.crop_size == 321
    assert pred.for_shape((224, 224)) is pred and pred.frame_window((224, 224)) is None
    frame = read_rgb(_shared("cornell_samples", "01", "pcd0100r.png"))
    window = pred.for_shape(frame.shape).arrays(None, frame, top_k=1)
    assert np.array_equal(pred.arrays(None, frame, top_k=1)["rects"], window["rects"])
    whole = pred.with_window(None).arrays(None, frame, top_k=1)
    assert not np.array_equal(whole["rects"], window["rects"])
    fixed = GraspPredictor.load(out, crop_size=200, threshold=0.0)
    assert fixed.for_shape((480, 640)) is fixed and fixed.protocol.crop_size == 200
    rep = cli_main([str(out), "--rgb", str(_shared("cornell_samples", "01", "pcd0100r.png")), "--threshold", "0",
                    "--out", str(tmp_path / "g.json")])
    assert rep["crop_size"] == 321
    rep = cli_main([str(out), "--rgb", str(_shared("cornell_samples", "01", "pcd0100r.png")), "--crop-size", "0",
                    "--out", str(tmp_path / "g0.json")])
    assert rep["crop_size"] is None
    pred.export(tmp_path / "exp", (480, 640), top_k=1)
    assert json.loads((tmp_path / "exp" / "meta.json").read_text())["preprocess"]["crop_size"] == 321
