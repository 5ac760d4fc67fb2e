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
    """The scene goes to MJX; batch_model writes distinct per-env object sizes/friction/mass."""
    mj = E.build_model(E.SimConfig(num_objects=3))
    bodies, geoms, _ = E.object_ids(mj, 3)
    m = mjx.put_model(mj)
    params = jax.vmap(lambda k: E.sample_params(k, E.SimConfig(num_objects=3)))(
        jax.random.split(jax.random.key(1), 2))
    mb, in_axes = E.batch_model(m, params, bodies, geoms)
    assert mb.geom_size.shape == (2, mj.ngeom, 3) and in_axes.geom_size == 0
    assert in_axes.body_pos is None and in_axes.geom_friction == 0
    np.testing.assert_allclose(np.asarray(mb.geom_size[:, geoms]), np.asarray(params.half))
    assert not np.allclose(mb.geom_size[0, geoms], mb.geom_size[1, geoms])
    half = np.asarray(params.half)
    assert np.all((half[..., :2] >= 0.015) & (half[..., :2] <= 0.025))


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
def oracle_batch() -> dict:
    """A compiled batched oracle rollout and its inputs (4 envs, default episode)."""
    mj = E.build_model(CFG)
    bodies, geoms, qadr = E.object_ids(mj, CFG.num_objects)
    m = mjx.put_model(mj)
    keys = jax.random.split(jax.random.key(0), NUM_ENVS)
    params = jax.vmap(lambda k: E.sample_params(k, CFG))(keys)
    mb, in_axes = E.batch_model(m, params, bodies, geoms)
    fn = R.make_rollout(CFG, qadr, R.oracle_perception(int(bodies[0])), in_axes)
    q0 = jnp.asarray(C.start_pose(CFG.start_height))
    out = jax.device_get(fn(mb, params, q0, None))
    return {"fn": fn, "m": m, "params": params, "bodies": bodies, "geoms": geoms, "q0": q0,
            "out": out}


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
    mass = b["params"].mass.at[1].set(jnp.nan)
    params = b["params"].replace(mass=mass)
    mb, _ = E.batch_model(b["m"], params, b["bodies"], b["geoms"])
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
                            R.oracle_perception(int(b["bodies"][0])))
    np.testing.assert_array_equal(out["success"], b["out"]["success"])
    np.testing.assert_allclose(out["lift_dz"], b["out"]["lift_dz"], atol=0.01)
    np.testing.assert_allclose(out["grasp_xyz"], b["out"]["grasp_xyz"], atol=3e-3)
