"""The model zoo: models by name wherever a model path goes, their storage, cards and figures;
and every shipped model re-scored against the figures its card records."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import REPO_ROOT, SHARED_DATA

from hrg_jax import models
from hrg_jax import shipped
from hrg_jax.machine import isa
from hrg_jax.runtime import bits_differ


def _rel(path: Path) -> str:
    return os.path.relpath(path, Path.cwd())


@pytest.fixture()
def temp_zoo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(shipped, "ZOO_DIR", tmp_path / "zoo")
    (tmp_path / "zoo").mkdir()
    return tmp_path / "zoo"


def test_a_model_by_name_everywhere_a_path_goes(converted_ggcnn: Path, jacquard_dir: Path, temp_zoo: Path,
                                                 tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`add` stores float16 parameters and a card; the name then loads (models, the loading core,
    the predictor, evaluate.py) to exactly the rounded weights, and `score` records the figure
    evaluate.py gives by name; a wrong name lists the names."""
    from hrg_jax.evaluate import main as evaluate_main
    from hrg_jax.loading import load_model
    from hrg_jax.predict import GraspPredictor
    import hrg_jax.zoo.__main__ as zoo_cli
    from hrg_jax.zoo.__main__ import add, listing, score

    # the card's commit is the tree's before `add` writes into the zoo: a clean tree stays clean
    monkeypatch.setattr(zoo_cli, "_commit", lambda: "abc" + ("-dirty" if any(temp_zoo.iterdir()) else ""))
    info = add("ggcnn-test", str(converted_ggcnn), command="python -m hrg_jax.convert W --model ggcnn --input d",
               description="the released GG-CNN")
    assert info["made_by"]["commit"] == "abc"
    assert shipped.names() == ["ggcnn-test"] and info["weights"]["sha256"] == shipped.sha256(temp_zoo / "ggcnn-test" / shipped.WEIGHTS)
    assert info["weights"]["storage"] == {"params": "float16", "batch_stats": "float32"}
    _, _, original = models.load_variables(converted_ggcnn)
    spec, _, stored, cfg = load_model("ggcnn-test")
    assert cfg is None and spec["preprocess"] == models.read_spec(converted_ggcnn)["preprocess"]
    for a, b in zip(jax.tree_util.tree_leaves(original["params"]), jax.tree_util.tree_leaves(stored["params"])):
        assert b.dtype == np.float32 and np.array_equal(np.asarray(a).astype(np.float16).astype(np.float32), b)
    assert GraspPredictor.load("ggcnn-test", precision="float32").spec["model"] == "ggcnn"

    flags = ["--dataset", "jacquard", "--data-dir", _rel(jacquard_dir), "--split", "all", "--batch-size", "4"]
    figure = score("ggcnn-test", "jacquard_samples", flags)
    by_name = evaluate_main(["ggcnn-test", *flags, "--out", str(tmp_path / "eval")])
    assert figure["accuracy"] == by_name["accuracy"] and figure["n_images"] == by_name["n_images"] == 8
    assert shipped.card("ggcnn-test")["figures"]["jacquard_samples"]["command"].startswith("python evaluate.py ggcnn-test")
    assert "jacquard_samples" in listing() and "python -m hrg_jax.convert" in listing()
    with pytest.raises(SystemExit, match="relative"):
        score("ggcnn-test", "abs", ["--data-dir", str(jacquard_dir.resolve())])
    with pytest.raises(SystemExit, match="deliberately"):
        add("ggcnn-test", str(converted_ggcnn), command="x", description="")
    with pytest.raises(FileNotFoundError, match=r"no model of that name in hrg_jax.zoo \(models: ggcnn-test\)"):
        load_model("ggcnn-tset")
    (temp_zoo / "ggcnn-test" / shipped.WEIGHTS).write_bytes(b"changed")
    with pytest.raises(ValueError, match="sha256"):
        shipped.check("ggcnn-test")


def test_weights_npz_refuses_what_does_not_fit(tmp_path: Path) -> None:
    module = models.get("ggcnn", input_channels=1)
    target = models.abstract_variables(module, 1)
    variables = jax.tree_util.tree_map(lambda s: np.ones(s.shape, np.float32), target)
    models.write_weights(tmp_path / "w.npz", variables)
    other = models.abstract_variables(models.get("ggcnn", input_channels=4), 4)
    with pytest.raises(ValueError, match="shape"):
        models.read_weights(tmp_path / "w.npz", other)
    variables["params"]["conv1"]["kernel"] = variables["params"]["conv1"]["kernel"] * 1e6
    with pytest.raises(ValueError, match="float16"):
        models.write_weights(tmp_path / "big.npz", variables)


def _same_family(made: dict) -> bool:
    """The card's CPU family is this one: the same instruction sets and convolution library."""
    return made["isa"] == isa() and not bits_differ(made)


# Elsewhere a figure may move by the last bits of other convolution kernels: at most this share
# of its images (docs/ZOO.md).
TOLERANCE = 0.02


@pytest.mark.parametrize("name", shipped.names())
def test_shipped_model_scores_its_recorded_figures(name: str, tmp_path: Path) -> None:
    """Load the shipped model by name, check its sha256 and re-score every figure on its card on
    ../shared/data: exactly on the CPU family that measured it, within TOLERANCE elsewhere."""
    from hrg_jax.evaluate import main as evaluate_main

    info = shipped.check(name)
    assert info["figures"], f"{name}: the card records no figure"
    size = sum(p.stat().st_size for p in (shipped.ZOO_DIR / name).iterdir())
    assert size < 10e6
    for key, fig in info["figures"].items():
        flags = [str(SHARED_DATA / f.split("shared/data/", 1)[1]) if "shared/data/" in f else f for f in fig["flags"]]
        for f in flags:
            if str(SHARED_DATA) in f and not Path(f).exists():
                pytest.skip(f"shared data not found: {f}")
        res = evaluate_main([name, *flags, "--out", str(tmp_path / key)])
        assert res["n_images"] == fig["n_images"], key
        correct = round(res["accuracy"] * res["n_images"])
        if _same_family(fig):
            assert correct == fig["correct"], (key, correct, fig["correct"])
        else:
            assert abs(correct - fig["correct"]) <= TOLERANCE * fig["n_images"], (key, correct, fig["correct"])


def test_zoo_cli_lists_the_shipped_models() -> None:
    out = subprocess.run([sys.executable, "-m", "hrg_jax.zoo"], capture_output=True, text=True, check=True,
                         cwd=REPO_ROOT).stdout
    for name in shipped.names():
        assert f"{name}: " in out and shipped.card(name)["made_by"]["command"] in out
    assert shipped.names(), "hrg_jax/zoo ships no model"
    card = json.loads((shipped.ZOO_DIR / shipped.names()[0] / shipped.CARD).read_text())
    assert not any(str(v).startswith("/") for v in json.dumps(card).split('"')), "an absolute path on a card"
