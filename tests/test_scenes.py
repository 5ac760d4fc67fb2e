"""Scene generator: stable non-overlapping scenes, MJX-collidable MJCF, collision-free grasps."""
from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from hrg_jax.world import antipodal as grasps, camera, geometry, mjcf, scenes, scene_config as wconfig  # noqa: E402


def _scene(i: int) -> scenes.Scene:
    return scenes.sample_scene(np.random.default_rng([3, i]))


def test_sampling_is_seeded_and_within_config():
    cfg = wconfig.SceneConfig(min_objects=2, max_objects=4)
    a = scenes.sample_scene(np.random.default_rng(5), cfg)
    b = scenes.sample_scene(np.random.default_rng(5), cfg)
    assert a == b or repr(a) == repr(b)
    counts = [len(scenes.sample_scene(np.random.default_rng(k), cfg).objects) for k in range(20)]
    assert min(counts) >= 1 and max(counts) <= 4 and len(set(counts)) > 1


def test_max_height_redraws_tall_objects_and_leaves_the_default_stream_alone():
    tall = [o.height for k in range(40) for o in scenes.sample_scene(np.random.default_rng([9, k])).objects]
    cap = 0.06
    assert np.mean(np.array(tall) > cap) > 0.3  # the default draws many objects above 6 cm
    cfg = wconfig.SceneConfig(max_height=cap)
    capped = [o for k in range(40) for o in scenes.sample_scene(np.random.default_rng([9, k]), cfg).objects]
    over = [o.kind for o in capped if o.height > cap]
    # only kinds that are seldom or never drawn under 6 cm (standing capsules, mugs) keep their lowest draw
    assert set(over) <= {"mug", "capsule_standing"} and len(over) < 0.1 * len(capped)
    assert np.median([o.height for o in capped]) < np.median(tall)
    again = [o for k in range(40) for o in scenes.sample_scene(np.random.default_rng([9, k]), cfg).objects]
    assert repr(again) == repr(capped)
    # without the limit the scenes are those of a config that never had the field
    assert repr(scenes.sample_scene(np.random.default_rng(4), wconfig.SceneConfig(max_height=0.0))) == \
        repr(scenes.sample_scene(np.random.default_rng(4)))


def test_mjcf_uses_only_mjx_collidable_geoms_with_materials():
    for i in range(12):
        sc = _scene(i)
        m = mujoco.MjModel.from_xml_string(mjcf.scene_mjcf(sc))
        allowed = {mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE,
                   mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_MESH}
        assert set(int(t) for t in m.geom_type) <= {int(t) for t in allowed}
        assert np.all(m.geom_matid >= 0), "mjx.ray needs a material on every geom"
        assert np.all(m.mesh_vertnum <= 32) if m.nmesh else True
        assert m.nbody == len(sc.objects) + 1 and m.njnt == len(sc.objects)
        assert [m.body(k + 1).name for k in range(len(sc.objects))] == [f"obj{k}" for k in range(len(sc.objects))]
        assert all(m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE for j in range(m.njnt))


def test_objects_rest_on_table_without_overlap_and_stay_put():
    kinds = set()
    for i in range(15):
        sc = _scene(i)
        kinds |= {o.kind for o in sc.objects}
        m = mujoco.MjModel.from_xml_string(mjcf.scene_mjcf(sc))
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        table = m.geom("table").id
        for k in range(d.ncon):  # only table contacts at rest, no deep penetration
            c = d.contact[k]
            assert table in (c.geom1, c.geom2) and c.dist > -1e-3
        for o in sc.objects:  # lowest point on the table top, top at the stated height
            z = np.concatenate([geometry.part_points(p, 0.001)[:, 2] for p in o.parts])
            assert wconfig.TABLE_TOP_Z - 1e-9 <= z.min() < wconfig.TABLE_TOP_Z + 1e-3
            assert o.height - 1e-3 < z.max() <= o.height + 1e-9
        p0 = d.xpos[1:].copy()
        for _ in range(150):
            mujoco.mj_step(m, d)
        assert np.linalg.norm(d.xpos[1:] - p0, axis=1).max() < 0.005
    assert len(kinds) >= 6


def _finger_model(sc: scenes.Scene, g: grasps.GraspSet, k: int) -> tuple:
    """Scene plus static open-finger and palm boxes of grasp k, as the collision oracle."""
    c = sc.config
    yaw, z = g.yaw[k], g.center[k, 2]
    o, j = np.array([np.cos(yaw), np.sin(yaw), 0]), np.array([-np.sin(yaw), np.cos(yaw), 0])
    quat = f"{np.cos(yaw / 2)} 0 0 {np.sin(yaw / 2)}"
    zc = z - c.finger_tip_below + c.finger_length / 2
    xml = ""
    for s in (-1, 1):
        p = g.center[k] + s * o * (c.gripper_max_opening / 2 + c.finger_thickness / 2)
        p[2] = zc
        xml += (f'<geom name="finger{s}" type="box" pos="{p[0]} {p[1]} {p[2]}" quat="{quat}" '
                f'size="{c.finger_thickness / 2} {g.jaw[k] / 2} {c.finger_length / 2}" material="table_mat"/>')
    return mujoco.MjModel.from_xml_string(mjcf.scene_mjcf(sc, extra_worldbody=xml)), o, j


def test_grasps_are_antipodal_within_opening_and_collision_free():
    n_checked = 0
    for i in range(10):
        sc = _scene(i)
        g = grasps.grasp_candidates(sc)
        if len(g) == 0:
            continue
        assert np.all(g.opening <= sc.config.gripper_max_opening - sc.config.opening_margin + 1e-9)
        assert np.all((g.yaw >= -np.pi / 2) & (g.yaw < np.pi / 2))
        assert np.all(g.center[:, 2] - sc.config.finger_tip_below > wconfig.TABLE_TOP_Z)
        np.testing.assert_allclose(g.height, sc.heights[g.obj])
        for k in np.random.default_rng(i).choice(len(g), min(4, len(g)), replace=False):
            m, o, _ = _finger_model(sc, g, k)
            d = mujoco.MjData(m)
            mujoco.mj_forward(m, d)
            fingers = {m.geom("finger-1").id, m.geom("finger1").id}
            hits = [d.contact[q] for q in range(d.ncon) if {d.contact[q].geom1, d.contact[q].geom2} & fingers]
            assert all(h.dist > 0 for h in hits), f"scene {i} grasp {k}: open finger hits a geom"
            # antipodal: the object spans the opening along the closing line at grasp height
            obj = sc.objects[g.obj[k]]
            pts = np.concatenate([geometry.part_points(p, 0.002) for p in obj.parts])
            world = pts @ geometry.quat_to_mat(obj.quat).T + np.asarray(obj.pos)
            rel = world - g.center[k]
            # (between the open fingers only: a concave object may reach the line beyond them)
            near = ((np.abs(rel @ np.array([-o[1], o[0], 0])) < 0.003) & (np.abs(rel[:, 2]) < 0.003)
                    & (np.abs(rel @ o) <= sc.config.gripper_max_opening / 2))
            span = rel[near] @ o
            assert near.any() and span.max() - span.min() <= g.opening[k] + 0.005
            n_checked += 1
    assert n_checked >= 10


def test_oversized_objects_get_no_grasps():
    cfg = wconfig.SceneConfig(min_objects=1, max_objects=1, kinds=("box",), half_size=(0.05, 0.06))
    for s in range(5):
        assert len(grasps.grasp_candidates(scenes.sample_scene(np.random.default_rng(s), cfg))) == 0


def test_camera_projection_matches_mujoco_rays():
    intr = camera.CameraIntrinsics(32, 24, 50.0)
    dirs = camera.ray_directions_camera(intr)
    assert dirs.shape == (24, 32, 3) and np.allclose(np.linalg.norm(dirs, axis=-1), 1)
    pos, rot = camera.topdown_camera((0.01, -0.02, 0.6), yaw=0.4)
    pts = pos + 0.5 * (dirs.reshape(-1, 3) @ rot.T)  # points half a metre along each ray
    row, col, depth = camera.project_points(pts, pos, rot, intr)
    rr, cc = np.meshgrid(np.arange(24), np.arange(32), indexing="ij")
    np.testing.assert_allclose(row, rr.ravel(), atol=1e-4)
    np.testing.assert_allclose(col, cc.ravel(), atol=1e-4)
    np.testing.assert_allclose(camera.depth_from_ranges(np.full((24, 32), 0.5), dirs).ravel(), depth, atol=1e-6)
    # a camera in MuJoCo with this pose sees world +x to the right after undoing the yaw
    xml = (f'<mujoco><worldbody><camera name="c" pos="0 0 1" xyaxes="{camera.mujoco_xyaxes(rot)}" '
           f'fovy="50"/></worldbody></mujoco>')
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.cam_xmat[0].reshape(3, 3), rot, atol=1e-6)
