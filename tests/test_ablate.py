"""The ablation grid runs end to end, writes all outputs, and resumes skipping finished arms."""
from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import pytest

from hrg_jax import ablate, models
from hrg_jax.config import parse_args


def _args(out: Path, data: Path) -> list[str]:
    return ["--out", str(out), "--models", "ggcnn", "fcn", "--seeds", "0", "--epochs", "1", "--image-size", "32",
            "--batch-size", "4", "--data-dir", str(data), "--max-steps", "2", "--quiet"]


def test_two_arm_grid_end_to_end_and_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, jacquard_dir: Path) -> None:
    from hrg_jax.data import synthetic

    data = synthetic.generate(tmp_path / "data", 16, seed=5, rc=synthetic.RenderConfig(size=48, rgb="raycast"),
                              progress=False, workers=1)
    out = tmp_path / "grid"
    rows = ablate.main(_args(out, data) + ["--real", f"jacquard={jacquard_dir}"])
    assert [r["model"] for r in rows] == ["ggcnn", "fcn"]
    for r in rows:  # every run also scored on the real samples, with the same metric and split "all"
        res = json.loads((Path(r["workdir"]) / "real_jacquard" / "results.json").read_text())
        assert res["n_images"] == 8 and res["dataset"] == "jacquard" and r["real_jacquard"] == res["accuracy"]
    for name in ("results.csv", "results.md", "accuracy.png", "curves.png", "grid.json"):
        assert (out / name).is_file(), name
    with (out / "results.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == 2 and {t["arm"] for t in table} == {"ggcnn", "fcn"}
    md = (out / "results.md").read_text()
    assert "± " in md and "ggcnn" in md and "Budget shared by every run" in md and "jacquard (real" in md
    for r in rows:
        res = json.loads((Path(r["workdir"]) / "results.json").read_text())
        assert res["accuracy"] == r["accuracy"] and res["split"] == "val"

    # A rerun trains nothing: finished arms are skipped.
    calls: list[str] = []
    monkeypatch.setattr(ablate, "train", lambda cfg, **kw: calls.append(cfg.model))
    again = ablate.main(_args(out, data) + ["--real", f"jacquard={jacquard_dir}"])
    assert calls == []
    assert [r["accuracy"] for r in again] == [r["accuracy"] for r in rows]

    # An interrupted grid (second arm unfinished) continues with that arm only.
    (Path(rows[1]["workdir"]) / "results.json").unlink()
    monkeypatch.undo()
    seen: list[str] = []
    real_train = ablate.train
    monkeypatch.setattr(ablate, "train", lambda cfg, **kw: (seen.append(cfg.model), real_train(cfg, **kw))[1])
    ablate.main(_args(out, data))
    assert seen == ["fcn"]

    # The same OUT after the budget changed: the finished runs are another config's, refused
    # instead of counted as this one's.
    monkeypatch.setattr(ablate, "train", lambda cfg, **kw: pytest.fail("trained into a folder of another config"))
    with pytest.raises(SystemExit, match="another config \\(lr .*, now 0.000123\\)"):
        ablate.main(_args(out, data) + ["--lr", "1.23e-4"])


def test_presets_are_fair_grids() -> None:
    cpu = ablate.PRESETS["cpu"]
    assert len(cpu.seeds) >= 3 and cpu.base["image_size"] <= 96
    runs = ablate.run_configs(cpu, Path("out"))
    assert len(runs) == len(cpu.arms) * len(cpu.inputs) * len(cpu.seeds)
    budgets = {(c.epochs, c.image_size, c.batch_size, c.lr, c.data_dir, c.synthetic_num) for _, c in runs}
    assert len(budgets) == 1  # same data and budget for every arm
    fusion = {c.layer_fusion for a, c in runs if c.model.startswith("hrgnet")}
    assert fusion == {True, False}


def test_realism_preset_varies_only_the_data() -> None:
    spec = ablate.PRESETS["realism"]
    runs = ablate.run_configs(spec, Path("out"))
    assert len(runs) == len(spec.arms) * len(spec.seeds) and {c.model for _, c in runs} == {"hrgnet_tiny"}
    fields = ("synthetic_tilt_max", "synthetic_depth", "synthetic_kinds", "synthetic_scale_min_mm",
              "synthetic_label_margin", "synthetic_min_size_mm", "level_depth", "synthetic_objects",
              "synthetic_max_height_mm")
    data = {a.label: tuple(getattr(c, f) for f in fields) for a, c in runs}
    quick = parse_args(["--preset", "quick"])
    assert data["everything"] == tuple(getattr(quick, f) for f in fields) == (70.0, "noisy", "all", 1.5, 0.015, 10.0, True, 5, 0.0)
    changed = {label: [f for f, v, w in zip(fields, d, data["everything"]) if v != w] for label, d in data.items()}
    assert changed == {"everything": [], "raw depth (table not levelled)": ["level_depth"], "wide lenses near, tilt 0-60": ["synthetic_tilt_max", "synthetic_scale_min_mm"],
                       "labels 0.8 cm past the contacts": ["synthetic_label_margin"],
                       "objects from 2.4 cm": ["synthetic_min_size_mm"], "no camera tilt": ["synthetic_tilt_max"],
                       "no sensor noise": ["synthetic_depth"], "primitives only": ["synthetic_kinds"],
                       "1-2 objects under 6 cm": ["synthetic_objects", "synthetic_max_height_mm"]}
    budgets = {(c.epochs, c.image_size, c.batch_size, c.lr, c.synthetic_num, c.data_dir) for _, c in runs}
    assert len(budgets) == 1  # one cache root: each data arm gets its own set, keyed by its settings
    args = ablate.build_parser().parse_args(["--preset", "realism", "--out", "o", "--real", "cornell=c"])
    assert ablate.spec_from_args(args).real == {"cornell": ("cornell", "c")}
    # --synthetic-meshes adds one arm: the first arm's data plus the folder's objects at their own size
    args = ablate.build_parser().parse_args(["--preset", "realism", "--out", "o", "--synthetic-meshes", "objs/ycb",
                                             "--arms", "everything", "everything + meshes of ycb"])
    two = ablate.run_configs(ablate.spec_from_args(args), Path("out"))
    cfgs = {a.label: c for a, c in two}
    assert len(two) == 2 * len(spec.seeds) and set(cfgs) == {"everything", "everything + meshes of ycb"}
    plain, meshes = cfgs["everything"], cfgs["everything + meshes of ycb"]
    assert (meshes.synthetic_meshes, meshes.synthetic_mesh_scale) == ("objs/ycb", "file")
    assert dataclasses.replace(meshes, synthetic_meshes=None, synthetic_mesh_scale="fit", workdir=plain.workdir) == plain
    with pytest.raises(SystemExit, match="not arms of this grid"):
        ablate.spec_from_args(ablate.build_parser().parse_args(["--preset", "realism", "--out", "o", "--arms", "nope"]))


def _with_data(spec: ablate.GridSpec) -> ablate.GridSpec:
    import dataclasses

    return dataclasses.replace(spec, base={**spec.base, "data_dir": "D"})


def test_cornell_rgb_presets_are_fair() -> None:
    spec = _with_data(ablate.PRESETS["cornell_rgb_ablation"])
    runs = ablate.run_configs(spec, Path("out"))
    labels = [a.label for a in spec.arms]
    assert labels == ["FCN", "FCN+residual", "U-Net", "GR-ConvNet", "GG-CNN", "HRG-Net", "HRG-Net (no fusion)"]
    assert spec.folds == [0, 1, 2, 3, 4] and len(runs) == len(spec.arms) * len(spec.seeds) * 5
    # (seed, fold)-major: a grid stopped part-way holds complete pairs
    assert [(c.seed, c.fold, c.split) for _, c in runs[:len(spec.arms)]] == [(spec.seeds[0], 0, "cv")] * len(spec.arms)
    assert len({c.workdir for _, c in runs}) == len(runs)
    budgets = {(c.dataset, c.input, c.epochs, c.image_size, c.batch_size, c.lr, c.augment, c.width_scale)
               for _, c in runs}
    assert budgets == {("cornell_crops", "rgb", 10, 112, 16, 2e-3, "affine", 75.0)}  # the paper's 10 epochs
    starts = {a.label: c.head_init for a, c in runs}
    assert starts["GG-CNN"] == "torch" and {v for k, v in starts.items() if k != "GG-CNN"} == {"zero"}
    one = ablate.spec_from_args(ablate.build_parser().parse_args(
        ["--preset", "cornell_rgb_ablation", "--out", "o", "--head-init", "torch"]))
    assert {c.head_init for _, c in ablate.run_configs(_with_data(one), Path("o"))} == {"torch"}
    # GG-CNN alone warms its learning rate up; --lr-warmup gives every arm the same
    warm = {a.label: c.lr_warmup for a, c in runs}
    assert warm["GG-CNN"] == 0.1 and {v for k, v in warm.items() if k != "GG-CNN"} == {0.0}
    same = ablate.spec_from_args(ablate.build_parser().parse_args(
        ["--preset", "cornell_rgb_ablation", "--out", "o", "--lr-warmup", "0"]))
    assert {c.lr_warmup for _, c in ablate.run_configs(_with_data(same), Path("o"))} == {0.0}
    old = ablate.run_configs(_with_data(ablate.PRESETS["cornell_rgb_ablation_6ep"]), Path("out"))
    assert {(c.epochs, c.split, c.head_init) for _, c in old} == {(6, "auto", "torch")} and len(old) == 21
    fixed = ablate.spec_from_args(ablate.build_parser().parse_args(
        ["--preset", "cornell_rgb_ablation", "--out", "o", "--folds", "fixed", "--seeds", "3", "--arms", "FCN"]))
    assert [(c.seed, c.split) for _, c in ablate.run_configs(_with_data(fixed), Path("o"))] == [(3, "auto")]
    with pytest.raises(SystemExit, match="folds 0-4"):
        ablate.spec_from_args(ablate.build_parser().parse_args(["--preset", "cornell_rgb_ablation", "--out", "o",
                                                                "--folds", "5"]))
    curve = _with_data(ablate.PRESETS["cornell_rgb_curve"])
    cruns = ablate.run_configs(curve, Path("out"))
    assert {(c.train_images, bool(c.init_from)) for _, c in cruns} == {(n, p) for n in (25, 100, 250, 0)
                                                                       for p in (False, True)}
    assert {c.init_from for _, c in cruns} == {None, str(Path("out") / "pretrain")}
    assert len(curve.seeds) >= 2
    # every curve run has the ablation's budget, so its "all real, scratch" arm is the HRG-Net arm
    assert {(c.epochs, c.image_size, c.batch_size, c.lr) for _, c in cruns} == {(6, 112, 16, 2e-3)}
    pre = ablate.pretrain_config(curve, Path("out"))
    assert (pre.dataset, pre.input, pre.model, pre.width_scale) == ("synthetic", "rgb", "hrgnet_w18_small", 75.0)
    # train.py's builtin_rgb preset is the same run (a start for the real-RGB recipes: --init-from)
    alone = parse_args(["--preset", "builtin_rgb", "--workdir", "out/pretrain", "--data-dir", "out/data"])
    assert dataclasses.replace(alone, preset=None) == pre


def test_cornell_rgb_ablation_tiny_budget_on_real_crops(tmp_path: Path) -> None:
    from conftest import shared_path

    crops = shared_path("cornell_crops")
    out = tmp_path / "grid"
    rows = ablate.main(["--preset", "cornell_rgb_ablation", "--data-dir", str(crops), "--out", str(out),
                        "--models", "ggcnn", "--seeds", "0", "--folds", "fixed", "--image-size", "32",
                        "--batch-size", "4", "--max-steps", "2", "--quiet"])
    assert len(rows) == 1 and rows[0]["n_images"] == 128 and rows[0]["params"] > 0  # the fixed held-out blocks
    assert rows[0]["multiply_adds"] == models.multiply_adds("ggcnn", 3, 32)
    md = (out / "results.md").read_text()
    assert "ggcnn" in md and "dataset=cornell_crops" in md and "augment=affine" in md
    # one cv fold: trained on the other four, scored on its own 188 crops
    rows = ablate.main(["--preset", "cornell_rgb_ablation", "--data-dir", str(crops), "--out", str(tmp_path / "cv"),
                        "--models", "ggcnn", "--seeds", "0", "--folds", "0", "--image-size", "32",
                        "--batch-size", "4", "--max-steps", "2", "--quiet"])
    assert [(r["fold"], r["n_images"]) for r in rows] == [(0, 188)]
    assert json.loads((tmp_path / "cv" / "runs" / "ggcnn__rgb__seed0__fold0" / "config.json").read_text())["split"] == "cv"
    # a grid made under another convolution library is neither continued nor reused
    grid = json.loads((out / "grid.json").read_text())
    (out / "grid.json").write_text(json.dumps({**grid, "eigen_convolutions": not grid["eigen_convolutions"]}))
    with pytest.raises(SystemExit, match="eigen_convolutions"):
        ablate.main(["--preset", "cornell_rgb_ablation", "--data-dir", str(crops), "--out", str(out),
                     "--models", "ggcnn", "--seeds", "0", "--folds", "fixed", "--image-size", "32",
                     "--batch-size", "4", "--max-steps", "2", "--quiet"])
    assert ablate.finished_runs([str(out)]) == {} and len(ablate.finished_runs([str(tmp_path / "cv")])) == 1


def test_learning_curve_pretrains_once_and_fine_tunes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    from conftest import shared_path

    from hrg_jax.config import TrainConfig

    crops = shared_path("cornell_crops")
    preset = ablate.PRESETS["cornell_rgb_curve"]
    tiny = dict(image_size=32, batch_size=4, max_steps=2, epochs=1, num_workers=0)
    spec = ablate.GridSpec(
        [dataclasses.replace(a, model="ggcnn") for a in preset.arms if a.config["train_images"] in (25, 0)],
        ["rgb"], [0], {**preset.base, **tiny, "data_dir": str(crops)},
        pretrain={**preset.pretrain, **tiny, "model": "ggcnn", "synthetic_num": 8, "synthetic_size": 32})
    # another grid's finished run with the same config: the curve's "scratch, all real" point
    other = ablate.GridSpec([ablate.Arm("GG-CNN", "ggcnn")], ["rgb"], [0], dict(spec.base))
    (done,) = ablate.run_grid(other, tmp_path / "ablation", quiet=True)
    spec.reuse = [str(tmp_path / "ablation")]
    trained: list[TrainConfig] = []
    real_train = ablate.train
    monkeypatch.setattr(ablate, "train", lambda cfg, **kw: (trained.append(cfg), real_train(cfg, **kw))[1])
    rows = ablate.run_grid(spec, tmp_path / "curve", quiet=True)
    assert [(c.dataset, c.init_from) for c in trained][0] == ("synthetic", None)  # the pretraining run first
    assert {c.init_from for c in trained[1:]} == {None, str(tmp_path / "curve" / "pretrain")}
    assert [(c.train_images, c.init_from) for c in trained[1:]] == [
        (25, None), (25, str(tmp_path / "curve" / "pretrain")), (0, str(tmp_path / "curve" / "pretrain"))]
    reused = [r for r in rows if not r["pretrained"] and r["train_images"] == 0]
    assert [(r["workdir"], r["accuracy"]) for r in reused] == [(done["workdir"], done["accuracy"])]
    assert sorted((r["pretrained"], r["train_images"], r["n_train"]) for r in rows) == [
        (False, 0, 869), (False, 25, 25), (True, 0, 869), (True, 25, 25)]  # distinct crops trained on
    scored = json.loads((tmp_path / "curve" / "pretrain" / "on_grid_val" / "results.json").read_text())
    assert scored["dataset"] == "cornell_crops" and scored["n_images"] == 128  # zero real images, same split
    md = (tmp_path / "curve" / "curve.md").read_text()
    assert "| 0 | – |" in md and "| 25 |" in md and "| all |" in md
    assert (tmp_path / "curve" / "curve.png").is_file()
    # a rerun trains nothing, the pretraining run included
    trained.clear()
    ablate.run_grid(spec, tmp_path / "curve", quiet=True)
    assert trained == []


def test_a_collapsed_run_is_reported_not_averaged(tmp_path: Path) -> None:
    """A run whose final model finds no grasp on (nearly) every held-out image is marked collapsed
    in results.md, named in its summary, and left out of its arm's mean."""
    from hrg_jax.ablate_report import collapsed, summarise, write_outputs

    assert collapsed({"no_grasp_rate": 0.95}) and not collapsed({"no_grasp_rate": 0.1})
    base = {"arm": "FCN", "input": "rgb", "params": 1000, "n_images": 128, "workdir": str(tmp_path / "none")}
    rows = [{**base, "seed": 0, "accuracy": 0.6, "collapsed": False},
            {**base, "seed": 1, "accuracy": 0.7, "collapsed": False},
            {**base, "seed": 2, "accuracy": 0.0, "collapsed": True},
            {**base, "arm": "U-Net", "seed": 0, "accuracy": 0.5, "collapsed": False}]
    s = {r["arm"]: r for r in summarise(rows)}
    assert s["FCN"]["n"] == 2 and abs(s["FCN"]["mean"] - 0.65) < 1e-12 and s["FCN"]["collapsed"] == ["2"]
    assert s["U-Net"]["collapsed"] == []
    write_outputs(rows, {"epochs": 6}, {}, tmp_path)
    text = (tmp_path / "results.md").read_text()
    assert "| FCN | rgb | 1,000 | – | torch | 65.0 ± 7.1 % | 60.0 | 70.0 | 2 | 2 | – |" in text
    assert "**Collapsed**" in text and "FCN (rgb) 2" in text
    write_outputs(rows[:2], {"epochs": 6}, {}, tmp_path)
    assert "No run collapsed." in (tmp_path / "results.md").read_text()
    write_outputs(rows[2:3], {"epochs": 6}, {}, tmp_path)
    assert "| FCN | rgb | 1,000 | – | torch | – (every run collapsed) | – | – | 0 | 2 | – |" in (tmp_path / "results.md").read_text()


def test_train_minutes_are_the_epochs_of_metrics_csv(tmp_path: Path) -> None:
    """A run's train time sums its epochs' wall_s (a killed and resumed run's epochs once each);
    a run with no finished epoch has none."""
    assert ablate._train_time(tmp_path) is None
    (tmp_path / "metrics.csv").write_text("epoch,step,wall_s\n1,10,12.5\n2,20,11.0\n3,30,\n")
    assert ablate._train_time(tmp_path) == 23.5


def test_paired_comparison_bootstrap_sign_count_and_verdict(tmp_path: Path) -> None:
    """Paired differences over (seed, fold) units: the mean, an interval that holds the mean and
    shrinks to it for equal differences, the sign count, and the verdict's three cases."""
    from hrg_jax.ablate_report import comparisons, paired, write_outputs

    def rows(diffs: list[float], collapse: int | None = None) -> list[dict]:
        out = []
        for i, d in enumerate(diffs):
            unit = {"input": "rgb", "seed": i // 5, "fold": i % 5, "params": 10, "n_images": 100,
                    "workdir": str(tmp_path / "none")}
            out.append({**unit, "arm": "HRG-Net", "accuracy": 0.5 + d, "collapsed": False})
            out.append({**unit, "arm": "GG-CNN", "accuracy": 0.5, "collapsed": i == collapse})
        return out

    up = paired(rows([0.02, 0.03, 0.01, 0.04, 0.02, 0.03]), "HRG-Net", "GG-CNN", "rgb")
    assert up is not None and up["pairs"] == 6 and (up["wins"], up["ties"], up["losses"]) == (6, 0, 0)
    assert abs(up["mean"] - 0.025) < 1e-12 and 0 < up["low"] <= up["mean"] <= up["high"] and up["verdict"] == "agrees"
    flat = paired(rows([0.02] * 4), "HRG-Net", "GG-CNN", "rgb")
    assert abs(flat["low"] - 0.02) < 1e-12 and abs(flat["high"] - 0.02) < 1e-12
    down = paired(rows([-0.05, -0.04, -0.06]), "HRG-Net", "GG-CNN", "rgb")
    assert down["verdict"] == "disagrees: GG-CNN better" and down["high"] < 0 and down["losses"] == 3
    mixed = paired(rows([0.05, -0.05, 0.0, 0.01]), "HRG-Net", "GG-CNN", "rgb")
    assert mixed["verdict"] == "not separated" and mixed["low"] < 0 < mixed["high"] and mixed["ties"] == 1
    dropped = paired(rows([0.02, 0.03, 0.01], collapse=1), "HRG-Net", "GG-CNN", "rgb")
    assert dropped["pairs"] == 2 and dropped["dropped"] == 1
    assert paired(rows([0.02]), "HRG-Net", "U-Net", "rgb") is None  # an arm the grid lacks
    assert [(c["better"], c["worse"]) for c in comparisons(rows([0.1, 0.2]))] == [("HRG-Net", "GG-CNN")]
    assert paired(rows([0.02, 0.03]), "HRG-Net", "GG-CNN", "rgb") == paired(rows([0.02, 0.03]), "HRG-Net", "GG-CNN", "rgb")
    write_outputs(rows([0.02, 0.03, 0.01, 0.04, 0.02, 0.03]), {"epochs": 10}, {}, tmp_path)
    text = (tmp_path / "results.md").read_text()
    assert "| HRG-Net > GG-CNN | rgb | 6 | +2.5 |" in text and "| 6 / 0 / 0 | agrees |" in text
    assert "cv validation fold" in text and "500 images over the folds" in text  # folds 0-4 once, not per seed
