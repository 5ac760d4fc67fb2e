"""The ablation grid runs end to end, writes all outputs, and resumes skipping finished arms."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from hrg_jax import ablate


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
    data = {a.label: (c.synthetic_tilt_max, c.synthetic_depth, c.synthetic_kinds) for a, c in runs}
    assert data["everything"] == (60.0, "noisy", "all")
    assert data["no camera tilt"] == (0.0, "noisy", "all") and data["primitives only"] == (60.0, "noisy", "primitives")
    assert data["none of the three"] == (0.0, "perfect", "primitives")
    budgets = {(c.epochs, c.image_size, c.batch_size, c.lr, c.synthetic_num, c.data_dir) for _, c in runs}
    assert len(budgets) == 1  # one cache root: each data arm gets its own set, keyed by its settings
    args = ablate.build_parser().parse_args(["--preset", "realism", "--out", "o", "--real", "cornell=c"])
    assert ablate.spec_from_args(args).real == {"cornell": ("cornell", "c")}
