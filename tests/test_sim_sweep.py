"""Sweep CLI and native-path tests (issue 6 §5-6): Wilson interval, outputs, open/closed native."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hrg_jax.models as models
from sim import camera as cam
from sim import controller as C
from sim import env as E
from sim import native
from sim import stats, sweep


def test_wilson_interval() -> None:
    """Known values: 8/10 -> (0.490, 0.943); 0/n and n/n stay inside [0, 1]."""
    lo, hi = stats.wilson_interval(8, 10)
    assert abs(lo - 0.4902) < 1e-3 and abs(hi - 0.9433) < 1e-3
    assert stats.wilson_interval(0, 5)[0] == 0.0 and stats.wilson_interval(5, 5)[1] == 1.0


def test_native_oracle_sweep_writes_outputs(tmp_path: Path) -> None:
    """`python -m sim.sweep --physics native --mode oracle` writes summary.json and outcomes.csv."""
    s = sweep.run(sweep.parse_args(["--num-envs", "2", "--mode", "oracle", "--physics", "native",
                                    "--out", str(tmp_path)]))
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("num_envs", "success_rate", "ci95", "grasps_per_s", "compile_s"):
        assert key in summary
    assert summary["num_envs"] == 2 and s["success_rate"] == 1.0
    rows = list(csv.DictReader(open(tmp_path / "outcomes.csv")))
    assert len(rows) == 2 and rows[0]["success"] == "1"


def test_half_height_sizes_the_built_in_kinds(tmp_path: Path) -> None:
    """--half-height and --half-size LO,HI reach the scenes (a 16-24 cm box stands in every env;
    by default 4-7 cm; 6-16 cm wide ones); a malformed range and one given with mesh objects are refused."""
    args = sweep.parse_args(["--half-height", "0.08,0.12", "--num-envs", "2"])
    assert args.half_height == (0.08, 0.12)
    cfg, = sweep.sweep_configs(args)
    heights = [objs[0].height for objs in E.env_scenes(0, 4, cfg)]
    assert all(0.16 <= h <= 0.24 for h in heights), heights
    wide, = sweep.sweep_configs(sweep.parse_args(["--half-size", "0.03,0.08"]))
    assert all(0.03 <= x <= 0.08 for o in E.env_scenes(0, 4, wide) for x in o[0].size[:2])
    assert all(o[0].height <= 0.07 for o in E.env_scenes(0, 4, sweep.sweep_configs(sweep.parse_args([]))[0]))
    for bad in (["--half-height", "0.1"], ["--half-height", "a,b"]):
        with pytest.raises(SystemExit):
            sweep.parse_args(bad)
    with pytest.raises(ValueError, match="LO <= HI"):
        sweep.SweepConfig(half_height=(0.1, 0.05))
    with pytest.raises(SystemExit, match="--half-height"):
        sweep.sweep_configs(sweep.parse_args(["--half-height", "0.08,0.12", "--objects-dir", "x"]))


def test_native_network_closed_and_open_loop_run() -> None:
    """Closed and open loops run on native physics with native mj_multiRay depth and a net."""
    cfg = E.SimConfig(views=2, steps_per_view=2, descend_steps=2, close_steps=2, lift_steps=2,
                      hold_steps=2)
    mj = E.build_model(cfg)
    bodies = E.object_index(mj, cfg).bodies
    intr = cam.intrinsics(32)
    module = models.get("hrgnet_tiny", input_channels=1)
    net = module.init(jax.random.key(0), jnp.zeros((1, 32, 32, 1)), train=False)
    perception = cam.network_perception(module, intr, mj.camera(cam.CAMERA).id, int(bodies[0]))
    params = E.params_from_scenes(0, 2, cfg)
    q0 = C.start_pose(cfg.start_height)
    for open_loop in (False, True):
        out = native.run_native(cfg, mj, params, q0, perception, net, intr=intr, open_loop=open_loop)
        assert out["success"].shape == (2,) and not out["failed"].any()
        assert np.all(np.isfinite(out["grasp_xyz"]))
