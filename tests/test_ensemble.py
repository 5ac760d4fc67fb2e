"""Ensembles (hrg_jax.models.ensemble, --ensemble N) and precise BatchNorm statistics
(hrg_jax.precise_bn, --precise-bn N): the maps are the members' mean, member 0 is the plain run
bit for bit, and re-estimated statistics are the batches' moments averaged alike."""
from __future__ import annotations

import json
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_bit_equal
from test_train import _cfg, tiny_synthetic  # noqa: F401  (the session's tiny built-in set)

from hrg_jax import ensemble as ensemble_cli
from hrg_jax import models
from hrg_jax.models.ensemble import combine_variables
from hrg_jax.models.layers import BatchNorm
from hrg_jax.precise_bn import recalibrate
from hrg_jax.train import train

TINY = {"model": "hrgnet_tiny", "overrides": {}}


def _leaves(tree: object) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_ensemble_maps_are_the_members_mean_and_bad_members_are_refused() -> None:
    members = [models.get("hrgnet_tiny", 3), models.get("hrgnet_tiny", 3, layer_fusion=False)]
    x = jax.random.normal(jax.random.key(1), (2, 32, 32, 3))
    vs = [m.init(jax.random.key(k), x, train=False) for k, m in enumerate(members)]
    ens = models.get("ensemble", 3, members=[TINY, {"model": "hrgnet_tiny", "overrides": {"layer_fusion": False}}])
    out = jax.jit(lambda v, x: ens.apply(v, x, train=False))(combine_variables(vs), x)
    each = [m.apply(v, x, train=False) for m, v in zip(members, vs)]
    for k in ("pos", "cos", "sin", "width"):
        np.testing.assert_allclose(out[k], (each[0][k] + each[1][k]) / 2, rtol=0, atol=1e-6)
        assert not np.allclose(each[0][k], each[1][k])  # the members differ: the mean is not either one
    with pytest.raises(ValueError, match="at least 2 members"):
        models.get("ensemble", 3, members=[TINY])
    with pytest.raises(ValueError, match="cannot be a member"):
        models.get("ensemble", 3, members=[TINY, {"model": "ensemble", "overrides": {}}])


class _TwoNorms(nn.Module):
    input_channels: int = 2

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        y = BatchNorm(name="bn0")(x, train)
        return BatchNorm(name="bn1")(nn.Dense(3, name="mix")(y), train)


def test_precise_bn_averages_the_batches_moments_alike() -> None:
    rng = np.random.default_rng(0)
    batches = [{"image": rng.normal(k, 1 + k, size=(n, 4, 4, 2)).astype(np.float32)} for k, n in enumerate((6, 2, 4))]
    module = _TwoNorms()
    v = module.init(jax.random.key(0), batches[0]["image"])
    new = recalibrate(module, v, batches)
    # the first layer sees the images: its statistics are the image-weighted means of each
    # batch's channel mean and unbiased variance
    n = np.array([len(b["image"]) for b in batches], np.float64)
    means = np.array([b["image"].reshape(-1, 2).mean(0) for b in batches])
    vars_ = np.array([b["image"].reshape(-1, 2).var(0, ddof=1) for b in batches])
    np.testing.assert_allclose(new["batch_stats"]["bn0"]["mean"], (n[:, None] * means).sum(0) / n.sum(), rtol=1e-5)
    np.testing.assert_allclose(new["batch_stats"]["bn0"]["var"], (n[:, None] * vars_).sum(0) / n.sum(), rtol=1e-5)
    assert_bit_equal(_leaves(new["params"]), _leaves(v["params"]))  # the weights stay
    # one batch over and over: the running estimate converges to exactly what precise BN gives
    stats = v["batch_stats"]
    step = jax.jit(lambda s, x: module.apply({"params": v["params"], "batch_stats": s}, x, train=True,
                                             mutable=["batch_stats"])[1]["batch_stats"])
    for _ in range(300):
        stats = step(stats, batches[1]["image"])
    one = recalibrate(module, v, [batches[1]] * 3)["batch_stats"]
    for layer in ("bn0", "bn1"):
        for k in ("mean", "var"):
            np.testing.assert_allclose(one[layer][k], stats[layer][k], rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="no batches"):
        recalibrate(module, v, [])


def test_ensemble_run_trains_each_seed_and_exports_their_mean(tiny_synthetic: Path, tmp_path: Path) -> None:  # noqa: F811
    kw = dict(model="hrgnet_tiny", epochs=1)
    res = train(_cfg(tiny_synthetic, tmp_path / "ens", ensemble=2, precise_bn=1, **kw), quiet=True)
    plain = train(_cfg(tiny_synthetic, tmp_path / "plain", seed=1, **kw), quiet=True)
    ens = tmp_path / "ens"
    assert json.loads((ens / "member1" / "config.json").read_text())["seed"] == 1
    # member k is the plain run of seed k, bit for bit (its params; precise BN moves only statistics)
    assert_bit_equal(_leaves(models.load_variables(ens / "member1")[2]["params"]),
                     _leaves(models.load_variables(tmp_path / "plain")[2]["params"]))
    spec = json.loads((ens / "model.json").read_text())
    assert spec["model"] == "ensemble" and spec["members"] == ["member0", "member1"] and spec["precise_bn"] == 1
    assert (ens / "preprocess.json").read_text() == (ens / "member0" / "preprocess.json").read_text()
    x = jnp.asarray(np.random.default_rng(0).normal(size=(1, 32, 32, 1)), jnp.float32)
    both = models.load(ens)(x)
    each = [models.load(ens / f"member{k}")(x) for k in range(2)]
    np.testing.assert_allclose(both["pos"], (each[0]["pos"] + each[1]["pos"]) / 2, atol=1e-6)
    # precise BN: the members' statistics are re-estimated, not the running ones of training
    _, _, with_bn = models.load_variables(ens / "member1")
    _, _, running = models.load_variables(tmp_path / "plain")
    assert not np.allclose(jax.tree_util.tree_leaves(with_bn["batch_stats"])[0],
                           jax.tree_util.tree_leaves(running["batch_stats"])[0])
    assert 0.0 <= res.val["accuracy"] <= 1.0 and res.val["n_images"] == plain.val["n_images"]
    # a finished ensemble run resumes as a re-export, with the same maps
    again = train(_cfg(tiny_synthetic, tmp_path / "ens", ensemble=2, precise_bn=1, **kw), quiet=True)
    assert again.val == res.val
    np.testing.assert_array_equal(models.load(ens)(x)["pos"], both["pos"])
    # the same ensemble from the exported members (hrg_jax.ensemble's CLI), and members that see
    # their input otherwise are refused, naming what differs
    cli = ensemble_cli.main([str(ens / "member0"), str(ens / "member1"), "--out", str(tmp_path / "cli")])
    np.testing.assert_array_equal(models.load(cli)(x)["pos"], both["pos"])
    spec1 = json.loads((ens / "member1" / "model.json").read_text())
    (ens / "member1" / "model.json").write_text(json.dumps({**spec1, "image_size": 64}))
    with pytest.raises(SystemExit, match="member .*member1 has image_size 64"):
        ensemble_cli.main([str(ens / "member0"), str(ens / "member1"), "--out", str(tmp_path / "bad")])
    # members read their maps alike: the jaw (model.json "jaw_ratio", 1/2 where absent) goes with
    # the ensemble; members whose jaws differ are refused
    assert json.loads((cli / "model.json").read_text())["jaw_ratio"] == 0.5
    assert ensemble_cli.ensemble_spec([{"jaw_ratio": 0.5}, {}], ["a", "b"], "none")["members"] == ["a", "b"]
    with pytest.raises(ValueError, match="member b has jaw_ratio 0.7"):
        ensemble_cli.ensemble_spec([{}, {"jaw_ratio": 0.7}], ["a", "b"], "none")
