"""The prediction CLI's kept programs (hrg_jax.predict.programs): the traced predictor's bits,
a second call that loads instead of tracing (no flax imported), and keys that change with what
changes the bits."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrg_jax import models
from hrg_jax.predict import GraspPredictor, exported, programs
from hrg_jax.predict.cli import main as cli_main
from tests.conftest import shared_path

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def depth_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A random GG-CNN for depth at 48 px (its weights seeded)."""
    module = models.get("ggcnn", input_channels=1)
    variables = module.init(jax.random.key(3), jnp.zeros((1, 48, 48, 1)), train=False)
    out = models.save(tmp_path_factory.mktemp("depth"), "ggcnn", 1, variables, input_mode="d")
    spec = json.loads((out / "model.json").read_text())
    spec["preprocess"] = {"input": "d", "image_size": 48, "crop_size": None, "dataset": "synthetic"}
    (out / "model.json").write_text(json.dumps(spec))
    return out


def _depth_frame(path: Path) -> Path:
    """A 60x80 depth image with a box on a table and holes (0 and NaN), as .npy."""
    d = np.full((60, 80), 0.6, np.float32)
    d[20:40, 30:45] = 0.55
    d[5, 5:9], d[50, 70] = 0.0, np.nan
    np.save(path, d)
    return path


def test_kept_program_gives_the_traced_bits(depth_model: Path, tmp_path: Path) -> None:
    """Depth with holes through a random depth model, and a real Cornell frame through the shipped
    cornell-rgb model (its frame window): every output equals GraspPredictor's, bit for bit."""
    depth = np.load(_depth_frame(tmp_path / "d.npy"))
    intr = (70.0, 70.0, 39.5, 29.5)
    cases = [(GraspPredictor.load(depth_model, threshold=-1.0), depth, None, intr)]
    frame = shared_path("cornell_samples", "01", "pcd0100r.png")
    from hrg_jax.predict.cli import read_image

    cases.append((GraspPredictor.load("cornell-rgb"), None, read_image(frame, "rgb"), None))
    for i, (pred, d, rgb, k) in enumerate(cases):
        want = pred.arrays(d, rgb, k, top_k=4)
        shape = (d if d is not None else rgb).shape[:2]
        chosen = pred.for_shape(shape)
        entry = programs.store(chosen, tmp_path / f"p{i}", shape, 4, {"input": chosen.protocol.input})
        got = programs.load(entry).arrays(*exported.check_inputs(d, rgb, k, chosen.protocol.input))
        assert set(got) == set(exported.OUTPUTS)
        assert np.asarray(want["valid"]).any(), "a grasp to compare"
        for name in exported.OUTPUTS:
            np.testing.assert_array_equal(got[name], want[name], err_msg=f"case {i}: {name}")


def test_second_call_loads_the_kept_program(depth_model: Path, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.setenv("HRG_JAX_PROGRAM_CACHE", str(tmp_path / "cache"))
    frame = _depth_frame(tmp_path / "d.npy")
    argv = [str(depth_model), "--depth", str(frame), "--intrinsics", "70,70,39.5,29.5", "--threshold", "-1", "--top-k", "3"]
    first = cli_main(argv + ["--out", str(tmp_path / "a.json")])
    entries = list((tmp_path / "cache").iterdir())
    assert len(entries) == 1 and (entries[0] / "program.bin").is_file()
    second = cli_main(argv + ["--out", str(tmp_path / "b.json")])
    assert len(list((tmp_path / "cache").iterdir())) == 1, "the second call made no new entry"
    monkeypatch.setenv("HRG_JAX_COMPILE_CACHE", "0")  # no cache: the traced predictor
    traced = cli_main(argv + ["--out", str(tmp_path / "c.json")])
    monkeypatch.delenv("HRG_JAX_COMPILE_CACHE")
    assert first == second == traced and first["images"][0]["grasps"]
    # another top k, another entry; an image of another shape is still predicted (traced)
    cli_main(argv[:-1] + ["2", "--out", str(tmp_path / "d.json")])
    assert len(list((tmp_path / "cache").iterdir())) == 2
    # a damaged entry is traced afresh and replaced
    (entries[0] / "meta.json").write_text("{")
    again = cli_main(argv + ["--out", str(tmp_path / "e.json")])
    assert again == first and programs.load(entries[0]) is not None


def test_second_call_imports_no_model_code(depth_model: Path, tmp_path: Path) -> None:
    """A fresh process that finds its program kept never imports flax or the network code."""
    frame = _depth_frame(tmp_path / "d.npy")
    env = {**os.environ, "HRG_JAX_PROGRAM_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(REPO)}
    code = ("import sys, json; from hrg_jax.predict.cli import main; "
            f"r = main([{str(depth_model)!r}, '--depth', {str(frame)!r}, '--threshold', '-1', '--out', {str(tmp_path / 'g.json')!r}]); "
            "print(json.dumps({'flax': 'flax' in sys.modules, 'models': 'hrg_jax.models' in sys.modules}))")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO)
            for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr[-2000:]
    first, second = (json.loads(r.stdout.strip().splitlines()[-1]) for r in runs)
    assert first == {"flax": True, "models": True}  # the first call traces the network
    assert second == {"flax": False, "models": False}, runs[1].stderr[-1000:]


def test_key_follows_model_settings_and_code(depth_model: Path, tmp_path: Path) -> None:
    base = {"shape": [60, 80], "top_k": 5}
    k0 = programs.key(depth_model, "final", base)
    assert programs.key(depth_model, "final", dict(base)) == k0
    assert programs.key(depth_model, "final", {**base, "shape": [61, 80]}) != k0
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in depth_model.rglob("*"):
        if f.is_file():
            (copy / f.relative_to(depth_model)).parent.mkdir(parents=True, exist_ok=True)
            (copy / f.relative_to(depth_model)).write_bytes(f.read_bytes())
    assert programs.key(copy, "final", base) == k0, "the same files, the same key"
    spec = json.loads((copy / "model.json").read_text())
    spec["width_scale"] = 100.0
    (copy / "model.json").write_text(json.dumps(spec))
    assert programs.key(copy, "final", base) != k0
    from hrg_jax import digest

    assert len(digest.source_files()) > 20 and all(f.suffix == ".py" for f in digest.source_files())
