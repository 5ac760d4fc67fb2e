"""Mesh objects (object folders: URDF + convex-part OBJ in metres, as YCB) in the loader, the
simulator on both physics paths and the sweep."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from hrg_jax.world import meshes
from sim import controller as C
from sim import env as E
from sim import native
from sim import rollout as R
from sim.perception import oracle_perception

URDF = """<?xml version="1.0" ?>
<robot name="model.urdf">
  <link name="baseLink">
    <contact><lateral_friction value="{friction}"/></contact>
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="{mass}"/>
      <inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <collision><geometry><mesh filename="collision.obj" scale="{scale}"/></geometry></collision>
  </link>
</robot>
"""


def _box_group(name: str, lo: np.ndarray, hi: np.ndarray, first: int) -> str:
    """An OBJ group: one box of 8 vertices and 12 triangles, vertex numbers from first."""
    corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    lines = [f"o {name}"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in corners]
    lines += [f"f {a + first}/1 {b + first}/1 {c + first}/1" for a, b, c in faces]
    return "\n".join(lines)


def write_object(folder: Path, mass: float = 0.15, friction: float = 0.9, scale: str = "1 1 1") -> Path:
    """An object folder in metres: a 3.5 x 5 x 4 cm block, as two 3.5 x 2.5 x 4 cm boxes side by
    side, off the origin and below z = 0 (the loader rests it on the table and centres it)."""
    folder.mkdir(parents=True)
    a = _box_group("part_a", np.array([0.10, 0.20, -0.03]), np.array([0.135, 0.225, 0.01]), 1)
    b = _box_group("part_b", np.array([0.10, 0.225, -0.03]), np.array([0.135, 0.25, 0.01]), 9)
    text = a + "\n" + b + "\n"
    (folder / "collision.obj").write_text(text)
    (folder / "model.urdf").write_text(URDF.format(mass=mass, friction=friction, scale=scale))
    return folder


@pytest.fixture(scope="module")
def objects_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("objects")
    write_object(root / "Brick")
    write_object(root / "Small", mass=0.05, friction=0.7, scale="0.8 0.8 0.8")
    return root


def test_object_folder_keeps_convex_groups_and_metres(objects_dir: Path) -> None:
    lib = {a.name: a for a in meshes.load_mesh_library(objects_dir)}
    assert sorted(lib) == ["Brick", "Small"]
    brick, small = lib["Brick"], lib["Small"]
    assert brick.convex == "file" and len(brick.parts) == 2
    assert brick.mass == pytest.approx(0.15) and brick.friction == pytest.approx(0.9)
    assert brick.size == pytest.approx(0.05) and small.size == pytest.approx(0.04)  # URDF scale 0.8
    cfg = E.SimConfig(kinds=("mesh:Brick",), mesh_dir=str(objects_dir))
    from hrg_jax.world import scenes

    _, parts, height = scenes.make_object("mesh:Brick", np.random.default_rng(0), cfg.scene_config())
    v = np.concatenate([p.vertices for p in parts])
    np.testing.assert_allclose(np.ptp(v, axis=0), [0.035, 0.05, 0.04], atol=1e-9)  # true size
    np.testing.assert_allclose(v.min(0), [-0.0175, -0.025, 0.0], atol=1e-9)  # centred, on the table
    assert height == pytest.approx(0.04)


def test_bad_object_folders_are_named(tmp_path: Path) -> None:
    folder = write_object(tmp_path / "Broken")
    (folder / "collision.obj").unlink()
    with pytest.raises(ValueError, match=r"model\.urdf.*collision mesh 'collision\.obj' not found"):
        meshes.load_object(folder)
    (folder / "model.urdf").write_text(URDF.format(mass="heavy", friction=1, scale="1 1 1"))
    with pytest.raises(ValueError, match=r"model\.urdf: mass value 'heavy' is not a number"):
        meshes.load_object(folder)
    with pytest.raises(ValueError, match="not in"):
        E.SimConfig(kinds=("mesh:Nothing",), mesh_dir=str(write_object(tmp_path / "lib" / "One").parent))
    with pytest.raises(ValueError, match="needs SimConfig.mesh_dir"):
        E.SimConfig(kinds=("mesh:Brick",))


def test_grip_force_close_ramps_and_servo_close_steps() -> None:
    """With a grip force the finger command falls linearly from open to the force target over
    the close phase (a step hit light parts at full speed); the position servo still steps."""
    plan = C.Plan(jnp.array([0.0, 0.0, 0.05]), jnp.array(0.0), jnp.array(0.04), jnp.array(1.0), jnp.array(True))
    force, servo = E.SimConfig(grip_force=20.0), E.SimConfig()
    d, n = force.descend_steps, force.close_steps
    opened = float(C.grip_open(plan))
    g = np.asarray(C.final_schedule(force, plan)[2])
    np.testing.assert_allclose(g[:d], opened)
    np.testing.assert_allclose(g[d:d + n], opened + (force.close_command - opened) * np.arange(1, n + 1) / n,
                               rtol=1e-6)
    np.testing.assert_allclose(g[d + n:], force.close_command)
    assert force.close_command < -0.05  # beyond closed: the servo presses with the force
    g0 = np.asarray(C.final_schedule(servo, plan)[2])
    np.testing.assert_allclose(g0[d:], 0.0)


def test_mesh_object_grasped_alike_on_mjx_and_native(objects_dir: Path) -> None:
    """Slot 0 holds the mesh object (two convex parts) in every env; mass and friction vary per
    env around the URDF's; the oracle lifts it on native physics and MJX gives the same outcome
    per env (with a step close instead of the ramp, MJX dropped this block: docs/SIM_TASKS.md)."""
    cfg = E.SimConfig(kinds=("mesh:Brick",), mesh_dir=str(objects_dir), grip_force=20.0)
    mj = E.build_model(cfg)
    idx = E.object_index(mj, cfg)
    params = E.params_from_scenes(3, 2, cfg)
    mass = np.asarray(params.fields["body_mass"])[:, 0]
    assert np.all((mass >= 0.15 * 0.8 - 1e-6) & (mass <= 0.15 * 1.2 + 1e-6)) and mass[0] != mass[1]
    friction = np.asarray(params.fields["geom_friction"])[:, :, 0]
    assert np.all((friction >= 0.9 * 0.8 - 1e-6) & (friction <= 0.9 * 1.2 + 1e-6))
    assert np.all(np.isfinite(np.asarray(params.grasp)))
    q0 = C.start_pose(cfg.start_height)
    perception = oracle_perception(idx.bodies)
    nat = native.run_native(cfg, mj, params, q0, perception)
    assert nat["success"].all(), nat["lift_dz"]
    m = mjx.put_model(mj)
    mb, in_axes = E.batch_model(m, params, idx)
    fn, _ = R.compile_rollout(cfg, mj, idx.qadr, perception, in_axes, (mb, params, jnp.asarray(q0), None))
    out = jax.device_get(fn(mb, params, jnp.asarray(q0), None))
    np.testing.assert_array_equal(out["success"], nat["success"])
    np.testing.assert_allclose(out["lift_dz"], nat["lift_dz"], atol=0.01)


def test_sweep_over_an_objects_folder(objects_dir: Path, tmp_path: Path) -> None:
    """--objects-dir sweeps the object list over groups; outcomes.csv names each env's object,
    summary.json has success per object and --against the env-by-env agreement."""
    from sim import sweep

    base = ["--mode", "oracle", "--objects-dir", str(objects_dir), "--num-envs", "2", "--seed", "5",
            "--physics", "native"]
    s = sweep.run(sweep.parse_args(base + ["--out", str(tmp_path / "a")]))
    assert s["num_envs"] == 4 and s["groups"] == [["Brick"], ["Small"]] and s["grip_force_n"] == 20.0
    assert set(s["per_object"]) == {"Brick", "Small"}
    assert all(r["placed"] == 2 and r["holdable"] for r in s["per_object"].values())
    with open(tmp_path / "a" / "outcomes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["objects"] for r in rows] == ["Brick", "Brick", "Small", "Small"]
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["per_object"]["Small"]["placed"] == 2
    again = sweep.run(sweep.parse_args(base + ["--out", str(tmp_path / "b"), "--against", str(tmp_path / "a")]))
    assert again["agreement"] == 1.0 and again["agreement_envs"] == 4  # same seed, same machine: same outcomes
    assert sum(int(r["success"]) for r in rows) == s["successes"] == again["successes"]


def test_builtin_data_draws_folder_objects_at_their_own_size(objects_dir: Path) -> None:
    """--synthetic-meshes DIR --synthetic-mesh-scale file: the scene world draws the folder's
    objects with their parts as they are, at their own size (not rescaled to 4-10 cm)."""
    from hrg_jax.config import TrainConfig
    from hrg_jax.data import synthetic
    from hrg_jax.world.scene_config import SceneConfig

    TrainConfig(synthetic_meshes=str(objects_dir), synthetic_mesh_scale="file").validate()
    with pytest.raises(ValueError, match="synthetic-mesh-scale"):
        TrainConfig(synthetic_mesh_scale="metres").validate()
    sc = SceneConfig(min_objects=1, max_objects=1, kinds=("mesh",), mesh_dir=str(objects_dir), mesh_size=None)
    sizes = set()
    for i in range(4):
        s = synthetic.render_sample(3, i, synthetic.RenderConfig(size=64, rgb="raycast"), sc)
        (o,) = s["scene"].objects
        v = np.concatenate([p.vertices for p in o.parts])
        sizes.add(round(float(np.ptp(v, axis=0).max()), 6))
        assert o.kind in ("mesh:Brick", "mesh:Small") and len(o.parts) == 2
    assert sizes <= {0.05, 0.04} and len(sizes) == 2  # Brick 5 cm, Small 4 cm (URDF scale 0.8)
