"""Eye-in-hand camera and network-in-the-loop tests (issue 6 §7): depth vs mj_multiRay, runs."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import hrg_jax.models as models
from hrg_jax.world import camera as hcam
from sim import camera as cam
from sim import controller as C
from sim import env as E
from sim import rollout as R

SIZE = 32


def _scene(num_objects: int = 4) -> tuple[mujoco.MjModel, mujoco.MjData, E.SimConfig]:
    # a box, a lying capsule, a sphere...: every primitive mjx.ray must see like mj_multiRay
    cfg = E.SimConfig(num_objects=num_objects, kinds=("box", "capsule_lying", "sphere", "T"))
    m = E.build_model(cfg, E.env_scenes(3, 1, cfg)[0])
    d = mujoco.MjData(m)
    params = jax.tree_util.tree_map(lambda x: x[0], E.params_from_scenes(3, 1, cfg))
    qadr = E.object_index(m, cfg).qadr
    d.qpos[:] = np.asarray(E.initial_qpos(m.nq, jnp.asarray(C.start_pose(0.3)), params, qadr))
    mujoco.mj_forward(m, d)
    return m, d, cfg


def test_depth_matches_native_multiray() -> None:
    """mjx.ray depth over the pixels equals native mj_multiRay depth, objects visible."""
    m, d, _ = _scene()
    intr = cam.intrinsics(SIZE)
    cid = m.camera(cam.CAMERA).id
    native = cam.depth_native(m, d, cid, intr)
    ours = jax.jit(cam.depth_mjx, static_argnums=(2, 3))(mjx.put_model(m), mjx.put_data(m, d), cid, intr)
    np.testing.assert_allclose(np.asarray(ours), native, atol=1e-4)
    assert native.min() > 0.1 and native.max() - native.min() > 0.02  # objects stand out
    # a pixel's back-projection lands on the table or an object top (z >= 0)
    r, c = np.unravel_index(np.argmax(native), native.shape)
    p = cam.pixel_to_world(jnp.float32(r), jnp.float32(c), jnp.float32(native[r, c]),
                           jnp.asarray(d.cam_xpos[cid]), jnp.asarray(d.cam_xmat[cid].reshape(3, 3)), intr)
    assert abs(float(p[2])) < 1e-3


def test_plan_from_rect_round_trip() -> None:
    """A projected world grasp decodes back to its world centre, yaw and opening."""
    intr = cam.intrinsics(64)
    cam_pos, cam_rot = hcam.topdown_camera((0.01, -0.02, 0.4), yaw=0.3)
    centre = np.array([0.03, 0.01, 0.05])
    psi, opening = 0.7, 0.05
    tip = centre + 0.5 * opening * np.array([np.cos(psi), np.sin(psi), 0])
    row, col, z = hcam.project_points(np.stack([centre, tip]), cam_pos, cam_rot, intr)
    angle = np.arctan2(-(row[1] - row[0]), col[1] - col[0])  # CONTRACTS: (d_row, d_col) = (-sin, cos)
    length = 2 * np.hypot(row[1] - row[0], col[1] - col[0])
    depth = jnp.full((64, 64), z[0], jnp.float32)
    rect = jnp.array([row[0], col[0], angle, length, length / 2], jnp.float32)
    plan = cam.plan_from_rect(rect, jnp.float32(0.9), jnp.bool_(True), depth, jnp.asarray(cam_pos),
                              jnp.asarray(cam_rot), intr)
    np.testing.assert_allclose(np.asarray(plan.xyz[:2]), centre[:2], atol=3e-3)  # pixel rounding
    assert abs(float(plan.xyz[2]) - (centre[2] - C.GRASP_DEPTH)) < 1e-3
    assert abs(float(C.nearest_psi(plan.psi, jnp.float32(psi))) - psi) < 1e-3
    assert abs(float(plan.opening) - opening) < 1e-3 and bool(plan.valid)
    # "middle": the same plan, closed at half the 5 cm top's height (2.5 cm below it)
    mid = cam.plan_from_rect(rect, jnp.float32(0.9), jnp.bool_(True), depth, jnp.asarray(cam_pos),
                             jnp.asarray(cam_rot), intr, "middle")
    np.testing.assert_array_equal(np.asarray(mid.xyz[:2]), np.asarray(plan.xyz[:2]))
    assert abs(float(mid.xyz[2]) - centre[2] / 2) < 1e-3
    # "round" on this flat top closes as "top"; on a dome of 3 cm radius at the same centre, as "middle"
    flat = cam.plan_from_rect(rect, jnp.float32(0.9), jnp.bool_(True), depth, jnp.asarray(cam_pos),
                              jnp.asarray(cam_rot), intr, "round")
    assert abs(float(flat.xyz[2]) - float(plan.xyz[2])) < 1e-6
    rows, cols = np.mgrid[0:64, 0:64]
    rays = np.stack([(cols + 0.5 - intr.cx) / intr.fx, -(rows + 0.5 - intr.cy) / intr.fy], -1)
    off = np.linalg.norm((rays - rays[round(row[0]), round(col[0])]) * z[0], axis=-1)  # m from the centre pixel
    dome = z[0] + 0.03 - np.sqrt(np.maximum(0.03 ** 2 - off ** 2, 0.0))
    rnd = cam.plan_from_rect(rect, jnp.float32(0.9), jnp.bool_(True), jnp.asarray(dome, jnp.float32),
                             jnp.asarray(cam_pos), jnp.asarray(cam_rot), intr, "round")
    assert abs(float(rnd.xyz[2]) - float(mid.xyz[2])) < 2e-3
    is_round = lambda d: bool(cam.top_is_round(rect[0], rect[1], rect[2], jnp.asarray(d, jnp.float32),
                                               jnp.asarray(cam_pos), jnp.asarray(cam_rot), intr))
    assert is_round(dome) and not is_round(depth)
    off_apex = np.roll(dome, 1, axis=1)  # the grasp centre a pixel (6 mm) beside the apex
    assert is_round(off_apex)
    edge = np.where(cols > col[0] + 2, z[0] + 0.05, z[0])  # a flat top cut off beside the centre
    assert not is_round(edge)


def test_grasp_height_rules() -> None:
    """'top': 2 cm below any top; 'middle': half the height, 2-3.5 cm below the top; 'round' the
    middle where the top is round, else 'top'; all keep the pads off the table; an unknown rule
    is refused before any trace."""
    tops = jnp.array([0.015, 0.03, 0.066, 0.07, 0.24])
    np.testing.assert_allclose(np.asarray(C.grasp_height(tops, "top")),
                               [C.MIN_TCP_Z, C.MIN_TCP_Z, 0.046, 0.05, 0.22], atol=1e-6)
    np.testing.assert_allclose(np.asarray(C.grasp_height(tops, "middle")),
                               [C.MIN_TCP_Z, C.MIN_TCP_Z, 0.033, 0.035, 0.205], atol=1e-6)
    rounded = jnp.array([True, False, True, False, True])
    np.testing.assert_allclose(np.asarray(C.grasp_height(tops, "round", rounded)),
                               [C.MIN_TCP_Z, C.MIN_TCP_Z, 0.033, 0.05, 0.205], atol=1e-6)
    from sim import sweep
    assert sweep.GRASP_HEIGHTS == C.GRASP_HEIGHTS  # the command line's choices, kept jax-free there
    with pytest.raises(ValueError, match="middle"):
        cam.network_perception(models.get("hrgnet_tiny", input_channels=1), cam.intrinsics(SIZE), 0, 1,
                               grasp_height="equator")


def test_closed_loop_with_untrained_model_runs() -> None:
    """The closed loop (follow) and the entropy rule run under jit with an untrained tiny HRG-Net."""
    cfg = E.SimConfig(views=2, steps_per_view=2, descend_steps=3, close_steps=2, lift_steps=2,
                      hold_steps=2)
    mj = E.build_model(cfg)
    idx = E.object_index(mj, cfg)
    m = mjx.put_model(mj)
    module = models.get("hrgnet_tiny", input_channels=1)
    variables = module.init(jax.random.key(0), jnp.zeros((1, SIZE, SIZE, 1)), train=False)
    params = E.params_from_scenes(0, 2, cfg)
    mb, in_axes = E.batch_model(m, params, idx)
    intr = cam.intrinsics(SIZE)
    perception = cam.network_perception(module, intr, mj.camera(cam.CAMERA).id, int(idx.bodies[0]))
    fn = R.make_rollout(cfg, idx.qadr, perception, in_axes)
    out = jax.device_get(fn(mb, params, jnp.asarray(C.start_pose(cfg.start_height)), variables))
    assert out["success"].shape == (2,) and not out["failed"].any()
    assert np.all(np.isfinite(out["grasp_xyz"])) and out["view_xyz"].shape == (2, 2, 3)
    # entropy rule: same plan, a finite look point on the table
    ent = cam.network_perception(module, intr, 0, 0, viewpoint="entropy")
    d = mujoco.MjData(mj)
    mujoco.mj_forward(mj, d)
    obs = (jnp.full((SIZE, SIZE), 0.5), jnp.asarray(d.cam_xpos[0]), jnp.asarray(d.cam_xmat[0].reshape(3, 3)))
    plan, look = jax.jit(ent.plan)(obs, None, variables)
    assert look.shape == (2,) and np.all(np.isfinite(np.asarray(look)))


def test_network_perception_averages_the_models_symmetry_group() -> None:
    """tta (model.json's test-time symmetry) reaches the simulator's network: a d4 plan runs
    under jit, differs from the plain one on a real view, and keys its own exported program; an
    unknown group is refused before any trace."""
    m, d, _ = _scene()
    intr = cam.intrinsics(SIZE)
    cid = m.camera(cam.CAMERA).id
    module = models.get("hrgnet_tiny", input_channels=1)
    variables = module.init(jax.random.key(1), jnp.zeros((1, SIZE, SIZE, 1)), train=False)
    obs = (jnp.asarray(cam.depth_native(m, d, cid, intr)), jnp.asarray(d.cam_xpos[cid]),
           jnp.asarray(d.cam_xmat[cid].reshape(3, 3)))
    # threshold -1: the untrained heads give Q maps just below 0
    plain, d4 = (cam.network_perception(module, intr, cid, 0, threshold=-1.0, tta=g) for g in ("none", "d4"))
    assert plain.key != d4.key and "tta=d4" in d4.key
    p0, _ = jax.jit(plain.plan)(obs, None, variables)
    p1, _ = jax.jit(d4.plan)(obs, None, variables)
    assert np.all(np.isfinite(np.asarray(p1.xyz))) and float(p0.quality) != float(p1.quality)
    with pytest.raises(ValueError, match="d8"):
        cam.network_perception(module, intr, cid, 0, tta="d8")


def test_seen_span_centres_the_grasp_on_what_the_fingers_close_on() -> None:
    """A 3 cm strip of a 4 cm tall top, the network's grasp 1 cm off its middle along the opening:
    the plan moves to the strip's middle with the strip's width as its opening; a grasp on the
    bare table keeps its plan; a strip wider than the open hand keeps the centre and gets an
    opening the hand cannot span (so the fit of --candidates rejects it)."""
    size = 96
    intr = cam.intrinsics(size)
    cam_pos, cam_rot = hcam.topdown_camera((0.0, 0.0, 0.3), yaw=0.0)  # columns grow with world +x
    cam_pos, cam_rot = jnp.asarray(cam_pos), jnp.asarray(cam_rot)
    rows, cols = np.mgrid[0:size, 0:size]
    x = (cols + 0.5 - intr.cx) / intr.fx * 0.26  # world x of each pixel on a top 26 cm below the camera

    def plan_on(strip_lo: float, strip_hi: float, centre_x: float) -> tuple[C.Plan, C.Plan]:
        depth = jnp.asarray(np.where((x >= strip_lo) & (x <= strip_hi), 0.26, 0.30), jnp.float32)
        col = intr.cx - 0.5 + centre_x / 0.26 * intr.fx
        rect = jnp.array([size / 2, col, 0.0, 20.0, 10.0], jnp.float32)  # opening along world x
        plan = cam.plan_from_rect(rect, jnp.float32(0.9), jnp.bool_(True), depth, cam_pos, cam_rot, intr)
        return plan, cam.seen_span(plan, rect, depth, cam_pos, cam_rot, intr)

    px = 0.26 / intr.fx  # m a pixel on the top
    plan, span = plan_on(0.0, 0.03, 0.005)
    assert abs(float(span.xyz[0]) - 0.015) <= px and abs(float(span.opening) - 0.03) <= 1.5 * px
    np.testing.assert_array_equal(np.asarray(span.xyz[1:]), np.asarray(plan.xyz[1:]))  # z and y kept
    table, table_span = plan_on(0.02, 0.05, -0.02)  # centre on the table, 4 cm below the top's level
    assert float(table.xyz[2]) < 0.02
    np.testing.assert_array_equal(np.asarray(table_span.xyz), np.asarray(table.xyz))
    assert float(table_span.opening) == float(table.opening)
    wide, wide_span = plan_on(-0.06, 0.06, 0.0)
    np.testing.assert_array_equal(np.asarray(wide_span.xyz), np.asarray(wide.xyz))
    assert float(wide_span.opening) > C.HAND_OPENING


def test_fitting_plan_takes_the_strongest_that_fits_the_hand() -> None:
    """Of candidates strongest first, the first valid one within the open hand; none: the first."""
    def plans(openings: list[float], valid: list[bool]) -> C.Plan:
        k = len(openings)
        return C.Plan(jnp.arange(3 * k, dtype=jnp.float32).reshape(k, 3), jnp.zeros(k), jnp.asarray(openings),
                      jnp.linspace(0.9, 0.5, k), jnp.asarray(valid))

    pick = cam.fitting_plan(plans([0.12, 0.05, 0.03], [True, False, True]))
    assert float(pick.opening) == pytest.approx(0.03) and float(pick.xyz[0]) == 6.0
    none = cam.fitting_plan(plans([0.12, 0.09], [True, True]))
    assert float(none.opening) == pytest.approx(0.12) and float(none.xyz[0]) == 0.0
    with pytest.raises(ValueError, match="candidates"):
        cam.network_perception(models.get("hrgnet_tiny", input_channels=1), intr=cam.intrinsics(SIZE), cam=0,
                               body=1, candidates=0)
