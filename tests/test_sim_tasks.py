"""The paper's two robot tasks (issue 13): clearing rounds on MJX and native, moving objects."""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from sim import controller as C
from sim import env as E
from sim import handling as H
from sim import native
from sim import rollout as R
from sim import sweep, tasks
from sim.perception import oracle_perception
from sim.tasks import clear as CL

# a small clearing round: 2 objects, at most 3 attempts, a short hold; objects moved by a hand
CFG = E.SimConfig(num_objects=2, task="clear", attempts=3, hold_steps=10)
NUM_ENVS, MOVE = 4, 0.03


def test_motion_draws_are_seeded_and_bounded() -> None:
    """Per-env draws depend on (seed, env) only, stay within D and end a viewpoint before the last."""
    t, d, v = H.draw_motion(5, 6, CFG, 0.08, 0.02)
    t2, d2, _ = H.draw_motion(5, 3, CFG, 0.08, 0.02, start=3)
    np.testing.assert_array_equal(t[3:], t2)
    np.testing.assert_array_equal(d[3:], d2)
    assert t.shape == (6, CFG.attempts, 2) and d.shape == (6, CFG.attempts, 2, 2) and v.shape == (6, 2, 2)
    assert np.all(np.linalg.norm(d, axis=-1) <= 0.08) and np.linalg.norm(d, axis=-1).max() > 0.04
    assert np.all(t + CFG.move_steps <= (CFG.views - 2) * CFG.steps_per_view)
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 0.02)
    assert not np.any(H.draw_motion(5, 2, CFG, 0.0, 0.0)[1])
    with pytest.raises(ValueError, match="must be >= 0"):
        H.draw_motion(5, 2, CFG, -0.1, 0.0)


def test_round_counters_failure_removes_nothing() -> None:
    """A success removes the lifted object once; a failure removes none; K failures end the round."""
    r = CL.new_round(3)
    lifted = CL.lifted_objects(jnp.array([0.1, 0.0, 0.0]), jnp.zeros(3), jnp.asarray(True), r.removed, 0.08)
    r = CL.advance(r, jnp.asarray(True), lifted, jnp.asarray(False), jnp.asarray(4.0), 2)
    assert r.removed.tolist() == [True, False, False] and int(r.consecutive) == 0 and not r.done
    none = CL.lifted_objects(jnp.array([0.1, 0.0, 0.0]), jnp.zeros(3), jnp.asarray(False), r.removed, 0.08)
    for n in (1, 2):
        r = CL.advance(r, jnp.asarray(False), none, jnp.asarray(False), jnp.asarray(4.0), 2)
        assert r.removed.tolist() == [True, False, False] and int(r.consecutive) == n
    assert r.done and int(r.attempts) == 3 and int(r.successes) == 1 and float(r.sim_time) == 12.0
    qpos, qvel = H.park_objects(jnp.zeros(16), jnp.ones(14), jnp.array([False, True]), np.array([2, 9]),
                                np.arange(2, 14))
    assert qpos[2:9].tolist() == [0.0] * 7 and abs(float(qpos[9]) - H.PARK_XY[0] - H.PARK_STEP) < 1e-6
    assert float(qvel[2]) == 1.0 and not np.any(np.asarray(qvel[8:14]))
    assert H.on_table(jnp.array([[0.1, 0.0], [3.0, 3.0]])).tolist() == [True, False]


def test_kinds_and_tasks_rejected_clearly() -> None:
    """Mesh-based irregular kinds and unknown tasks are refused with a reason."""
    with pytest.raises(ValueError, match="mug.*not simulated.*MJX fixes mesh vertices"):
        E.SimConfig(kinds=("U", "mug"))
    with pytest.raises(ValueError, match="task"):
        E.SimConfig(task="stack")
    with pytest.raises(ValueError, match="exactly one attempt"):
        E.SimConfig(attempts=3)
    assert E.SimConfig(kinds=("U",)).slot_kind(0) == "U"


@pytest.fixture(scope="module")
def clearing() -> dict:
    """An oracle clearing round of 4 envs on MJX (clean, and with env 3's physics poisoned) and on
    native MuJoCo. Env 2's object 0 has no grasp: the round clears object 1, then fails twice."""
    mj = E.build_model(CFG)
    idx = E.object_index(mj, CFG)
    m = mjx.put_model(mj)
    params = E.params_from_scenes(2, NUM_ENVS, CFG, move=MOVE)
    params = params.replace(grasp=params.grasp.at[2, 0].set(jnp.nan))
    q0 = jnp.asarray(C.start_pose(CFG.start_height))
    perception = oracle_perception(idx.bodies)
    mb, in_axes = E.batch_model(m, params, idx)
    cache = Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).parent / "sim_programs"
    fn, _ = R.compile_rollout(CFG, mj, idx.qadr, perception, in_axes, (mb, params, q0, None), cache_dir=cache)
    out = jax.device_get(fn(mb, params, q0, None))
    fields = dict(params.fields)
    fields["body_mass"] = fields["body_mass"].at[3].set(jnp.nan)
    bad = params.replace(fields=fields)
    mb_bad, _ = E.batch_model(m, bad, idx)
    out_bad = jax.device_get(fn(mb_bad, bad, q0, None))
    out_native = native.run_native(CFG, mj, params, np.asarray(q0), perception)
    return {"out": out, "bad": out_bad, "native": out_native, "params": params}


def test_cleared_table_removes_every_object_once(clearing: dict) -> None:
    """Oracle rounds clear envs 0, 1, 3 in two attempts: each object removed exactly once, parked
    off the table; outputs and the attempt log agree."""
    out = clearing["out"]
    for i in (0, 1, 3):
        assert out["success"][i], {k: v[i] for k, v in out.items()}
        assert out["times_removed"][i].tolist() == [1, 1] and out["removed"][i] == 2
        assert out["attempts"][i] == out["successes"][i] == 2
        assert np.all(np.linalg.norm(out["obj_xy"][i], axis=-1) > 2.0)
        assert sorted(out["log_removed"][i][out["log_active"][i]].tolist()) == [0, 1]
        assert not out["log_active"][i][2]  # the round ended: the third attempt did nothing
    assert np.all(out["sim_time"][[0, 1, 3]] > 2 * CL.attempt_steps(CFG) * CFG.control_dt)


def test_failed_attempts_remove_nothing_and_end_the_round(clearing: dict) -> None:
    """Env 2: object 1 removed, then two failures on object 0 (no grasp) end the round; object 0
    stays on the table, moved by the hand in each attempt by the drawn displacements."""
    out, p = clearing["out"], clearing["params"]
    assert out["log_success"][2].tolist() == [True, False, False] and out["log_removed"][2].tolist() == [1, -1, -1]
    assert out["times_removed"][2].tolist() == [0, 1] and not out["success"][2] and out["attempts"][2] == 3
    start = np.asarray(p.xy[2, 0])
    moved = start + np.asarray(p.move_d[2, :, 0]).sum(0)
    assert np.linalg.norm(moved - start) > 0.01  # the draw moves it measurably
    for o in (clearing["out"], clearing["native"]):  # the physics state holds the moved pose
        np.testing.assert_allclose(o["obj_xy"][2, 0], moved, atol=4e-3)


def test_nan_isolation_holds_across_attempts(clearing: dict) -> None:
    """Env 3 poisoned: it fails and removes nothing; the other envs' rounds are bit-identical."""
    out, bad = clearing["out"], clearing["bad"]
    assert bad["failed"][3] and not bad["success"][3] and bad["removed"][3] == 0 and bad["attempts"][3] <= 1
    assert not bad["failed"][[0, 1, 2]].any()
    for key in out:
        np.testing.assert_array_equal(bad[key][[0, 1, 2]], out[key][[0, 1, 2]], err_msg=key)


def test_mjx_and_native_agree_on_clearing(clearing: dict) -> None:
    """The same rounds on C MuJoCo: the same attempts, successes and removals, env by env."""
    out, nat = clearing["out"], clearing["native"]
    for key in ("success", "attempts", "successes", "removed", "times_removed", "log_active", "log_success",
                "log_removed"):
        np.testing.assert_array_equal(nat[key], out[key], err_msg=key)
    np.testing.assert_allclose(nat["sim_time"], out["sim_time"], rtol=1e-3)


def test_clear_sweep_cli_writes_metrics(tmp_path: Path) -> None:
    """`--task clear` (native) writes the clutter-removal metrics and one attempt log per env."""
    s = sweep.run(sweep.parse_args(["--task", "clear", "--objects", "2", "--num-envs", "2", "--mode", "oracle",
                                    "--physics", "native", "--max-attempts", "3", "--out", str(tmp_path)]))
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("grasp_success_rate", "grasp_ci95", "declutter_rate", "declutter_ci95", "mean_attempts",
                "time_to_clear_s", "time_per_object_s", "sim_time_s"):
        assert key in summary, key
    assert s["declutter_rate"] == 1.0 and s["objects_placed"] == 4 and s["tables_cleared"] == 2
    rows = list(csv.DictReader(open(tmp_path / "outcomes.csv")))
    assert len(rows) == 2 and all(sorted(r["attempt_log"].split()) == ["S0", "S1"] for r in rows)


INTERFACE = ("NAME", "COLUMNS", "check", "attempts", "mjx_episode", "native_episode", "summary",
             "object_outcomes", "row", "report")


def test_every_task_module_defines_the_interface() -> None:
    for name in tasks.names():
        module = tasks.get(name)
        missing = [a for a in INTERFACE if not hasattr(module, a)]
        assert not missing and module.NAME == name, (name, missing)
        assert module.COLUMNS[:2] == ("env", "objects")
    with pytest.raises(ValueError, match="choose from"):
        E.SimConfig(task="stack")
    with pytest.raises(ValueError, match="exactly one attempt"):
        E.SimConfig(task="grasp", attempts=2)
    with pytest.raises(ValueError, match="choose from"):
        sweep.SweepConfig(task="stack")
    assert sweep.parse_args([]) == sweep.SweepConfig()


def test_a_new_task_is_one_module_and_one_registry_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A task written outside sim/ (grasp's episode, its own summary and rows) runs through the
    sweep on native physics by its registry line alone."""
    (tmp_path / "toy_task.py").write_text(
        "from sim.tasks.grasp import check, attempts, mjx_episode, native_episode, object_outcomes\n"
        "NAME = 'toy'\n"
        "COLUMNS = ('env', 'objects', 'lifted_mm')\n"
        "def summary(out, objects, run_s):\n"
        "    return {'toy_lifted_mm': [round(1000 * float(v)) for v in out['lift_dz']]}\n"
        "def row(out, i, objects, placed):\n"
        "    return [i, '+'.join(objects), round(1000 * float(out['lift_dz'][i]))]\n"
        "def report(s):\n"
        "    return f\"toy: lifted {s['toy_lifted_mm']} mm\"\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(tasks.TASKS, "toy", "toy_task")
    s = sweep.run(sweep.parse_args(["--task", "toy", "--num-envs", "2", "--mode", "oracle", "--physics", "native",
                                    "--out", str(tmp_path / "out")]))
    rows = list(csv.DictReader(open(tmp_path / "out" / "outcomes.csv")))
    assert list(rows[0]) == ["env", "objects", "lifted_mm"] and len(rows) == 2
    assert [int(r["lifted_mm"]) for r in rows] == s["toy_lifted_mm"] and min(s["toy_lifted_mm"]) > 50
    assert s["task"] == "toy" and s["success_rate"] == 1.0
