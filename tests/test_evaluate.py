"""evaluate.py on a converted GG-CNN (real Cornell weights) and on a training workdir."""
from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from hrg_jax import models
from hrg_jax.config import TrainConfig
from hrg_jax.evaluate import main as evaluate_main
from hrg_jax.grasp import decode_batch
from hrg_jax.metrics import grasp_correct

def test_evaluate_converted_ggcnn_on_real_jacquard(converted_ggcnn: Path, jacquard_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    res = evaluate_main([str(converted_ggcnn), "--dataset", "jacquard", "--data-dir", str(jacquard_dir),
                         "--split", "all", "--image-size", "224", "--top-n", "3", "--batch-size", "4",
                         "--figures", "2", "--out", str(out)])
    saved = json.loads((out / "results.json").read_text())
    for key in ("accuracy", "n_images", "ms_per_image", "model", "checkpoint_step", "dataset", "split"):
        assert key in saved, key
    assert saved == json.loads(json.dumps(res))
    assert saved["n_images"] == 8 and saved["model"] == "ggcnn" and saved["dataset"] == "jacquard"
    assert saved["ms_per_image"] > 0 and saved["label_crop_leak"] is False
    assert len(list((out / "figures").glob("example_*.png"))) == 2

    # The same numbers by hand: predictor + decode + metric over the same inputs.
    from hrg_jax.pipeline import make_split_loader

    cfg = TrainConfig(model="ggcnn", dataset="jacquard", data_dir=str(jacquard_dir), image_size=224, input="d")
    predict = models.load(converted_ggcnn)
    hits1, hits3, n = 0, 0, 0
    for batch in make_split_loader(cfg, tmp_path, "all", 4):
        dec = decode_batch(predict(batch["image"]), max_grasps=3)
        gt, gv = jnp.asarray(batch["grasps"]), jnp.asarray(batch["grasps_valid"])
        hits1 += int(np.sum(grasp_correct(dec.rects[:, :1], dec.valid[:, :1], gt, gv)))
        hits3 += int(np.sum(grasp_correct(dec.rects, dec.valid, gt, gv)))
        n += len(batch["image"])
    assert n == 8
    assert saved["accuracy"] == hits1 / n and saved["accuracy_topn"] == hits3 / n
    assert saved["accuracy_topn"] >= saved["accuracy"]


def test_evaluate_training_workdir(tmp_path: Path) -> None:
    from hrg_jax.data import synthetic
    from hrg_jax.train import train

    data = synthetic.generate(tmp_path / "data", 12, seed=3, rc=synthetic.RenderConfig(size=48, rgb="raycast"),
                              progress=False, workers=1)
    cfg = TrainConfig(model="ggcnn", data_dir=str(data), image_size=32, batch_size=4, epochs=1, lr=1e-3,
                      workdir=str(tmp_path / "run"), num_workers=0, max_grasps=16, top_n=2, level_depth=True)
    result = train(cfg, quiet=True)
    for checkpoint in ("final", "latest"):
        res = evaluate_main([str(tmp_path / "run"), "--checkpoint", checkpoint, "--top-n", "2", "--batch-size", "4",
                             "--out", str(tmp_path / checkpoint), "--montage", "3"])
        assert res["checkpoint_step"] == result.step
        # the montage draws the wrong images, at most 3 of them
        assert (tmp_path / checkpoint / "misses.png").is_file() == (res["accuracy"] < 1)
        assert res["accuracy"] == pytest.approx(result.val["accuracy"])  # same split, same model, same metric
        assert res["n_images"] == result.val["n_images"] and res["level_depth"] is True
    # The exported model alone (no config.json) carries its levelled depth to evaluation and prediction.
    import shutil

    from hrg_jax.predict import GraspPredictor

    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(tmp_path / "run" / "model.json", alone)
    shutil.copytree(tmp_path / "run" / "variables", alone / "variables")
    res = evaluate_main([str(alone), "--dataset", "synthetic", "--data-dir", str(data), "--top-n", "2",
                         "--batch-size", "4"])
    assert res["level_depth"] is True and res["accuracy"] == pytest.approx(result.val["accuracy"])
    assert GraspPredictor.load(alone).protocol.level
    assert evaluate_main([str(alone), "--dataset", "synthetic", "--data-dir", str(data), "--no-level-depth",
                          "--batch-size", "4"])["level_depth"] is False
    # A run not exported yet (model.json absent, as during training): its checkpoint is shown real
    # images at the training scale all the same, read from the cached built-in set.
    from hrg_jax.evaluate import load_model
    from hrg_jax.pipeline import config_pixel_scale

    exported = load_model(tmp_path / "run", "final")[0]["preprocess"]
    (tmp_path / "run" / "model.json").rename(tmp_path / "model.json.away")
    during = load_model(tmp_path / "run", "latest")[0]["preprocess"]
    assert during == exported and during["m_per_px"] == pytest.approx(config_pixel_scale(cfg, tmp_path / "run"))


def test_a_models_test_time_symmetry_and_jaw_go_with_it(tmp_path: Path) -> None:
    """--tta d4 --jaw-ratio 0.7 --angle-power 0.5 at training: validation, model.json,
    evaluate.py's default and the predictor all average the maps over the 8 turned and mirrored
    copies, rank peaks by Q x rho^0.5 and draw a rectangle's jaw at 0.7 of its opening;
    evaluate.py's --tta, --jaw-ratio and --angle-power override them."""
    from hrg_jax.data import synthetic
    from hrg_jax.predict import GraspPredictor
    from hrg_jax.train import train

    data = synthetic.generate(tmp_path / "data", 12, seed=3, rc=synthetic.RenderConfig(size=48, rgb="raycast"),
                              progress=False, workers=1)
    cfg = TrainConfig(model="ggcnn", data_dir=str(data), image_size=32, batch_size=4, epochs=1, lr=1e-3,
                      workdir=str(tmp_path / "run"), num_workers=0, max_grasps=16, top_n=2, tta="d4", jaw_ratio=0.7,
                      angle_power=0.5)
    result = train(cfg, quiet=True)
    spec = json.loads((tmp_path / "run" / "model.json").read_text())
    assert spec["tta"] == "d4" and spec["jaw_ratio"] == 0.7 and spec["angle_power"] == 0.5
    own = evaluate_main([str(tmp_path / "run"), "--top-n", "2", "--batch-size", "4", "--out", str(tmp_path / "own")])
    assert own["tta"] == "d4" and own["jaw_ratio"] == 0.7 and own["angle_power"] == 0.5
    assert own["accuracy"] == pytest.approx(result.val["accuracy"])
    plain = evaluate_main([str(tmp_path / "run"), "--top-n", "2", "--batch-size", "4", "--tta", "none",
                           "--jaw-ratio", "0.5", "--angle-power", "0", "--out", str(tmp_path / "plain")])
    assert plain["tta"] == "none" and plain["jaw_ratio"] == 0.5 and plain["angle_power"] == 0.0
    assert plain["n_images"] == own["n_images"]
    # the predictor averages the same way: on a square frame at the network's size its d4 maps
    # are the mean of its plain maps of the 8 turned and mirrored frames, each turned back
    from hrg_jax.tta import GROUPS, transform_images, untransform_maps

    pred = GraspPredictor.load(tmp_path / "run")
    assert pred.tta == "d4" and pred.decoding.jaw_ratio == 0.7
    plain_pred = GraspPredictor(pred.module, pred.variables, {**pred.spec, "tta": "none"}, pred.protocol)
    depth = jnp.asarray(np.random.default_rng(0).uniform(0.5, 0.7, (1, 32, 32)), jnp.float32)
    intr = jnp.full((1, 4), jnp.nan)
    maps = lambda p, d: {k[4:]: v for k, v in p._run(p.variables, d, None, intr, top_k=1, with_maps=True).items()
                         if k.startswith("map_")}
    want = None
    for k, mirror, _ in GROUPS["d4"]:
        moved = transform_images(depth[..., None], k, mirror)[..., 0]
        back = untransform_maps(maps(plain_pred, moved), k, mirror)
        want = back if want is None else {n: want[n] + back[n] for n in back}
    got = maps(pred, depth)
    for name in got:
        np.testing.assert_allclose(np.asarray(got[name]), np.asarray(want[name]) / 8, atol=1e-5, err_msg=name)
    # the predictor's rectangles (source pixels) have jaws 0.7 of their openings
    low = GraspPredictor(pred.module, pred.variables, pred.spec, pred.protocol, threshold=-1.0)
    assert low.decoding.angle_power == 0.5
    out = low._run(low.variables, depth, None, intr, top_k=2)
    rects, valid = np.asarray(out["rects"][0]), np.asarray(out["valid"][0])
    assert valid.any() and (rects[valid, 3] > 0).all()
    np.testing.assert_allclose(rects[valid, 4], 0.7 * rects[valid, 3], rtol=1e-5)
    with pytest.raises(ValueError, match="tta"):
        TrainConfig(tta="d8").validate()
