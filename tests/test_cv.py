"""hrg_jax.cv: a recipe on the cv folds of the Cornell crops, resumable, one table, no mixing."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from test_data_crops import _crops

from hrg_jax import cv
from hrg_jax.config import parse_args


def test_fold_configs_and_recipe_guard(tmp_path: Path) -> None:
    recipe = parse_args(["--preset", "cornell_rgb", "--data-dir", "D"])
    cfgs = cv.fold_configs(recipe, tmp_path, [0, 3])
    assert [(c.split, c.fold, Path(c.workdir).name) for c in cfgs] == [("cv", 0, "fold0"), ("cv", 3, "fold3")]
    assert all(c.lr == recipe.lr and c.epochs == recipe.epochs for c in cfgs)
    with pytest.raises(ValueError, match="folds are 0..4"):
        cv.fold_configs(recipe, tmp_path, [5])
    with pytest.raises(ValueError, match="cornell_crops"):
        cv.fold_configs(parse_args(["--preset", "quick"]), tmp_path, [0])
    cv.check_recipe(tmp_path, cv.recipe_record(recipe))
    cv.check_recipe(tmp_path, cv.recipe_record(recipe))  # the same recipe: accepted
    other = parse_args(["--preset", "cornell_rgb", "--data-dir", "D", "--image-size", "224"])
    with pytest.raises(ValueError, match="image_size differ"):
        cv.check_recipe(tmp_path, cv.recipe_record(other))
    record = {**cv.recipe_record(recipe), "eigen_convolutions": not cv.recipe_record(recipe)["eigen_convolutions"]}
    with pytest.raises(ValueError, match="eigen_convolutions"):
        cv.check_recipe(tmp_path, record)  # another convolution library: other bits


def test_summary_table(tmp_path: Path) -> None:
    rows = [{"fold": k, "accuracy": a, "accuracy_topn": 1.0, "n_images": 10, "train_s": 60.0, "real_cornell": r,
             "real_cornell_n": 20, "workdir": "w"} for k, (a, r) in enumerate([(0.9, 0.5), (0.8, 0.75)])]
    s = cv.summarise(rows, {"recipe": {}, "eigen_convolutions": True}, "python -m hrg_jax.cv X", tmp_path)
    assert s["accuracy"]["mean"] == pytest.approx(0.85) and s["accuracy"]["std"] == pytest.approx(np.std([0.9, 0.8], ddof=1))
    table = (tmp_path / "cv.md").read_text()
    assert "| 0 | 10 | 90.0% | 100.0% | 10/20 | 1.0 |" in table and "85.0 ± 7.1%" in table
    assert json.loads((tmp_path / "cv.json").read_text())["real_cornell"]["mean"] == pytest.approx(0.625)


def test_cv_command_trains_resumes_and_refuses_per_fold_flags(tmp_path: Path) -> None:
    # blocks 20..27 (ids 200-279, block 24 is the fixed held-out one): each cv fold has crops
    data = _crops(tmp_path / "crops", [200, 205, 210, 215, 220, 230, 235, 240, 245, 250, 260, 270])
    argv = ["--out", str(tmp_path / "out"), "--folds", "0", "1", "--quiet", "--preset", "cornell_rgb",
            "--data-dir", str(data), "--model", "hrgnet_tiny", "--init-from", "", "--image-size", "32",
            "--batch-size", "2", "--epochs", "1", "--num-workers", "0",
            "--tta", "none", "--jaw-ratio", "0.5"]  # scored plain (the decode rows below): d4 traced only there
    summary = cv.main(argv)
    assert [r["fold"] for r in summary["folds"]] == [0, 1] and summary["n_folds"] == 2
    n_val = sum(r["n_images"] for r in summary["folds"])
    held_out = {240, 245}
    assert 0 < n_val <= 12 - len(held_out)
    for r in summary["folds"]:
        cfg = json.loads((Path(r["workdir"]) / "config.json").read_text())
        assert cfg["split"] == "cv" and cfg["fold"] == r["fold"]
    mtime = (tmp_path / "out" / "fold0" / "model.json").stat().st_mtime
    again = cv.main(argv)  # finished folds are scored from their results, not trained again
    assert (tmp_path / "out" / "fold0" / "model.json").stat().st_mtime == mtime
    assert again["accuracy"] == summary["accuracy"]
    assert "mean ± std" in (tmp_path / "out" / "cv.md").read_text()
    # Folds are scored in float32 on every CPU; a result of another precision is scored again.
    scored = tmp_path / "out" / "fold0" / "results.json"
    assert json.loads(scored.read_text())["precision"] == "float32"
    stale = {**json.loads(scored.read_text()), "precision": "bfloat16", "accuracy": -1.0}
    scored.write_text(json.dumps(stale))
    assert cv.main(argv)["accuracy"] == summary["accuracy"]
    assert json.loads(scored.read_text())["precision"] == "float32"
    # Decodings scored on the same folds: the default one gives evaluate.py's figure exactly.
    cv.main(argv + ["--decodings", "q_sigma=0,2", "threshold=0,0.2", "jaw=0.5,2", "tta=none,d4"])
    every = json.loads((tmp_path / "out" / "decode.json").read_text())["rows"]
    assert len(every) == 2 * 4 * 2 * 2 and {r["tta"] for r in every} == {"none", "d4"}
    assert {(r["fold"], r["tta"], r["q_sigma"], r["threshold"]) for r in every if r["jaw"] == 2.0} == {
        (r["fold"], r["tta"], r["q_sigma"], r["threshold"]) for r in every if r["jaw"] == 0.5}
    both = [r for r in every if r["jaw"] == 0.5]
    rows = [r for r in both if r["tta"] == "none"]
    assert {(r["q_sigma"], r["threshold"]) for r in rows} == {(0.0, 0.0), (0.0, 0.2), (2.0, 0.0), (2.0, 0.2)}
    for r in summary["folds"]:
        default = next(d for d in rows if d["fold"] == r["fold"] and (d["q_sigma"], d["threshold"]) == (2.0, 0.2))
        assert default["correct"] == round(r["accuracy"] * r["n_images"]) and default["n_images"] == r["n_images"]
        # threshold 0 always answers: never fewer correct than a threshold that may answer nothing
        loose = next(d for d in rows if d["fold"] == r["fold"] and (d["q_sigma"], d["threshold"]) == (2.0, 0.0))
        assert loose["n_images"] == r["n_images"] and loose["correct"] >= default["correct"]
    assert "| none | 2 | 0.2 | 0.5 |" in (tmp_path / "out" / "decode.md").read_text()
    assert "| d4 | 2 | 0.2 | 2 |" in (tmp_path / "out" / "decode.md").read_text()
    # without tta=..., the recipe's own group is decoded (the row that equals the fold table)
    assert {d["tta"] for d in cv.parse_decodings(["q_sigma=0,2"], "d4")} == {"d4"}
    assert [d["tta"] for d in cv.parse_decodings(["tta=d4_zoom,d4@0.8/1.2"])] == ["d4_zoom", "d4@0.8/1.2"]
    assert [d["angle"] for d in cv.parse_decodings(["angle=0,0.5"], "d4", 0.7, 1.0)] == [0.0, 0.5]
    assert cv.parse_decodings([], "d4", 0.7, 1.0)[0]["angle"] == 1.0  # the recipe's own
    with pytest.raises(SystemExit, match="q_sigma=V"):
        cv.main(argv + ["--decodings", "sigma=1"])
    with pytest.raises(SystemExit, match="tta groups are none, mirror, rot4, d4"):
        cv.main(argv + ["--decodings", "tta=d8"])
    with pytest.raises(SystemExit, match="--fold is set per fold"):
        cv.main(argv + ["--fold", "2"])


def test_one_decode_program_scores_every_threshold_and_jaw_as_their_own_programs() -> None:
    """cv's decode grid compiles only the smoothing in; its threshold, jaw and angle power are
    inputs, and give the counts that a program compiled for each cell gives (random maps, labels
    near the peaks)."""
    import jax
    import jax.numpy as jnp

    from hrg_jax.grasp import decode_batch
    from hrg_jax.metrics import grasp_correct

    rng = np.random.default_rng(0)
    maps = {k: jnp.asarray(rng.uniform(0, 1, (12, 32, 32)).astype(np.float32)) for k in ("pos", "width")}
    maps.update({k: jnp.asarray(rng.normal(size=(12, 32, 32)).astype(np.float32)) for k in ("cos", "sin")})
    top = np.asarray(decode_batch(maps, max_grasps=1, width_scale=20.0).rects)
    labels = jnp.asarray(np.repeat(top + rng.normal(scale=1.0, size=top.shape).astype(np.float32), 2, axis=1))
    valid = jnp.ones(labels.shape[:2], bool)
    counts = []
    for threshold, jaw, angle in ((0.2, 0.7, 0.0), (0.6, 2.0, 0.0), (0.2, 0.7, 2.0)):
        own = jax.jit(lambda m, g, gv: grasp_correct(*decode_batch(m, max_grasps=1, width_scale=20.0, q_sigma=2.0,
                                                                   threshold=threshold, jaw_ratio=jaw,
                                                                   angle_power=angle)[:2], g, gv))
        got = cv._score_decoding(maps, labels, valid, np.float32(threshold), np.float32(jaw), np.float32(angle),
                                 q_sigma=2.0, width_scale=20.0)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(own(maps, labels, valid)))
        counts.append(int(np.asarray(got).sum()))
    assert counts[0] > counts[1]  # threshold 0.6 and a jaw twice the opening miss labels 0.2 and 0.7 meet
    assert counts[2] != counts[0]  # ranking by the angle maps' agreement moves peaks off the labels
