"""Training core: end-to-end step, bit-exact reproducibility and resume, checkpoints, NaN stop."""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_bit_equal, exported_params

from hrg_jax.config import TrainConfig, parse_args
from hrg_jax.train import NonFiniteLossError, train

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def tiny_synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 24-image built-in dataset at 48 px, generated once per test session."""
    from hrg_jax.data import synthetic

    out = tmp_path_factory.mktemp("synthetic") / "set"
    return synthetic.generate(out, 24, seed=0, rc=synthetic.RenderConfig(size=48), progress=False, workers=1)


def _cfg(data: Path, workdir: Path, **kw: object) -> TrainConfig:
    base = dict(model="ggcnn", dataset="synthetic", data_dir=str(data), image_size=32, batch_size=4, epochs=2,
                lr=1e-3, weight_decay=1e-4, workdir=str(workdir), num_workers=0, max_grasps=16, top_n=2)
    base.update(kw)
    return TrainConfig(**base).validate()


def test_parse_args_presets_and_flags() -> None:
    cfg = parse_args(["--preset", "quick", "--epochs", "3", "--no-layer-fusion"])
    assert cfg.model == "hrgnet_tiny" and cfg.epochs == 3 and cfg.layer_fusion is False
    assert cfg.model_kwargs()["layer_fusion"] is False
    paper = parse_args([])
    assert (paper.lr, paper.weight_decay, paper.batch_size, paper.epochs, paper.image_size) == (1e-4, 5e-2, 32, 50, 224)
    with pytest.raises(ValueError, match="--loss"):
        parse_args(["--loss", "l3"])
    with pytest.raises(ValueError, match="needs --data-dir"):
        parse_args(["--dataset", "jacquard"])
    # Levelled depth: the built-in recipes' default, off for the paper's, either way by flag.
    assert cfg.level_depth and parse_args(["--preset", "sim2real"]).level_depth and not paper.level_depth
    assert not parse_args(["--preset", "quick", "--no-level-depth"]).level_depth
    with pytest.raises(ValueError, match="--level-depth"):
        parse_args(["--level-depth", "--input", "rgb"])


def test_one_step_end_to_end_hrgnet(tiny_synthetic: Path, tmp_path: Path) -> None:
    cfg = _cfg(tiny_synthetic, tmp_path / "run", model="hrgnet_tiny", max_steps=1)
    res = train(cfg, quiet=True)
    assert res.step == 1 and len(res.loss_history) == 1 and np.isfinite(res.loss_history[0])
    assert json.loads((tmp_path / "run" / "config.json").read_text())["model"] == "hrgnet_tiny"
    assert (tmp_path / "run" / "model.json").is_file()
    assert (tmp_path / "run" / "checkpoints" / "1").is_dir()


def test_full_run_is_bit_reproducible_and_writes_logs(tiny_synthetic: Path, tmp_path: Path) -> None:
    a = train(_cfg(tiny_synthetic, tmp_path / "a"), quiet=True)
    b = train(_cfg(tiny_synthetic, tmp_path / "b"), quiet=True)
    assert a.step == b.step == 2 * 5  # 21 training images / batch 4, drop_last
    assert a.loss_history == b.loss_history  # bit-identical floats
    assert_bit_equal(exported_params(tmp_path / "a"), exported_params(tmp_path / "b"))
    rows = (tmp_path / "a" / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 3 and rows[0].startswith("epoch,step,train_loss")
    assert 0.0 <= a.val["accuracy"] <= 1.0 and a.val["n_images"] == 3
    assert list((tmp_path / "a" / "tensorboard").glob("events.out.tfevents.*"))
    c = train(_cfg(tiny_synthetic, tmp_path / "c", seed=1), quiet=True)
    assert c.loss_history != a.loss_history  # the seed matters


def test_resume_from_interrupted_run_is_bit_exact(tiny_synthetic: Path, tmp_path: Path) -> None:
    full = train(_cfg(tiny_synthetic, tmp_path / "full"), quiet=True)
    part = train(_cfg(tiny_synthetic, tmp_path / "part", max_steps=7, checkpoint_every=3), quiet=True)
    assert part.step == 7
    resumed = train(_cfg(tiny_synthetic, tmp_path / "part"), quiet=True)
    assert resumed.step == full.step
    assert resumed.loss_history == full.loss_history
    assert_bit_equal(exported_params(tmp_path / "full"), exported_params(tmp_path / "part"))


def test_corrupt_latest_checkpoint_falls_back_with_warning(tiny_synthetic: Path, tmp_path: Path) -> None:
    full = train(_cfg(tiny_synthetic, tmp_path / "full", epochs=1), quiet=True)
    run = tmp_path / "run"
    train(_cfg(tiny_synthetic, run, epochs=1, max_steps=4, checkpoint_every=2), quiet=True)
    latest = run / "checkpoints" / "4"
    assert latest.is_dir()
    for f in (latest / "state").rglob("*"):
        if f.is_file() and f.stat().st_size > 0:
            f.write_bytes(b"\0garbage")  # a half-written / corrupt checkpoint
    with pytest.warns(RuntimeWarning, match="step 4 .* corrupt or incomplete"):
        resumed = train(_cfg(tiny_synthetic, run, epochs=1), quiet=True)
    assert resumed.loss_history == full.loss_history
    assert_bit_equal(exported_params(tmp_path / "full"), exported_params(run))


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(tiny_synthetic: Path, tmp_path: Path) -> None:
    from hrg_jax.pipeline import make_loaders

    cfg = _cfg(tiny_synthetic, tmp_path / "nan", checkpoint_every=1)
    train_loader, val_loader = make_loaders(cfg, tmp_path / "nan")

    class Poisoned:
        """The real loader, with NaN in the third batch's input."""

        def __init__(self, inner: object) -> None:
            self.inner, self.count = inner, 0

        def __len__(self) -> int:
            return len(self.inner)

        def state(self) -> dict:
            return self.inner.state()

        def restore(self, s: dict) -> None:
            self.inner.restore(s)

        def __iter__(self):  # noqa: ANN204
            for batch in self.inner:
                self.count += 1
                if self.count == 3:
                    batch = dict(batch, image=np.full_like(batch["image"], np.nan))
                yield batch

    with pytest.raises(NonFiniteLossError, match=r"non-finite loss .* step 3.*step 2"):
        train(cfg, loaders=(Poisoned(train_loader), val_loader), quiet=True)
    steps = sorted(int(p.name) for p in (tmp_path / "nan" / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == [1, 2]


def test_resume_refuses_a_different_config(tiny_synthetic: Path, tmp_path: Path) -> None:
    train(_cfg(tiny_synthetic, tmp_path / "r", max_steps=1), quiet=True)
    with pytest.raises(ValueError, match="lr"):
        train(_cfg(tiny_synthetic, tmp_path / "r", lr=0.5), quiet=True)
    # a workdir written before a config field existed resumes when the run keeps its default
    saved = tmp_path / "r" / "config.json"
    old = json.loads(saved.read_text())
    del old["train_images"], old["synthetic_label_margin"]
    saved.write_text(json.dumps(old))
    assert train(_cfg(tiny_synthetic, tmp_path / "r", max_steps=2), quiet=True).step == 2
    with pytest.raises(ValueError, match="train_images"):
        train(_cfg(tiny_synthetic, tmp_path / "r", max_steps=3, train_images=5), quiet=True)


def _cli(data: Path, workdir: Path, *extra: str) -> list[str]:
    return [sys.executable, str(REPO / "train.py"), "--model", "ggcnn", "--data-dir", str(data), "--image-size", "32",
            "--batch-size", "4", "--epochs", "3", "--lr", "1e-3", "--weight-decay", "1e-4", "--workdir", str(workdir),
            "--num-workers", "0", "--max-grasps", "16", "--top-n", "2", *extra]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO / ".cache" / "jax"))
    return env


def _wait_for_checkpoint(workdir: Path, proc: subprocess.Popen, minimum: int, timeout: float = 300) -> None:
    end = time.time() + timeout
    while time.time() < end:
        ckpts = workdir / "checkpoints"
        if ckpts.is_dir() and any(p.name.isdigit() and int(p.name) >= minimum for p in ckpts.iterdir()):
            return
        if proc.poll() is not None:
            raise AssertionError(f"train.py exited early: {proc.stdout.read() if proc.stdout else ''}")
        time.sleep(0.05)
    raise AssertionError("no checkpoint appeared")


def test_sigkill_anywhere_then_restart_is_bit_exact(tiny_synthetic: Path, tmp_path: Path) -> None:
    ref = tmp_path / "ref"
    subprocess.run(_cli(tiny_synthetic, ref), check=True, env=_env(), capture_output=True)
    run = tmp_path / "killed"
    for kill_after in (2, 9):  # kill twice, at different points, mid-run
        proc = subprocess.Popen(_cli(tiny_synthetic, run, "--checkpoint-every", "1"), env=_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        _wait_for_checkpoint(run, proc, kill_after)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    done = subprocess.run(_cli(tiny_synthetic, run, "--checkpoint-every", "1"), env=_env(), capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "resuming" in done.stdout
    assert_bit_equal(exported_params(ref), exported_params(run))


def test_sigint_saves_before_exit(tiny_synthetic: Path, tmp_path: Path) -> None:
    run = tmp_path / "int"
    proc = subprocess.Popen(_cli(tiny_synthetic, run, "--epochs", "200"), env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    _wait_for_checkpoint(run, proc, 5)  # the end of epoch 1 (5 steps)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out[-2000:]
    assert "saving a checkpoint" in out and "rerun the same command to resume" in out
    stopped = int(out.split("stopped at step ")[1].split(";")[0])
    steps = [int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit()]
    assert stopped >= 5 and max(steps) == stopped  # saved at the step where it stopped


def test_two_devices_match_one_device(tiny_synthetic: Path, tmp_path: Path) -> None:
    code = f"""
import dataclasses, json, sys
import numpy as np, jax
sys.path.insert(0, {str(REPO)!r})
from hrg_jax.config import TrainConfig
from hrg_jax.train import train
from hrg_jax import models
assert jax.device_count() == 2, jax.devices()
out = {{}}
for n in (1, 2):
    cfg = TrainConfig(model="ggcnn", dataset="synthetic", data_dir={str(tiny_synthetic)!r}, image_size=32,
                      batch_size=4, epochs=1, lr=1e-3, weight_decay=1e-4, workdir={str(tmp_path)!r} + f"/d{{n}}",
                      num_workers=0, max_grasps=16, top_n=2, num_devices=n)
    res = train(cfg, quiet=True)
    _, _, v = models.load_variables(cfg.workdir)
    out[n] = (res.loss_history, [np.asarray(x) for x in jax.tree_util.tree_leaves(v)])
l1, p1 = out[1]; l2, p2 = out[2]
np.testing.assert_allclose(l1, l2, rtol=1e-4, atol=1e-6)
for a, b in zip(p1, p2):
    np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-5)
print("OK", len(l1))
"""
    env = _env()
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "OK 5" in res.stdout


def test_train_subset_is_seeded_nested_and_keeps_the_steps() -> None:
    from hrg_jax.pipeline import train_subset

    idx = np.arange(100, 160)
    a, b = train_subset(idx, 5, seed=3), train_subset(idx, 20, seed=3)
    assert len(a) == len(b) == len(idx)  # tiled: an epoch of the subset has the steps of the whole set
    assert len(set(a)) == 5 and len(set(b)) == 20 and set(a) <= set(b) <= set(idx)
    assert np.array_equal(a, train_subset(idx, 5, seed=3)) and set(train_subset(idx, 5, seed=4)) != set(a)
    assert np.array_equal(train_subset(idx, 0, seed=3), idx) and np.array_equal(train_subset(idx, 99, seed=3), idx)


def test_init_from_starts_at_the_exported_weights(tiny_synthetic: Path, tmp_path: Path) -> None:
    src = tmp_path / "pre"
    train(_cfg(tiny_synthetic, src, max_steps=2), quiet=True)
    # lr 0: AdamW moves nothing, so the fine-tuned run's params are the source's bit for bit
    tuned = tmp_path / "tuned"
    train(_cfg(tiny_synthetic, tuned, init_from=str(src), lr=0.0, max_steps=1, train_images=6), quiet=True)
    from hrg_jax import models

    _, _, a = models.load_variables(src)
    _, _, b = models.load_variables(tuned)
    import jax

    assert_bit_equal([np.asarray(x) for x in jax.tree_util.tree_leaves(a["params"])],
                     [np.asarray(x) for x in jax.tree_util.tree_leaves(b["params"])])
    spec = json.loads((tuned / "model.json").read_text())
    assert spec["init_from"] == str(src) and spec["train_samples"] == 6
    scratch = tmp_path / "scratch"
    train(_cfg(tiny_synthetic, scratch, lr=0.0, max_steps=1), quiet=True)
    _, _, c = models.load_variables(scratch)
    assert not np.array_equal(np.asarray(jax.tree_util.tree_leaves(a["params"])[0]),
                              np.asarray(jax.tree_util.tree_leaves(c["params"])[0]))
    with pytest.raises(ValueError, match="holds a ggcnn model"):
        train(_cfg(tiny_synthetic, tmp_path / "bad", model="hrgnet_tiny", init_from=str(src), max_steps=1), quiet=True)
    with pytest.raises(ValueError, match="do not match"):
        train(_cfg(tiny_synthetic, tmp_path / "bad2", input="rgb", init_from=str(src), max_steps=1), quiet=True)


def test_refine_stages_start_from_a_base_start_as_its_upsampling_and_run_the_heads_at_full_size(
        tiny_synthetic: Path, tmp_path: Path) -> None:
    """HRG-Net's refine stages (model override refine_stages): --init-from a base network loads
    every array it has and leaves the refine stages fresh, their corrections zero at start (the
    3x3 convs then change nothing); once a correction is not zero, the 3x3 conv and the input
    pixels themselves reach the maps at input size."""
    import jax
    import jax.numpy as jnp

    from hrg_jax import models
    from hrg_jax.models.hrgnet import HRNetConfig

    src, ref = tmp_path / "base", tmp_path / "refined"
    train(_cfg(tiny_synthetic, src, model="hrgnet_tiny", max_steps=1), quiet=True)
    train(_cfg(tiny_synthetic, ref, model="hrgnet_tiny", init_from=str(src), lr=0.0, max_steps=1,
               model_overrides={"refine_stages": 2}), quiet=True)
    _, _, a = models.load_variables(src)
    spec, module, b = models.load_variables(ref)
    assert spec["overrides"]["refine_stages"] == 2
    assert set(b["params"]) - set(a["params"]) == {"refine.0", "refine.1"}
    for name in a["params"]:
        assert_bit_equal(jax.tree_util.tree_leaves(a["params"][name]), jax.tree_util.tree_leaves(b["params"][name]))
    for k in ("refine.0", "refine.1"):
        assert not np.any(np.asarray(b["params"][k]["out"]["kernel"]))
    x = jnp.asarray(np.random.default_rng(0).uniform(0, 1, (1, 32, 32, spec["input_channels"])).astype(np.float32))
    apply = jax.jit(module.apply)  # one program for every variant below: one compile, not op by op
    out = apply(b, x)
    assert {k: v.shape for k, v in out.items()} == {k: (1, 32, 32) for k in ("pos", "cos", "sin", "width")}

    def replace(tree: dict, stage: str, layer: str, value: np.ndarray) -> dict:
        params = {**tree["params"], stage: {**tree["params"][stage], layer: {**tree["params"][stage][layer], "kernel": value}}}
        return {**tree, "params": params}

    k3 = b["params"]["refine.1"]["conv"]["kernel"]
    assert_bit_equal([np.asarray(out["pos"])], [np.asarray(apply(replace(b, "refine.1", "conv", k3 + 1.0), x)["pos"])])
    k1 = np.asarray(b["params"]["refine.1"]["out"]["kernel"])
    live = replace(b, "refine.1", "out", np.random.default_rng(1).normal(size=k1.shape).astype(np.float32))
    assert not np.array_equal(np.asarray(apply(live, x)["pos"]),
                              np.asarray(apply(replace(live, "refine.1", "conv", k3 + 1.0), x)["pos"]))
    # the input pixel reaches the maps through the last stage's skip: its flip moves the live
    # network's map at that pixel otherwise than the base's
    flip = x.at[0, 11, 17].set(1.0 - x[0, 11, 17])
    moved = [float(np.asarray(apply(v, flip)["pos"] - apply(v, x)["pos"])[0, 11, 17]) for v in (live, b)]
    assert abs(moved[0] - moved[1]) > 1e-4
    with pytest.raises(ValueError, match="do not match"):  # the start has arrays the run lacks
        train(_cfg(tiny_synthetic, tmp_path / "back", model="hrgnet_tiny", init_from=str(ref), max_steps=1), quiet=True)
    with pytest.raises(ValueError, match="refine_stages must be"):
        HRNetConfig(refine_stages=3)


def test_width_loss_grasp_regresses_the_opening_only_where_q_is_positive() -> None:
    """--width-loss grasp: the width map's mean error over the pixels with a positive Q target,
    whatever the width map says elsewhere; the default is the paper's mean over every pixel."""
    import jax.numpy as jnp

    from hrg_jax.losses import maps_loss

    rng = np.random.default_rng(0)
    pos = np.zeros((2, 8, 8), np.float32)
    pos[0, 2:4, 3:6] = 1.0  # 6 grasp pixels in image 0, none in image 1
    target = {"pos": pos, "cos": rng.normal(size=pos.shape).astype(np.float32),
              "sin": rng.normal(size=pos.shape).astype(np.float32), "width": pos * 0.4}
    out = {k: v + rng.normal(size=pos.shape).astype(np.float32) * 0.1 for k, v in target.items()}
    out["width"] = np.where(pos > 0, 0.3, 5.0).astype(np.float32)  # off by 0.1 on grasps, far off elsewhere
    every = maps_loss(out, target, "mse")
    grasp = maps_loss(out, target, "mse", "grasp")
    np.testing.assert_allclose(float(grasp["width"]), 0.01, rtol=1e-5)
    np.testing.assert_allclose(float(every["width"]), float(np.mean((out["width"] - target["width"]) ** 2)), rtol=1e-6)
    for k in ("pos", "cos", "sin"):
        assert float(grasp[k]) == float(every[k])
    # An image with no grasp pixel gives 0, not NaN; the gradient reaches only the masked pixels.
    empty = {k: v[1:] for k, v in target.items()}
    assert float(maps_loss({k: v[1:] for k, v in out.items()}, empty, "mse", "grasp")["width"]) == 0.0
    import jax

    g = jax.grad(lambda w: maps_loss({**out, "width": w}, target, "mse", "grasp")["width"])(jnp.asarray(out["width"]))
    assert np.all(np.asarray(g)[pos == 0] == 0) and np.all(np.asarray(g)[pos > 0] != 0)
    with pytest.raises(ValueError, match="width-loss"):
        TrainConfig(width_loss="q").validate()


def test_width_loss_grasp_log_regresses_the_openings_log_on_a_log_width_map(tiny_synthetic: Path, tmp_path: Path) -> None:
    """--width-loss grasp_log: ((ln map - ln target) / 4)^2 over the grasp pixels, finite where the
    targets are 0; the run's HRG-Net gives exp(4 x its width head) (model.json's width_map 'log'),
    so its weights read by the linear model give the log of its map, and models without it are refused."""
    import jax
    import jax.numpy as jnp

    from hrg_jax import models
    from hrg_jax.losses import maps_loss
    from hrg_jax.models.layers import width_from_log

    pos = np.zeros((1, 6, 6), np.float32)
    pos[0, 1:3, 2:4] = 1.0
    target = {"pos": pos, "cos": pos, "sin": pos, "width": pos * np.float32(0.1)}
    out = {**target, "width": np.where(pos > 0, 0.2, 0.0).astype(np.float32)}  # twice too wide, 0 elsewhere
    np.testing.assert_allclose(float(maps_loss(out, target, "mse", "grasp_log")["width"]), (np.log(2) / 4) ** 2, rtol=1e-5)
    assert float(maps_loss(target, target, "mse", "grasp_log")["width"]) == 0.0
    # Half or twice the opening cost the same (the pixel loss would charge twice as much for twice).
    half = {**out, "width": out["width"] / 4}
    np.testing.assert_allclose(float(maps_loss(half, target, "mse", "grasp_log")["width"]),
                               float(maps_loss(out, target, "mse", "grasp_log")["width"]), rtol=1e-5)
    g = jax.grad(lambda w: maps_loss({**out, "width": w}, target, "mse", "grasp_log")["width"])(jnp.asarray(out["width"] + 0.5))
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.asarray(g)[pos == 0] == 0)

    src, logw = tmp_path / "linear", tmp_path / "log"
    train(_cfg(tiny_synthetic, src, model="hrgnet_tiny", max_steps=1), quiet=True)
    res = train(_cfg(tiny_synthetic, logw, model="hrgnet_tiny", width_loss="grasp_log", init_from=str(src),
                     lr=0.0, max_steps=1), quiet=True)
    assert np.isfinite(res.loss_history[0])
    spec, module, variables = models.load_variables(logw)
    assert spec["overrides"]["width_map"] == "log"
    _, linear, _ = models.load_variables(src)  # the same network with the linear map
    x = jnp.asarray(np.random.default_rng(0).uniform(0, 1, (1, 32, 32, spec["input_channels"])).astype(np.float32))
    a, b = module.apply(variables, x), linear.apply(variables, x)
    np.testing.assert_allclose(np.asarray(a["width"]), np.asarray(width_from_log(b["width"])), rtol=1e-5)
    assert_bit_equal([np.asarray(a["pos"])], [np.asarray(b["pos"])])
    with pytest.raises(ValueError, match="grasp_log needs a model"):
        _cfg(tiny_synthetic, tmp_path / "bad", width_loss="grasp_log")  # ggcnn
    with pytest.raises(ValueError, match="width_map 'log'"):
        _cfg(tiny_synthetic, tmp_path / "bad", model="hrgnet_tiny", width_loss="grasp_log",
             model_overrides={"width_map": "linear"})


def test_lr_warmup_rises_linearly_then_follows_the_schedule() -> None:
    """--lr-warmup W: the lr rises from 0 over the first W of the run's steps, then the schedule
    (cosine: the same decay to 0 at the end; constant: the lr). Without it, the schedules as before."""
    import optax

    from hrg_jax.train import learning_rate

    cfg = TrainConfig(lr=2e-3, lr_schedule="cosine", epochs=10, lr_warmup=0.1)
    lr = learning_rate(cfg, steps_per_epoch=10)  # 100 steps, 10 of them warming up
    assert float(lr(0)) == 0.0 and abs(float(lr(5)) - 1e-3) < 1e-9 and abs(float(lr(10)) - 2e-3) < 1e-9
    assert float(lr(100)) < 1e-9 and float(lr(30)) > float(lr(60)) > 0
    const = learning_rate(dataclasses.replace(cfg, lr_schedule="constant"), 10)
    assert float(const(5)) == float(lr(5)) and abs(float(const(50)) - 2e-3) < 1e-9
    plain = learning_rate(dataclasses.replace(cfg, lr_warmup=0.0), 10)
    assert float(plain(7)) == float(optax.cosine_decay_schedule(2e-3, 100)(7))
    assert learning_rate(dataclasses.replace(cfg, lr_schedule="constant", lr_warmup=0.0), 10) == 2e-3
    with pytest.raises(ValueError, match="lr-warmup"):
        dataclasses.replace(cfg, lr_warmup=1.0).validate()
