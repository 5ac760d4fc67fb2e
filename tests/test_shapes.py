"""Irregular objects, the general grasp labeller and user meshes (hrg_jax.shapes, .labeller)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from hrg_jax.world import antipodal as grasps, geometry, mjcf, scenes, scene_config as wconfig, meshes  # noqa: E402

IRREGULAR = wconfig.SceneConfig(min_objects=3, max_objects=3, kinds=wconfig.IRREGULAR_KINDS)


def _lowest_top(o: scenes.ObjectSpec) -> tuple[float, float]:
    """Lowest and highest z of an object's parts, from their exact geometry (object frame)."""
    lo, hi = geometry.parts_bounds(o.parts)
    return float(lo[2]), float(hi[2])


def _single(kind: str, seed: int, c: wconfig.SceneConfig = wconfig.SceneConfig()) -> scenes.Scene:
    size, parts, h = scenes.make_object(kind, np.random.default_rng(seed), c)
    o = scenes.ObjectSpec(kind, size, (0.0, 0.0, wconfig.TABLE_TOP_Z), 0.4, (0.5, 0.5, 0.5, 1.0), 0.8,
                          parts, h, geometry.footprint_radius(parts))
    return scenes.Scene((o,), c)


@pytest.mark.parametrize("kind", wconfig.IRREGULAR_KINDS + wconfig.EXTRA_KINDS)
def test_kind_builds_within_mjx_limits_and_rests_on_the_table(kind):
    for seed in range(3):
        sc = _single(kind, seed)
        o = sc.objects[0]
        assert all(p.type in ("box", "sphere", "capsule", "mesh") for p in o.parts)
        assert all(len(p.vertices) <= geometry.MAX_VERTICES for p in o.parts if p.type == "mesh")
        lo, hi = _lowest_top(o)
        assert abs(lo - wconfig.TABLE_TOP_Z) < 1e-9 and abs(hi - o.height) < 1e-9
        m = mujoco.MjModel.from_xml_string(mjcf.scene_mjcf(sc))
        assert np.all(m.mesh_vertnum <= 32) if m.nmesh else True
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        p0, q0 = d.xpos[1].copy(), d.xquat[1].copy()
        for _ in range(150):
            mujoco.mj_step(m, d)
        assert np.linalg.norm(d.xpos[1] - p0) < 0.005, f"{kind} seed {seed} moved"
        assert abs(np.dot(d.xquat[1], q0)) > np.cos(np.radians(3) / 2), f"{kind} seed {seed} tipped"


def test_irregular_scenes_compile_and_stay_put():
    for i in range(4):
        sc = scenes.sample_scene(np.random.default_rng([11, i]), IRREGULAR)
        assert all(o.kind in wconfig.IRREGULAR_KINDS for o in sc.objects)
        m = mujoco.MjModel.from_xml_string(mjcf.scene_mjcf(sc))
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        table = m.geom("table").id
        assert all(table in (d.contact[k].geom1, d.contact[k].geom2) for k in range(d.ncon))
        p0 = d.xpos[1:].copy()
        for _ in range(150):
            mujoco.mj_step(m, d)
        assert np.linalg.norm(d.xpos[1:] - p0, axis=1).max() < 0.005


def _check_grasps(sc: scenes.Scene, g: grasps.GraspSet, n: int, seed: int) -> int:
    """Check n grasps with MuJoCo alone: contacts by mj_ray with their normals, open fingers
    and palm as static boxes that must not touch anything. Returns the number checked."""
    c = sc.config
    half = c.gripper_max_opening / 2
    xml = ""
    picks = np.random.default_rng(seed).choice(len(g), min(n, len(g)), replace=False)
    for k in picks:
        yaw, z = g.yaw[k], g.center[k, 2]
        o = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        quat = f"{np.cos(yaw / 2)} 0 0 {np.sin(yaw / 2)}"
        for s in (-1, 1):
            p = g.center[k] + s * o * (half + c.finger_thickness / 2)
            p[2] = z - c.finger_tip_below + c.finger_length / 2
            xml += (f'<body name="f{k}_{s}" mocap="true" pos="{p[0]} {p[1]} {p[2]}" quat="{quat}"><geom '
                    f'type="box" size="{c.finger_thickness / 2} {g.jaw[k] / 2} {c.finger_length / 2}" '
                    f'material="table_mat" group="3"/></body>')
        p = g.center[k].copy()
        p[2] = z - c.finger_tip_below + c.finger_length + 0.1
        xml += (f'<body name="palm{k}" mocap="true" pos="{p[0]} {p[1]} {p[2]}" quat="{quat}"><geom '
                f'type="box" size="{c.hand_half_extent[0]} {c.hand_half_extent[1]} 0.1" '
                f'material="table_mat" group="3"/></body>')
    m = mujoco.MjModel.from_xml_string(mjcf.scene_mjcf(sc, extra_worldbody=xml))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    gripper = {i for i in range(m.ngeom) if m.geom_group[i] == 3}
    for q in range(d.ncon):
        pair = {d.contact[q].geom1, d.contact[q].geom2}
        assert not (pair & gripper and d.contact[q].dist < -1e-6), "open gripper touches a geom"
    cos_cone = np.cos(np.arctan(c.label_friction))
    visible = np.array([1, 1, 1, 0, 0, 0], np.uint8)
    for k in picks:
        assert g.opening[k] <= c.gripper_max_opening - c.opening_margin + 1e-9
        assert g.center[k, 2] - c.finger_tip_below >= wconfig.TABLE_TOP_Z + c.clearance - 1e-9
        o = np.array([np.cos(g.yaw[k]), np.sin(g.yaw[k]), 0.0])
        for s in (-1, 1):  # from each open fingertip inwards: the first hit is the contact
            gid, nrm = np.array([-1], np.int32), np.zeros(3)
            dist = mujoco.mj_ray(m, d, g.center[k] + s * half * o, -s * o, visible, 1, -1, gid, nrm)
            assert dist >= 0 and m.geom_bodyid[gid[0]] == g.obj[k] + 1
            assert abs((half - dist) - g.opening[k] / 2) < 2e-4, "contact not at the stated opening"
            assert s * nrm @ o >= cos_cone - 1e-6, "contact outside the friction cone"
    return len(picks)


def test_irregular_labels_are_antipodal_clear_and_deterministic():
    checked, objects_with_grasps = 0, 0
    for i in range(5):
        sc = scenes.sample_scene(np.random.default_rng([12, i]), IRREGULAR)
        g = grasps.grasp_candidates(sc)
        g2 = grasps.grasp_candidates(sc)
        for f in ("center", "yaw", "opening", "jaw", "obj"):
            np.testing.assert_array_equal(getattr(g, f), getattr(g2, f))
        np.testing.assert_allclose(g.height, sc.heights[g.obj])
        objects_with_grasps += len(set(g.obj.tolist()))
        if len(g):
            checked += _check_grasps(sc, g, 6, i)
    assert checked >= 20 and objects_with_grasps >= 8


def test_each_kind_gets_valid_labels():
    for kind in wconfig.IRREGULAR_KINDS:
        n = 0
        for seed in range(4):
            sc = _single(kind, seed)
            g = grasps.grasp_candidates(sc)
            if len(g):
                n += _check_grasps(sc, g, 3, seed)
        assert n > 0, f"no {kind} got a grasp in 4 draws"


def test_geometric_labels_agree_with_analytic_boxes():
    matched, total = 0, 0
    for seed in range(6):
        sc_a = _single("box", seed)
        sc_g = dataclasses.replace(sc_a, config=dataclasses.replace(sc_a.config, labeller="geometric"))
        a, g = grasps.grasp_candidates(sc_a), grasps.grasp_candidates(sc_g)
        hx, hy, _ = sc_a.objects[0].size
        cone = np.arctan(sc_a.config.label_friction)
        for k in range(len(g)):  # every geometric grasp: a face pair within the cone, its opening
            yaw_obj = (g.yaw[k] - sc_a.objects[0].yaw + np.pi / 2) % np.pi - np.pi / 2
            across_x = abs(yaw_obj) <= cone
            off = abs(yaw_obj) if across_x else abs(abs(yaw_obj) - np.pi / 2)
            assert off <= cone + 1e-9
            np.testing.assert_allclose(g.opening[k], 2 * (hx if across_x else hy) / np.cos(off), atol=1e-9)
        for k in range(len(a)):  # every analytic grasp has a geometric one: yaw, opening, jaw, place
            same = ((np.abs(np.sin(g.yaw - a.yaw[k])) < 1e-9) & (np.abs(g.opening - a.opening[k]) < 1e-9)
                    & (g.jaw == a.jaw[k]))
            near = np.linalg.norm(g.center[:, :2] - a.center[k, :2], axis=1) <= 0.0025
            dz = np.abs(g.center[:, 2] - a.center[k, 2]) <= sc_a.config.label_level_step / 2 + 1e-9
            matched += bool(np.any(same & near & dz))
            total += 1
    assert total > 20 and matched / total >= 0.9, f"{matched}/{total} analytic box grasps matched"


def test_tools_are_flat_drawn_only_when_named_and_labelled_on_their_narrow_parts():
    """The "tool" kind: every variant (scissors, wrench, clamp) 1.2-2.5 cm tall and wider than the
    hand's narrow grasps; "all" leaves it out (the default data keeps its cache keys), "all,tool"
    adds it; the labeller grasps a tool mostly across its narrow bar (at most 1.8 cm wide)."""
    assert "tool" not in wconfig.kinds_from_spec("all") and "tool" not in wconfig.SceneConfig().kinds
    assert wconfig.kinds_from_spec("all,tool") == wconfig.KINDS + ("tool",)
    assert wconfig.kinds_from_spec("irregular,box,irregular") == wconfig.IRREGULAR_KINDS + ("box",)
    with pytest.raises(ValueError, match="hammer"):
        wconfig.kinds_from_spec("all,hammer")
    variants, rng = set(), np.random.default_rng(4)
    for _ in range(12):
        size, parts, h = scenes.make_object("tool", rng, wconfig.SceneConfig())
        variants.add(int(size[0]))
        lo, hi = geometry.parts_bounds(parts)
        assert 0.012 <= h <= 0.025 and abs(hi[2] - h) < 1e-9 and abs(lo[2]) < 1e-9
        assert np.allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)  # the footprint centred
        assert max(hi[:2] - lo[:2]) >= 0.07  # longer than a narrow grasp spans
    assert variants == {0, 1, 2}
    for seed in range(3):
        sc = _single("tool", seed)
        g = grasps.grasp_candidates(sc)
        assert len(g) > 0, f"tool seed {seed}: no grasp"
        assert np.median(g.opening) <= 0.02, f"tool seed {seed}: most grasps not across the bar"


def test_default_kinds_include_irregular_and_primitive_draws_are_unchanged():
    assert wconfig.SceneConfig().kinds == wconfig.PRIMITIVE_KINDS + wconfig.IRREGULAR_KINDS
    prim = wconfig.SceneConfig(kinds=wconfig.PRIMITIVE_KINDS)
    sc = scenes.sample_scene(np.random.default_rng([3, 0]), prim)
    assert all(o.kind in wconfig.PRIMITIVE_KINDS for o in sc.objects)
    with pytest.raises(ValueError, match="teapot"):
        scenes.sample_scene(np.random.default_rng(0), wconfig.SceneConfig(kinds=("teapot",)))


def test_five_object_scenes_are_labelled():
    """Crowded tables get grasps on nearly all of their objects."""
    cfg = wconfig.SceneConfig(min_objects=5, max_objects=5)
    scs = [scenes.sample_scene(np.random.default_rng([13, i]), cfg) for i in range(4)]
    for sc in scs:  # placement may leave an object out of a crowded table
        cands = grasps.grasp_candidates(sc)
        assert len(sc.objects) >= 4 and len(set(cands.obj.tolist())) >= len(sc.objects) - 1


def _write_meshes(folder) -> None:
    import trimesh

    folder.mkdir()
    trimesh.creation.box((0.04, 0.03, 0.05)).export(folder / "cube.obj")
    # an L-shaped prism (one connected, non-convex mesh) from a triangulated L polygon
    v2 = np.array([[0, 0], [6, 0], [6, 2], [2, 2], [2, 6], [0, 6]], float) / 100
    tris = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]])
    (folder / "sub").mkdir()
    trimesh.creation.extrude_triangulation(v2, tris, 0.03).export(folder / "sub" / "ell.stl")
    two = trimesh.util.concatenate([trimesh.creation.box((0.02, 0.02, 0.02)),
                                    trimesh.creation.box((0.02, 0.02, 0.02)).apply_translation((0.05, 0, 0))])
    two.export(folder / "pair.ply")


def test_mesh_library_round_trip(tmp_path):
    folder = tmp_path / "meshes"
    _write_meshes(folder)
    lib = meshes.load_mesh_library(folder, method="components")
    assert [a.name for a in lib] == ["cube", "pair", "sub/ell"]
    by = {a.name: a for a in lib}
    assert len(by["pair"].parts) == 2 and len(by["cube"].parts) == 1
    for a in lib:
        allv = np.concatenate(a.parts)
        assert abs(allv[:, 2].min()) < 1e-12 and abs(np.ptp(allv, axis=0).max() - 1) < 1e-9
        assert all(len(p) <= 32 for p in a.parts)
    cfg = wconfig.SceneConfig(min_objects=2, max_objects=3, kinds=("mesh",), mesh_dir=str(folder),
                             mesh_size=(0.03, 0.06))
    n_grasps, kinds = 0, set()
    for i in range(4):
        sc = scenes.sample_scene(np.random.default_rng([14, i]), cfg)
        kinds |= {o.kind for o in sc.objects}
        mujoco.MjModel.from_xml_string(mjcf.scene_mjcf(sc))
        g = grasps.grasp_candidates(sc)
        n_grasps += len(g)
        if len(g):
            _check_grasps(sc, g, 3, i)
    assert kinds <= {"mesh:cube", "mesh:pair", "mesh:sub/ell"} and len(kinds) >= 2
    assert n_grasps > 0


def test_coacd_splits_a_non_convex_mesh(tmp_path):
    pytest.importorskip("coacd")
    folder = tmp_path / "meshes"
    _write_meshes(folder)
    ell = meshes.load_mesh(folder / "sub" / "ell.stl", method="coacd")
    assert len(ell.parts) >= 2 and all(len(p) <= 32 for p in ell.parts)
    # the notch of the L stays empty: its corner region holds no part
    pts = np.array([[0.8, 0.8, 0.25]])  # normalised frame: the L spans [-0.5, 0.5]^2, notch at +x+y
    for p in ell.parts:
        n, off = geometry.hull_planes(p)
        assert not np.all(pts @ n.T <= off - 1e-6)


def test_bad_mesh_files_are_named(tmp_path):
    bad = tmp_path / "broken.obj"
    bad.write_text("this is not an obj file\nv 1 2\n")
    with pytest.raises(ValueError, match="broken.obj"):
        meshes.load_mesh(bad)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no mesh files"):
        meshes.load_mesh_library(tmp_path / "empty")
    with pytest.raises(ValueError, match="mesh_dir"):
        scenes.sample_scene(np.random.default_rng(0), wconfig.SceneConfig(kinds=("mesh",)))


def test_dataset_writer_round_trip_with_irregular_kinds():
    from hrg_jax.data import synthetic

    rc = synthetic.RenderConfig(size=64, rgb="raycast")
    n = 0
    for i in range(3):
        s = synthetic.render_sample(5, i, rc, IRREGULAR)
        assert all(o.kind in wconfig.IRREGULAR_KINDS for o in s["scene"].objects)
        if len(s["rects"]):
            r, c = np.round(s["rects"][:, :2]).astype(int).T
            assert np.all(s["mask"][r, c] == 255), "every rectangle centre sees an object"
            assert np.all(s["rects"][:, 3] > 0) and np.all(s["rects"][:, 4] > 0)
            n += len(s["rects"])
    assert n > 0


def test_exported_objects_load_part_for_part_at_their_size(tmp_path):
    # a mug (boxes and mesh walls), a capsule and a rock cluster, written as OBJ groups
    from hrg_jax.world import export

    rows = export.main(["--out", str(tmp_path), "--kinds", "mug,capsule_lying,rock_cluster", "--per-kind", "1",
                        "--seed", "3"])
    assert [r["name"] for r in rows] == ["mug_0", "capsule_lying_0", "rock_cluster_0"]
    lib = {a.name: a for a in meshes.load_mesh_library(tmp_path)}
    assert sorted(lib) == sorted(r["name"] for r in rows)
    rng = np.random.default_rng(3)
    for r in rows:
        _, parts, height = scenes.make_object(r["kind"], rng, wconfig.SceneConfig())  # the same draws
        asset = lib[r["name"]]
        assert asset.convex == "file" and len(asset.parts) == len(parts) == r["parts"]
        got = [v * asset.size for v in asset.parts]  # the file's own size, metres
        assert max(v[:, 2].max() for v in got) == pytest.approx(height, abs=1e-5)
        for v, p in zip(got, parts):
            want = geometry.hull_mass(export.part_points(p))[0]
            assert len(v) <= 32 and geometry.hull_mass(v)[0] == pytest.approx(want, rel=1e-3)  # 1 um in the file
    with pytest.raises(SystemExit, match="per-kind"):
        export.main(["--out", str(tmp_path), "--per-kind", "0"])
    with pytest.raises(SystemExit, match="expected all, primitives"):
        export.main(["--out", str(tmp_path), "--kinds", "teapot"])
