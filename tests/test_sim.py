"""Simulator tests: Panda model, batched oracle rollout under jit, NaN isolation (issue 6 §7)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from sim import controller as C
from sim import env as E
from sim import robot
from sim import rollout as R
from sim.perception import oracle_perception

CFG = E.SimConfig()  # one config for every rollout test: one compile, shared via the cache
NUM_ENVS = 4


def test_fk_matches_model() -> None:
    """The MDH forward kinematics equals MuJoCo's TCP site pose at random joint angles."""
    m = E.build_model(CFG)
    d = mujoco.MjData(m)
    tcp = m.site("tcp").id
    rng = np.random.default_rng(0)
    fk = jax.jit(robot.fk)
    for _ in range(5):
        q = rng.uniform(robot.JOINT_LIMITS[:, 0], robot.JOINT_LIMITS[:, 1])
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        pos, rot = fk(jnp.asarray(q, jnp.float32))
        np.testing.assert_allclose(np.asarray(pos), d.site_xpos[tcp], atol=1e-5)
        np.testing.assert_allclose(np.asarray(rot), d.site_xmat[tcp].reshape(3, 3), atol=1e-5)


def test_ready_pose_holds_without_sag() -> None:
    """With gravity compensation and position actuators the arm holds the ready pose (< 2 mm)."""
    m = E.build_model(CFG)
    d = mujoco.MjData(m)
    d.qpos[:7] = d.ctrl[:7] = robot.READY_Q
    d.qpos[7:9] = d.ctrl[7] = robot.FINGER_MAX
    mujoco.mj_forward(m, d)
    tcp = m.site("tcp").id
    start = d.site_xpos[tcp].copy()
    mujoco.mj_step(m, d, nstep=400)  # 2 s
    assert np.linalg.norm(d.site_xpos[tcp] - start) < 2e-3
    assert np.all(np.isfinite(d.qpos))


def test_scene_builds_for_mjx_and_randomises() -> None:
    """The scene goes to MJX; batch_model writes each env's own object rows."""
    cfg = E.SimConfig(num_objects=3, kinds=("box", "sphere", "T"))
    mj = E.build_model(cfg)
    idx = E.object_index(mj, cfg)
    assert len(idx.geoms) == 4 and len(idx.dofs) == 18  # box, sphere, T (two boxes)
    m = mjx.put_model(mj)
    params = E.params_from_scenes(1, 2, cfg)
    mb, in_axes = E.batch_model(m, params, idx)
    assert mb.geom_size.shape == (2, mj.ngeom, 3) and in_axes.geom_size == 0
    assert in_axes.body_pos is None and in_axes.geom_friction == 0
    np.testing.assert_array_equal(np.asarray(mb.geom_size[:, idx.geoms]), np.asarray(params.fields["geom_size"]))
    np.testing.assert_array_equal(np.asarray(mb.body_mass[:, idx.bodies]), np.asarray(params.fields["body_mass"]))
    assert not np.allclose(mb.geom_size[0, idx.geoms], mb.geom_size[1, idx.geoms])
    half = np.asarray(params.fields["geom_size"])[:, 0]  # slot 0: the box
    assert np.all((half[:, :2] >= 0.015) & (half[:, :2] <= 0.025))
    # the robot's rows are untouched
    others = np.setdiff1d(np.arange(mj.ngeom), idx.geoms)
    np.testing.assert_array_equal(np.asarray(mb.geom_size[1, others]), np.asarray(m.geom_size[others]))


@pytest.mark.parametrize("kind", E.SIM_KINDS)
def test_written_template_equals_compiled_scene(kind: str) -> None:
    """Every kind: the template with an env's rows written in (as the MJX batch and the native
    path build it) matches MuJoCo's own compile of that env's scene, field by field and in a
    forward pass; the oracle grasp of every env exists and fits the gripper."""
    from sim import native

    cfg = E.SimConfig(num_objects=2, kinds=(kind,))
    mj = E.build_model(cfg)
    idx = E.object_index(mj, cfg)
    params = E.params_from_scenes(3, 2, cfg)
    grasp = np.asarray(params.grasp)
    assert np.all(np.isfinite(grasp)) and np.all((grasp[..., 4] > 0.01) & (grasp[..., 4] < 0.075))
    written = native.env_models(mj, params, idx)
    for i, objs in enumerate(E.env_scenes(3, 2, cfg)):
        ref = E.build_model(cfg, objs)
        for f in E.RANDOMISED_FIELDS:  # whole fields: the robot's rows are untouched too
            w, r = np.array(getattr(written[i], f)), np.array(getattr(ref, f))
            if f == "body_subtreemass":  # the world body's subtree holds the objects: unused
                w, r = w[1:], r[1:]
            np.testing.assert_allclose(w, r, rtol=1e-6, atol=1e-7, err_msg=f)
        q = np.asarray(E.initial_qpos(mj.nq, C.start_pose(0.3), jax.tree_util.tree_map(lambda x: x[i], params),
                                      idx.qadr))
        d_ref, d_w = mujoco.MjData(ref), mujoco.MjData(written[i])
        d_ref.qpos[:] = d_w.qpos[:] = q
        mujoco.mj_forward(ref, d_ref)
        mujoco.mj_forward(written[i], d_w)
        np.testing.assert_allclose(d_w.geom_xpos, d_ref.geom_xpos, atol=1e-6)
        np.testing.assert_allclose(d_w.xipos, d_ref.xipos, atol=1e-6)
        np.testing.assert_allclose(d_w.cinert, d_ref.cinert, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(d_w.qfrc_bias, d_ref.qfrc_bias, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("kind", ["L", "T"])
def test_written_models_find_the_same_contacts(kind: str) -> None:
    """Two-part objects: the written native models find the contacts MuJoCo's own compile of
    the scene finds, with object 1 moved over a grid of offsets around object 0."""
    from sim import native

    cfg = E.SimConfig(num_objects=2, kinds=(kind,))
    mj = E.build_model(cfg)
    idx = E.object_index(mj, cfg)
    params = E.params_from_scenes(3, 4, cfg)
    written = native.env_models(mj, params, idx)
    a0, a1 = idx.qadr
    for i, objs in enumerate(E.env_scenes(3, 4, cfg)):
        ref = E.build_model(cfg, objs)
        p = jax.tree_util.tree_map(lambda x: x[i], params)
        q0 = np.array(E.initial_qpos(mj.nq, C.start_pose(0.3), p, idx.qadr))
        for dx in np.linspace(-0.06, 0.06, 9):
            for dy in np.linspace(-0.06, 0.06, 9):
                q = q0.copy()
                q[a1:a1 + 3] = q[a0:a0 + 3] + [dx, dy, 0.0]
                ncon = []
                for m in (ref, written[i]):
                    d = mujoco.MjData(m)
                    d.qpos[:] = q
                    mujoco.mj_forward(m, d)
                    ncon.append(d.ncon)
                assert ncon[0] == ncon[1], (i, dx, dy, ncon)


def test_scene_kinds_rejected_clearly() -> None:
    """Mesh kinds (prism, wedge) are refused with the list of simulated kinds."""
    with pytest.raises(ValueError, match="prism.*not simulated"):
        E.SimConfig(kinds=("box", "prism"))


@pytest.mark.parametrize("num_objects", [1, 3, 5])
def test_generator_scenes_build_and_step(num_objects: int) -> None:
    """Scenes from hrg_jax.scenes build and step stably; objects settle on the table."""
    from sim import native

    cfg = E.SimConfig(num_objects=num_objects, substeps=50)
    mj = E.build_model(cfg)
    params = E.params_from_scenes(7, 2, cfg)
    batch = native.NativeBatch(cfg, mj, params, C.start_pose(cfg.start_height), nthread=1)
    q = np.tile(batch.qpos[:, :7], 1)
    for _ in range(4):  # 1 s
        batch.step(q, np.full(2, robot.FINGER_MAX))
    batch.close()
    assert not batch.failed.any()
    z = batch.qpos[:, batch.qadr + 2]
    np.testing.assert_allclose(z, batch.z0, atol=3e-3)


def test_start_pose_reaches_z_max() -> None:
    """IK puts the TCP at (0, 0, start_height), pointing down."""
    q = C.start_pose(CFG.start_height)
    pos, rot = robot.fk(jnp.asarray(q))
    np.testing.assert_allclose(np.asarray(pos), [0.0, 0.0, CFG.start_height], atol=2e-3)
    assert float(rot[2, 2]) < -0.999


@pytest.fixture(scope="module")
def oracle_batch(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A compiled batched oracle rollout and its inputs (4 envs, default episode), traced once
    and stored in a fresh exported-program cache."""
    mj = E.build_model(CFG)
    idx = E.object_index(mj, CFG)
    m = mjx.put_model(mj)
    params = E.params_from_scenes(0, NUM_ENVS, CFG)
    mb, in_axes = E.batch_model(m, params, idx)
    q0 = jnp.asarray(C.start_pose(CFG.start_height))
    cache = tmp_path_factory.mktemp("sim_programs")
    fn, timing = R.compile_rollout(CFG, mj, idx.qadr, oracle_perception(int(idx.bodies[0])), in_axes,
                                   (mb, params, q0, None), cache_dir=cache)
    assert timing["export_cache"] == "miss"
    out = jax.device_get(fn(mb, params, q0, None))
    return {"fn": fn, "m": m, "mj": mj, "params": params, "idx": idx, "q0": q0, "in_axes": in_axes,
            "cache": cache, "out": out}


def test_second_compile_loads_the_exported_program(oracle_batch: dict) -> None:
    """A second compile of the same rollout skips the trace (exported-program cache hit) and
    gives bit-identical outcomes; another config misses the cache."""
    b = oracle_batch
    mb, _ = E.batch_model(b["m"], b["params"], b["idx"])
    args = (mb, b["params"], b["q0"], None)
    perception = oracle_perception(int(b["idx"].bodies[0]))
    fn, timing = R.compile_rollout(CFG, b["mj"], b["idx"].qadr, perception, b["in_axes"], args, cache_dir=b["cache"])
    assert timing["export_cache"] == "hit" and timing["trace_s"] < 5.0, timing
    out = jax.device_get(fn(*args))
    for key in b["out"]:
        np.testing.assert_array_equal(out[key], b["out"][key])
    leaves = jax.tree_util.tree_leaves(args)
    other = R.program_key(E.SimConfig(hold_steps=24), b["mj"], perception, False, leaves)
    assert other != R.program_key(CFG, b["mj"], perception, False, leaves)
    assert R.program_key(CFG, b["mj"], perception, True, leaves) != R.program_key(CFG, b["mj"], perception, False, leaves)


def test_oracle_lifts_single_box(oracle_batch: dict) -> None:
    """--mode oracle lifts the box in nearly every env (here: all 4) and holds it 1 s."""
    out = oracle_batch["out"]
    assert out["success"].shape == (NUM_ENVS,)
    assert out["success"].sum() >= NUM_ENVS - 1, out
    assert not out["failed"].any()
    assert np.all(out["lift_dz"][out["success"]] >= CFG.success_height)


def test_nan_in_one_env_leaves_others_untouched(oracle_batch: dict) -> None:
    """A physics blow-up in env 1 marks it failed; the other envs' outcomes are bit-identical."""
    b = oracle_batch
    fields = dict(b["params"].fields)
    fields["body_mass"] = fields["body_mass"].at[1].set(jnp.nan)
    params = b["params"].replace(fields=fields)
    mb, _ = E.batch_model(b["m"], params, b["idx"])
    out = jax.device_get(b["fn"](mb, params, b["q0"], None))
    assert out["failed"][1] and not out["success"][1]
    others = [0, 2, 3]
    assert not out["failed"][others].any()
    for key in ("success", "lift_dz", "opening", "grasp_xyz"):
        np.testing.assert_array_equal(out[key][others], b["out"][key][others])


def test_native_physics_agrees_with_mjx(oracle_batch: dict) -> None:
    """mujoco.rollout (C) physics with the same controller gives the same oracle outcomes."""
    from sim import native

    b = oracle_batch
    mj = E.build_model(CFG)
    out = native.run_native(CFG, mj, b["params"], np.asarray(b["q0"]),
                            oracle_perception(int(b["idx"].bodies[0])))
    np.testing.assert_array_equal(out["success"], b["out"]["success"])
    np.testing.assert_allclose(out["lift_dz"], b["out"]["lift_dz"], atol=0.01)
    np.testing.assert_allclose(out["grasp_xyz"], b["out"]["grasp_xyz"], atol=3e-3)
