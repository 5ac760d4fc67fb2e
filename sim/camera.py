"""Eye-in-hand depth camera (mjx.ray over pixels) and network perception -> world grasp plans.

Perception runs the deployable predictor's core (hrg_jax.predict.core: one preprocessing, one
decoder), so what the simulator measures is what a robot would run on the same depth image.
"""
from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from hrg_jax.world import camera as hcam
from hrg_jax import grasp as hgrasp
from hrg_jax.predict import core as pcore
from hrg_jax.tta import check_group, symmetric_forward
from sim import controller as C
from sim import robot
from sim.perception import Perception

# The robot's geoms (group ROBOT_GROUP) are invisible to the depth camera, as the dataset's
# scenes have no robot in view; the table plane and objects are group 0.
GEOMGROUP = tuple(0 if g == robot.ROBOT_GROUP else 1 for g in range(6))
CAMERA = "wrist"


def intrinsics(size: int) -> hcam.CameraIntrinsics:
    """Square wrist-camera intrinsics shared with the dataset generator (fovy 58 deg)."""
    return hcam.CameraIntrinsics(size, size, hcam.DEFAULT_FOVY_DEG)


def depth_mjx(m: mjx.Model, d: mjx.Data, cam: int, intr: hcam.CameraIntrinsics) -> jax.Array:
    """z-depth image [H, W] (m) by mjx.ray vmapped over the pixels; misses -> 0."""
    dirs_cam = jnp.asarray(hcam.ray_directions_camera(intr), jnp.float32)
    vecs = dirs_cam.reshape(-1, 3) @ d.cam_xmat[cam].T
    dist, _ = jax.vmap(lambda v: mjx.ray(m, d, d.cam_xpos[cam], v, GEOMGROUP))(vecs)
    return hcam.depth_from_ranges(dist.reshape(intr.height, intr.width), dirs_cam, xp=jnp)


def depth_native(m: mujoco.MjModel, d: mujoco.MjData, cam: int, intr: hcam.CameraIntrinsics) -> np.ndarray:
    """The same z-depth image with native mj_multiRay (for sim.native and the cross-check)."""
    dirs_cam = hcam.ray_directions_camera(intr).astype(np.float64)
    vecs = dirs_cam.reshape(-1, 3) @ d.cam_xmat[cam].reshape(3, 3).T
    n = vecs.shape[0]
    geomid, dist = np.zeros(n, np.int32), np.zeros(n)
    group = np.asarray(GEOMGROUP, np.uint8)
    mujoco.mj_multiRay(m, d, d.cam_xpos[cam].copy(), vecs.ravel(), group, 1, -1, geomid, dist,
                       None, n, 50.0)
    return hcam.depth_from_ranges(dist.reshape(intr.height, intr.width), dirs_cam).astype(np.float32)


def sim_protocol(size: int, level: bool = False) -> pcore.Protocol:
    """The camera's whole square image at its own resolution, depth input: no resize;
    ``level``: the table's plane removed, for models trained so (model.json "level_depth")."""
    return pcore.Protocol("d", int(size), None, "sim", bool(level))


def network_input(depth: jax.Array, level: bool = False) -> jax.Array:
    """[H, W] z-depth -> [H, W, 1] input, by the predictor's preprocessing (docs/FACTS.md §4)."""
    return pcore.network_input(depth, None, sim_protocol(depth.shape[0], level))


def pixel_to_world(row: jax.Array, col: jax.Array, z: jax.Array, cam_pos: jax.Array,
                   cam_mat: jax.Array, intr: hcam.CameraIntrinsics) -> jax.Array:
    """World point of pixel (row, col) at z-depth z (inverse of hrg_jax.world.camera.project_points)."""
    x = (col + 0.5 - intr.cx) / intr.fx * z
    y = -(row + 0.5 - intr.cy) / intr.fy * z
    return cam_pos + cam_mat @ jnp.stack([x, y, -z])


def top_is_round(row: jax.Array, col: jax.Array, angle: jax.Array, depth: jax.Array, cam_pos: jax.Array,
                 cam_mat: jax.Array, intr: hcam.CameraIntrinsics) -> jax.Array:
    """Whether the surface seen at pixel (row, col) curves down along the opening direction
    ``angle`` at least as a sphere of controller.ROUND_RADIUS: the second difference of its
    height over points about ROUND_PROBE (m) to either side (whole pixels), wherever the centre
    sits on the dome; a step of more than ROUND_MAX_STEP to either side is an edge, not a curve
    (a box grasped by its edge), and a flat top has none. The probe's pixels assume the
    eye-in-hand camera looks straight down (its height above the centre is the distance)."""
    def seen(r: jax.Array, c: jax.Array) -> jax.Array:
        ri = jnp.clip(jnp.round(r).astype(jnp.int32), 0, intr.height - 1)
        ci = jnp.clip(jnp.round(c).astype(jnp.int32), 0, intr.width - 1)
        return pixel_to_world(ri.astype(jnp.float32), ci.astype(jnp.float32), depth[ri, ci], cam_pos, cam_mat, intr)

    centre = seen(row, col)
    k = jnp.maximum(C.ROUND_PROBE * intr.fx / jnp.maximum(cam_pos[2] - centre[2], 1e-6), 1.0)  # px
    # CONTRACTS: the opening on the image is (d_row, d_col) = (-sin a, cos a)
    sides = [seen(row - s * k * jnp.sin(angle), col + s * k * jnp.cos(angle)) for s in (-1.0, 1.0)]
    d2 = sum(jnp.sum((p[:2] - centre[:2]) ** 2) for p in sides) / 2
    bend = sides[0][2] + sides[1][2] - 2 * centre[2]  # a sphere of radius R: about -d2 / R
    smooth = jnp.all(jnp.abs(jnp.stack([p[2] for p in sides]) - centre[2]) <= C.ROUND_MAX_STEP)
    return smooth & (bend <= -d2 / C.ROUND_RADIUS)


def plan_from_rect(rect: jax.Array, score: jax.Array, valid: jax.Array, depth: jax.Array,
                   cam_pos: jax.Array, cam_mat: jax.Array, intr: hcam.CameraIntrinsics,
                   grasp_height: str = "top") -> C.Plan:
    """Rectangle (row, col, angle, length_px, width_px) + depth -> world-frame grasp plan, its
    height by controller.grasp_height's rule from the top seen at the grasp centre."""
    row, col, angle, length = rect[0], rect[1], rect[2], rect[3]
    r = jnp.clip(row.astype(jnp.int32), 0, intr.height - 1)
    c = jnp.clip(col.astype(jnp.int32), 0, intr.width - 1)
    z = depth[r, c]
    top = pixel_to_world(row, col, z, cam_pos, cam_mat, intr)
    # CONTRACTS: opening direction on the image (d_row, d_col) = (-sin a, cos a), i.e. camera
    # (x, y) = (cos a, sin a); its world yaw is the finger opening yaw psi
    v = cam_mat @ jnp.stack([jnp.cos(angle), jnp.sin(angle), 0.0])
    psi = jnp.arctan2(v[1], v[0])
    opening = length * z / intr.fx
    rounded = top_is_round(row, col, angle, depth, cam_pos, cam_mat, intr) if grasp_height == "round" else False
    xyz = top.at[2].set(C.grasp_height(top[2], grasp_height, rounded))
    ok = valid & (z > 0) & jnp.all(jnp.isfinite(xyz))
    return C.Plan(xyz, psi, opening, jnp.where(ok, score, -1.0), ok)


def seen_span(plan: C.Plan, rect: jax.Array, depth: jax.Array, cam_pos: jax.Array, cam_mat: jax.Array,
              intr: hcam.CameraIntrinsics) -> C.Plan:
    """``plan`` (from ``rect``) centred on what its fingers would close on: along the opening line
    through the grasp centre, the run of pixels whose seen surface stands above the pads' lowest
    point (controller.PAD_BELOW under the planned TCP) and holds the centre; the plan's centre
    moves to that run's middle and its opening becomes the run's width. A centre on nothing
    raised keeps the plan; a run wider than the open hand (controller.HAND_OPENING) keeps its
    centre and gets an opening wider than the hand (the fingers cannot pass it)."""
    row, col, angle = rect[0], rect[1], rect[2]
    r0 = jnp.clip(row.astype(jnp.int32), 0, intr.height - 1)
    c0 = jnp.clip(col.astype(jnp.int32), 0, intr.width - 1)
    z0 = depth[r0, c0]
    metre_px = jnp.maximum(z0, 1e-6) / intr.fx  # m a pixel at the seen top
    n = C.SPAN_SAMPLES
    half_px = C.HAND_OPENING / metre_px  # a whole hand to either side: a run off the centre still fits
    offs = jnp.linspace(-1.0, 1.0, 2 * n + 1) * half_px  # px along the opening, centre at index n
    rows, cols = row - offs * jnp.sin(angle), col + offs * jnp.cos(angle)  # CONTRACTS: (-sin a, cos a)
    ri = jnp.clip(jnp.round(rows).astype(jnp.int32), 0, intr.height - 1)
    ci = jnp.clip(jnp.round(cols).astype(jnp.int32), 0, intr.width - 1)
    zs = depth[ri, ci]
    inside = (rows >= 0) & (rows <= intr.height - 1) & (cols >= 0) & (cols <= intr.width - 1)
    height = jax.vmap(lambda r, c, z: pixel_to_world(r, c, z, cam_pos, cam_mat, intr)[2])(
        ri.astype(jnp.float32), ci.astype(jnp.float32), zs)
    raised = inside & (zs > 0) & (height > plan.xyz[2] - C.PAD_BELOW)
    right = jnp.sum(jnp.cumprod(raised[n:].astype(jnp.int32)))  # the centre and the run after it
    left = jnp.sum(jnp.cumprod(raised[n::-1].astype(jnp.int32)))
    step = half_px / n
    width = (left + right - 1) * step * metre_px  # m: the run's samples, half a sample past each end
    too_wide = width > C.HAND_OPENING  # a run reaching either end of the samples is wider still
    shift = (right - left) / 2 * step
    centre = pixel_to_world(row - shift * jnp.sin(angle), col + shift * jnp.cos(angle), z0, cam_pos, cam_mat, intr)
    use = plan.valid & raised[n] & ~too_wide
    xyz = jnp.where(use, centre.at[2].set(plan.xyz[2]), plan.xyz)
    opening = jnp.where(use, width, plan.opening)
    opening = jnp.where(plan.valid & raised[n] & too_wide, jnp.maximum(opening, C.HAND_OPENING + metre_px), opening)
    return plan.replace(xyz=xyz, opening=opening)


def entropy_look(q: jax.Array, depth: jax.Array, cam_pos: jax.Array, cam_mat: jax.Array,
                 intr: hcam.CameraIntrinsics) -> jax.Array:
    """--viewpoint entropy: world xy of the Q map's low-entropy, high-quality centroid (the
    active-perception rule of Multi-View Picking, simplified: no information-gain raycasting)."""
    p = jnp.clip(hgrasp.gaussian_blur(q, hgrasp.Q_SIGMA), 1e-4, 1 - 1e-4)
    ent = -(p * jnp.log(p) + (1 - p) * jnp.log(1 - p)) / jnp.log(2.0)
    w = p * (1.0 - ent)
    w = w / jnp.maximum(jnp.sum(w), 1e-9)
    rows, cols = jnp.meshgrid(jnp.arange(intr.height), jnp.arange(intr.width), indexing="ij")
    r, c = jnp.sum(w * rows), jnp.sum(w * cols)
    z = depth[jnp.clip(r.astype(jnp.int32), 0, intr.height - 1), jnp.clip(c.astype(jnp.int32), 0, intr.width - 1)]
    return pixel_to_world(r, c, z, cam_pos, cam_mat, intr)[:2]


def network_perception(module: nn.Module, intr: hcam.CameraIntrinsics, cam: int, body: int, *,
                       viewpoint: str = "follow", decoding: hgrasp.Decoding = hgrasp.Decoding(),
                       min_distance: int = hgrasp.MIN_DISTANCE,
                       threshold: float = hgrasp.THRESHOLD, level_depth: bool = False,
                       grasp_height: str = "top", tta: str = "none", candidates: int = 1,
                       span: bool = False) -> Perception:
    """Depth by mjx.ray -> preprocess -> module.apply(net_vars) -> decode -> world plan;
    ``level_depth`` and ``tta`` (hrg_jax.tta's symmetry group the maps are averaged over) as the
    model was trained (its model.json records); the grasp's height by controller.grasp_height's
    ``grasp_height`` rule; ``candidates`` > 1: of that many strongest peaks, the strongest whose
    opening fits the hand (fitting_plan), not the strongest alone; ``span``: each plan centred on
    the seen run its fingers close on, its opening that run's width (seen_span), before the fit."""
    if viewpoint not in ("follow", "entropy"):
        raise ValueError(f"viewpoint must be 'follow' or 'entropy', got {viewpoint!r}")
    C.check_grasp_height(grasp_height)  # here, not inside a trace
    if int(candidates) < 1:
        raise ValueError(f"candidates must be >= 1, got {candidates}")
    check_group(tta)
    min_distance = pcore.min_distance_for(intr.height, min_distance)  # the predictor's rule
    protocol = sim_protocol(intr.height, level_depth)

    def observe(m: mjx.Model, d: mjx.Data) -> tuple[jax.Array, jax.Array, jax.Array]:
        return depth_mjx(m, d, cam, intr), d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3)

    def maps_of(depth: jax.Array, net_vars: Any) -> dict[str, jax.Array]:
        out = symmetric_forward(lambda x: module.apply(net_vars, x, train=False),
                                network_input(depth, level_depth)[None], tta)
        return {k: out[k][0] for k in ("pos", "cos", "sin", "width")}

    def plan(obs: tuple, params: Any, net_vars: Any) -> tuple[C.Plan, jax.Array]:
        depth, cam_pos, cam_mat = obs
        maps = maps_of(depth, net_vars)
        dec = pcore.decode(maps, depth.shape, protocol, top_k=candidates, min_distance=min_distance,
                           threshold=threshold, decoding=decoding)  # the predictor's decoder
        def one(rect: jax.Array, score: jax.Array, valid: jax.Array) -> C.Plan:
            p = plan_from_rect(rect, score, valid, depth, cam_pos, cam_mat, intr, grasp_height)
            return seen_span(p, rect, depth, cam_pos, cam_mat, intr) if span else p

        if candidates == 1:
            p = one(dec.rects[0], dec.scores[0], dec.valid[0])
        else:
            p = fitting_plan(jax.vmap(one)(dec.rects, dec.scores, dec.valid))
        look = p.xyz[:2]
        if viewpoint == "entropy":
            look = entropy_look(maps["pos"], depth, cam_pos, cam_mat, intr)
        return p, look

    key = (f"network {module!r} intr={intr} cam={cam} body={body} viewpoint={viewpoint} "
           f"width_scale={decoding.width_scale} min_distance={min_distance} threshold={threshold}"
           + ("" if decoding.jaw_ratio == hgrasp.JAW_RATIO else f" jaw_ratio={decoding.jaw_ratio}")
           + ("" if decoding.angle_power == hgrasp.ANGLE_POWER else f" angle_power={decoding.angle_power}")
           + (" level_depth" if level_depth else "") + ("" if grasp_height == "top" else f" grasp_height={grasp_height}")
           + ("" if tta == "none" else f" tta={tta}") + ("" if candidates == 1 else f" candidates={candidates}")
           + (" span" if span else ""))
    return Perception(observe, plan, body, "network", key, maps=maps_of)


def fitting_plan(plans: C.Plan) -> C.Plan:
    """Of candidate plans [K] (strongest first), the strongest valid one whose opening fits the
    open hand (controller.HAND_OPENING); where none fits, the strongest."""
    fits = plans.valid & (plans.opening <= C.HAND_OPENING)
    k = jnp.where(jnp.any(fits), jnp.argmax(fits), 0)
    return jax.tree_util.tree_map(lambda x: x[k], plans)
