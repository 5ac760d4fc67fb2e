"""Jacquard reader on the real samples, preprocessing/augmentation geometry, the loader."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from hrg_jax.data import Loader, build_dataset
from hrg_jax.data.augment import Augmentation, rot90_image, rot90_rects
from hrg_jax.data.jacquard import JacquardSource, format_grasps, parse_grasps, split_by_object
from hrg_jax.data.loader import pad_grasps
from hrg_jax.data.preprocess import fill_depth_holes, level_depth, normalise_depth, prepare
from hrg_jax.grasp import draw_targets


def test_grasp_counts_equal_file_lines(jacquard_dir):
    src = JacquardSource(jacquard_dir)
    assert len(src) == 8
    for i in range(len(src)):
        lines = [ln for ln in src.paths(i)["grasps"].read_bytes().split(b"\r\n") if ln.strip()]
        assert len(src.load(i, rgb=False, depth=False).grasps) == len(lines)


def test_angle_sign_puts_fingertips_off_the_object(jacquard_dir):
    """docs/FACTS.md §3 '-theta': with it the fingertips land beside the object far more often."""
    src = JacquardSource(jacquard_dir)
    off = {1: [], -1: []}
    for i in range(len(src)):
        s = src.load(i, rgb=False, depth=False)
        for sign in off:
            a = sign * s.grasps[:, 2]
            d = np.stack([-np.sin(a), np.cos(a)], 1) * s.grasps[:, 3:4] / 2
            for tip in (s.grasps[:, :2] + d, s.grasps[:, :2] - d):
                r, c = np.clip(np.round(tip).astype(int), 0, 1023).T
                off[sign].append(s.mask[r, c] == 0)
    assert np.mean(np.concatenate(off[1])) > np.mean(np.concatenate(off[-1])) + 0.1


def test_real_targets_round_trip_100_percent(jacquard_dir):
    from hrg_jax.data.check import inspect_dataset

    summary = inspect_dataset(jacquard_dir, "jacquard")
    assert summary["n_samples"] == 8 and summary["n_bad"] == 0
    assert summary["roundtrip_accuracy"] == 1.0
    assert summary["image_sizes"] == {"1024x1024": 8}


def _above_table(depth: np.ndarray, background: np.ndarray, margin: float) -> np.ndarray:
    """Pixels above a plane fitted to the background depth (Jacquard's table is tilted)."""
    r, c = np.mgrid[: depth.shape[0], : depth.shape[1]]
    a = np.c_[r[background], c[background], np.ones(background.sum())]
    coef = np.linalg.lstsq(a, depth[background], rcond=None)[0]
    return depth < coef[0] * r + coef[1] * c + coef[2] - margin


def test_rgb_depth_mask_alignment_survives_augmentation(jacquard_dir):
    src = JacquardSource(jacquard_dir)
    for i in (0, 6):
        s = src.load(i)
        obj = s.mask > 0
        from_depth = _above_table(s.depth, ~obj, 0.003)
        assert (from_depth & obj).sum() / (from_depth | obj).sum() > 0.9, "mask and depth misaligned"
        # the RGB image is aligned too: object pixels differ in colour from the table's
        assert np.abs(s.rgb[obj].mean(0) - s.rgb[~obj].mean(0)).max() > 10
        # run the mask through the RGB path and the depth through the depth path together
        mask3 = np.repeat(s.mask[..., None], 3, -1)
        for aug in (Augmentation(0, 1.0), Augmentation(1, 0.6), Augmentation(3, 0.8)):
            img, rects = prepare(mask3, s.depth, s.grasps, output_size=96, input_mode="rgbd", aug=aug)
            obj_rgb = img[..., 1] > img[..., 1].min() + 0.5
            grown = cv2.dilate(obj_rgb.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            core = cv2.erode(obj_rgb.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            obj_depth = _above_table(img[..., 0], ~grown, 0.003)
            assert obj_depth[core].mean() > 0.9 and grown[obj_depth].mean() > 0.95
            r, c = np.round(rects[:, :2]).astype(int).T
            keep = (r >= 0) & (r < 96) & (c >= 0) & (c < 96)
            assert obj_rgb[r[keep], c[keep]].mean() > 0.8, "rectangle centres left the object"


def test_split_is_by_object_and_deterministic(jacquard_dir):
    src = JacquardSource(jacquard_dir)
    tr, va = split_by_object(src.objects)
    assert set(tr) | set(va) == set(range(8)) and not set(tr) & set(va)
    assert not {src.objects[i] for i in tr} & {src.objects[i] for i in va}
    objs = [f"o{k:02d}" for k in range(20) for _ in range(3)]
    tr, va = split_by_object(objs)
    assert len(tr) == 54 and len(va) == 6 and {objs[i] for i in va} == {"o18", "o19"}


def test_grasp_file_round_trip(tmp_path):
    rects = np.array([[10.5, 20.25, 0.3, 30.0, 12.0], [5, 6, -1.2, 8, 4]], np.float32)
    p = tmp_path / "0_x_grasps.txt"
    p.write_bytes(format_grasps(rects).encode())
    assert b"\r\n" in p.read_bytes()
    np.testing.assert_allclose(parse_grasps(p), rects, atol=1e-3)


def test_rotation_of_rects_matches_rotation_of_maps():
    rects = np.array([[20, 30, 0.4, 24, 8], [40, 12, -1.3, 16, 6]], np.float32)
    base = draw_targets(rects, (64, 64))["pos"]
    for k in range(4):
        drawn = draw_targets(rot90_rects(rects, k, 64), (64, 64))
        rotated = rot90_image(base, k)
        assert (drawn["pos"] != rotated).mean() < 0.01
        ang = rot90_rects(rects, k, 64)[:, 2]
        assert np.all((ang >= -np.pi / 2) & (ang < np.pi / 2))


def test_pad_grasps_keeps_a_deterministic_subset():
    r = np.arange(50 * 5, dtype=np.float32).reshape(50, 5)
    g, v = pad_grasps(r, 8)
    assert v.all() and np.array_equal(g, pad_grasps(r, 8)[0]) and g[0, 0] == 0
    g, v = pad_grasps(r[:3], 8)
    assert v.sum() == 3 and np.all(g[3:] == 0)


@pytest.fixture(scope="module")
def tiny_synthetic(tmp_path_factory):
    """Six synthetic 64x64 images in Jacquard format (ray-cast RGB: fast, no GL needed)."""
    from hrg_jax.data import synthetic

    out = tmp_path_factory.mktemp("syn") / "set"
    synthetic.generate(out, 8, seed=1, rc=synthetic.RenderConfig(size=64, rgb="raycast"),
                       progress=False, workers=1)
    return out


def _loader(path, workers, train=True, seed=3):
    tr, va = build_dataset("synthetic", path, output_size=48, input_mode="rgbd")
    ds = tr if train else va
    return Loader(ds, batch_size=2, seed=seed, train=train, num_workers=workers, max_grasps=32)


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_batches_follow_the_contract(tiny_synthetic):
    b = next(iter(_loader(tiny_synthetic, 0)))
    assert b["image"].shape == (2, 48, 48, 4) and b["image"].dtype == np.float32
    for k in ("pos", "cos", "sin", "width"):
        assert b[k].shape == (2, 48, 48) and b[k].dtype == np.float32
    assert b["grasps"].shape == (2, 32, 5) and b["grasps_valid"].dtype == bool and b["index"].dtype == np.int64
    assert np.all(np.abs(b["image"][..., 0]) <= 1) and b["pos"].max() == 1


def test_the_loader_draws_the_configured_q_target(tiny_synthetic, tmp_path):
    from hrg_jax.config import TrainConfig
    from hrg_jax.grasp import draw_targets
    from hrg_jax.pipeline import make_loaders

    cfg = TrainConfig(dataset="synthetic", data_dir=str(tiny_synthetic), input="rgbd", image_size=48,
                      q_target="gaussian", batch_size=2).validate()
    assert all(ld.q_target == "gaussian" for ld in make_loaders(cfg, tmp_path))

    third = next(iter(_loader(tiny_synthetic, 0, train=False)))
    ld = _loader(tiny_synthetic, 0, train=False)
    ld.q_target = "gaussian"
    gauss = next(iter(ld))
    np.testing.assert_array_equal(gauss["pos"] > 0, third["pos"] > 0)
    np.testing.assert_array_equal(gauss["cos"], third["cos"])
    assert 0 < gauss["pos"][gauss["pos"] > 0].min() < 0.9 and gauss["pos"].max() > 0.99
    assert third["pos"][third["pos"] > 0].min() == 1.0
    image, rects = ld.dataset.example(0, None)
    np.testing.assert_array_equal(gauss["pos"][0], draw_targets(rects, (48, 48), q_target="gaussian")["pos"])
    with pytest.raises(ValueError, match="--q-target: 'disc'"):
        TrainConfig(q_target="disc").validate()


def test_validation_batches_are_unaugmented_and_ordered(tiny_synthetic):
    val = _loader(tiny_synthetic, 0, train=False)
    batches = list(val)
    idx = np.concatenate([b["index"] for b in batches])
    assert np.array_equal(idx, val.dataset.indices)
    s = val.dataset.source.load(int(idx[0]))
    # The pipeline's order: holes (here rays past the horizon of a steep view) filled, then resized.
    depth = cv2.resize(fill_depth_holes(s.depth), (48, 48), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(batches[0]["image"][0, ..., 0], normalise_depth(depth), atol=1e-5)


def test_level_depth_removes_a_tilted_table_and_keeps_objects():
    """A steep view's table (4.3 mm of depth a pixel, curved as range images are) goes to 0;
    objects keep their height, the far floor past the table's edge does not pull the fit."""
    import jax
    import jax.numpy as jnp

    rows, cols = np.mgrid[0:96, 0:96]
    depth = 0.9 + 0.0043 * rows - 0.0011 * cols + 2e-6 * rows * cols + 3e-6 * rows ** 2
    on_table = np.ones(depth.shape, bool)
    for (r0, r1, c0, c1), height in [((30, 50, 20, 45), 0.025), ((60, 70, 60, 90), 0.06)]:
        depth[r0:r1, c0:c1] -= height
        on_table[r0:r1, c0:c1] = False
    depth[:4] += 0.7  # the floor
    on_table[:4] = False
    depth = depth.astype(np.float32)
    out = level_depth(depth)
    assert np.abs(out[on_table]).max() < 1e-5
    np.testing.assert_allclose(out[30:50, 20:45], -0.025, atol=1e-5)
    np.testing.assert_allclose(out[60:70, 60:90], -0.06, atol=1e-5)
    assert np.abs(level_depth(depth - 0.3 * rows / 96) - out).max() < 1e-5  # any tilt: the same input
    np.testing.assert_allclose(np.asarray(jax.jit(lambda d: level_depth(d, xp=jnp))(depth)), out, atol=1e-6)
    image, _ = prepare(None, depth, np.zeros((0, 5), np.float32), output_size=96, input_mode="d", level=True)
    np.testing.assert_allclose(image[..., 0], normalise_depth(out), atol=1e-6)


def test_same_batches_for_any_worker_count(tiny_synthetic):
    serial, parallel = (list(_loader(tiny_synthetic, w)) for w in (0, 2))
    assert len(serial) == len(parallel) > 0  # zip alone would pass with one side empty
    for epoch_batches in zip(serial, parallel):
        _same(*epoch_batches)


def test_epochs_reshuffle_and_reaugment(tiny_synthetic):
    ld = _loader(tiny_synthetic, 0)
    e0, e1 = list(ld), list(ld)
    assert ld.state() == {"epoch": 2, "batch": 0}
    o0 = np.concatenate([b["index"] for b in e0])
    o1 = np.concatenate([b["index"] for b in e1])
    assert len(o0) == len(o1) == 6 and set(o0) | set(o1) <= set(ld.dataset.indices.tolist())
    assert not np.array_equal(o0, o1) or not np.array_equal(e0[0]["image"], e1[0]["image"])


def test_resume_yields_the_batches_it_would_have_had(tiny_synthetic):
    ref = _loader(tiny_synthetic, 0)
    stream = ref.forever()
    seen = [next(stream) for _ in range(5)]  # crosses an epoch boundary (3 batches per epoch)
    state = ref.state()
    expected = [next(stream) for _ in range(3)]
    resumed = _loader(tiny_synthetic, 2)
    resumed.restore(state)
    got = resumed.forever()
    for e in expected:
        _same(e, next(got))
    assert state == {"epoch": 1, "batch": 2} and len(seen) == 5


def test_a_new_dataset_is_one_registration(jacquard_dir, monkeypatch):
    """Datasets by name (hrg_jax.data.registry): a dataset registered under a new name builds,
    validates in a TrainConfig and gets its own splits and input checks, with no other edit."""
    from hrg_jax.config import TrainConfig
    from hrg_jax.data import JacquardSource, registry

    def halves(source, split, fold, n_folds, seed):
        idx = np.arange(len(source))
        val = idx % 2 == (1 if split == "odd" else 0)
        return idx[~val], idx[val], {"split": f"{split} views"}

    monkeypatch.setitem(registry._REGISTRY, "views", registry.Dataset(
        "views", open=JacquardSource, split=halves, splits=("odd", "even"), rgb_only=True))
    train, val = build_dataset("views", jacquard_dir, input_mode="rgb", output_size=32, scan=False)
    assert val.meta["split"] == "odd views" and len(train) == len(val) == 4
    assert build_dataset("views", jacquard_dir, input_mode="rgb", output_size=32, split="even", scan=False)[1].indices.tolist() == [0, 2, 4, 6]
    TrainConfig(dataset="views", data_dir=str(jacquard_dir), input="rgb").validate()
    with pytest.raises(ValueError, match="takes --split odd or even"):
        TrainConfig(dataset="views", data_dir=str(jacquard_dir), input="rgb", split="image").validate()
    with pytest.raises(ValueError, match="RGB images only"):
        TrainConfig(dataset="views", data_dir=str(jacquard_dir), input="d").validate()
    with pytest.raises(ValueError, match="dataset must be one of the registered datasets"):
        build_dataset("nonesuch", jacquard_dir)
