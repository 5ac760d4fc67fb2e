"""Built-in synthetic grasp data: the scene world's scenes rendered by MuJoCo, written as Jacquard.

Each image i comes from ``np.random.default_rng([seed, i])``: a scene (hrg_jax.world, the
generator the simulator uses too), a top-down camera at a random height (near and far views,
the paper's key scenario), depth by ``mujoco.mj_multiRay`` (z-depth, no GL needed), RGB by
MuJoCo's offscreen renderer when a GL backend works (else ray-cast shading), a mask and the
scene's antipodal grasps projected to rectangles.

CLI: ``python -m hrg_jax.data.synthetic --out DIR --num N --seed S [--size 224]``.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported; ignored if already set

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from hrg_jax.world import camera, mjcf, scenes  # noqa: E402
from hrg_jax.world.scene_config import TABLE_TOP_Z, SceneConfig, kinds_from_spec  # noqa: E402
from hrg_jax.world.antipodal import GraspSet, grasp_candidates  # noqa: E402
from hrg_jax.data.jacquard import write_sample  # noqa: E402
from hrg_jax.data.sensor import SensorConfig, sensor_depth  # noqa: E402
from hrg_jax.runtime import configure_xla  # noqa: E402

log = logging.getLogger("hrg_jax.data.synthetic")
FORMAT_VERSION = 2  # 2: tilted cameras, sensor model, camera.json per view


@dataclass(frozen=True)
class RenderConfig:
    """Camera, scene-dressing and sensor ranges of the synthetic images (docs/DATA.md).

    Each image draws a camera aimed at a point near the workspace centre from ``height`` m
    (distance along the optical axis), ``tilt_deg`` off the vertical towards a random side,
    rolled at random about its axis, with a vertical field of view in ``fovy_deg``: real
    datasets look at the table obliquely (Jacquard, Cornell), so the table is a depth slope.
    The table's size varies so that its edge and the floor below show in some views.
    """

    size: int = 224
    fovy_deg: tuple[float, float] = (45.0, 70.0)
    height: tuple[float, float] = (0.35, 1.0)   # camera distance to its target (m): near and far
    # Instead of ``height``: metres per pixel at the target (m), the distance then follows from
    # the drawn field of view, so narrow and wide lenses see objects at the same pixel sizes
    # (a narrow one from farther: the nearly linear table slope of a window of a real frame).
    scale: tuple[float, float] | None = None
    tilt_deg: tuple[float, float] = (0.0, 60.0)  # Jacquard's views are near vertical, Cornell's ~55 deg
    xy_offset: float = 0.03
    max_oblique_deg: float = 65.0     # labels seen more obliquely than this are dropped
    # Real labels span the open fingers, wider than the object between the contacts (Cornell's
    # openings are ~1.5 cm wider than the objects they cross): each side gets this margin (m).
    label_margin: float = 0.008
    table_half: tuple[float, float] = (0.25, 0.8)
    floor_below: float = 0.7          # the floor under the table (m)
    rgb: str = "auto"                 # "auto" (GL renderer if it works), "gl", "raycast", "none"
    sensor: SensorConfig = SensorConfig()  # the noisy depth (written as the "stereo" depth)


_GL_OK: bool | None = None


def _gl_render(model: mujoco.MjModel, data: mujoco.MjData, size: int) -> np.ndarray | None:
    """RGB from MuJoCo's offscreen renderer, or None when no GL backend works here."""
    global _GL_OK
    if _GL_OK is False:
        return None
    try:
        with mujoco.Renderer(model, size, size) as r:
            r.update_scene(data, camera="hrg_cam")
            img = r.render().copy()
    except Exception as e:  # no display, no EGL/OSMesa: fall back to ray-cast shading
        if _GL_OK is None:
            log.warning("MuJoCo offscreen renderer unavailable (MUJOCO_GL=%s: %s); RGB is ray-cast "
                        "shading instead", os.environ.get("MUJOCO_GL"), e)
        _GL_OK = False
        return None
    if _GL_OK is None:
        log.info("RGB rendered by MuJoCo's offscreen renderer (MUJOCO_GL=%s)", os.environ.get("MUJOCO_GL"))
    _GL_OK = True
    return img


def _raycast_rgb(model: mujoco.MjModel, geomid: np.ndarray, normal: np.ndarray, light: np.ndarray,
                 texture: np.ndarray) -> np.ndarray:
    """RGB from each ray's geom colour with Lambert shading and a surface texture factor."""
    rgba = np.where((model.geom_matid >= 0)[:, None], model.mat_rgba[model.geom_matid], model.geom_rgba)
    col = np.where((geomid >= 0)[..., None], rgba[np.maximum(geomid, 0), :3], 0.0)
    shade = 0.35 + 0.65 * np.clip(np.abs(normal @ light), 0, 1)
    return np.clip(col * (shade * texture)[..., None] * 255, 0, 255).astype(np.uint8)


def _texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """Smooth multiplicative texture in [0.9, 1.1] (paper, wood, cloth) for ray-cast RGB."""
    import cv2

    coarse = rng.normal(0.0, 1.0, (max(size // 8, 2),) * 2).astype(np.float32)
    fine = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC)
    return (1.0 + 0.1 * np.tanh(fine / 2)).astype(np.float32)


def sample_camera(rng: np.random.Generator, rc: RenderConfig) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(position, rotation camera->world, vertical fov in degrees, tilt in radians) of a view."""
    target = (*rng.uniform(-rc.xy_offset, rc.xy_offset, 2), TABLE_TOP_Z)
    distance = rng.uniform(*(rc.height if rc.scale is None else rc.scale))
    tilt = np.deg2rad(rng.uniform(*rc.tilt_deg))
    azimuth, roll = rng.uniform(-np.pi, np.pi, 2)
    fovy = float(rng.uniform(*rc.fovy_deg))
    if rc.scale is not None:  # the draw was metres per pixel: distance = scale * focal length (px)
        distance *= camera.CameraIntrinsics(rc.size, rc.size, fovy).fy
    pos, rot = camera.look_at_camera(target, distance, float(tilt), float(azimuth), float(roll))
    return pos, rot, fovy, float(tilt)


def render_sample(seed: int, index: int, rc: RenderConfig = RenderConfig(),
                  sc: SceneConfig = SceneConfig()) -> dict:
    """Render image ``index``: rgb, depth (z, m), sensor depth, mask, rects [G,5], camera, scene."""
    rng = np.random.default_rng([seed, index])
    scene = scenes.sample_scene(rng, sc)
    grasps = grasp_candidates(scene)
    cam_pos, cam_rot, fovy, tilt = sample_camera(rng, rc)
    half = float(rng.uniform(*rc.table_half))
    grey, tint = rng.uniform(0.3, 0.95), rng.uniform(-0.08, 0.08, 3)  # tables: white, grey, wood
    table_rgba = (*(float(v) for v in np.clip(grey + tint, 0, 1)), 1.0)
    floor_rgba = " ".join(f"{v:.3f}" for v in rng.uniform(0.1, 0.6, 3))
    dressed = scenes.Scene(scene.objects, dataclasses.replace(
        scene.config, table_half_size=(half, half, scene.config.table_half_size[2]), table_rgba=table_rgba))
    extra = (f'<camera name="hrg_cam" pos="{" ".join(f"{v:.6g}" for v in cam_pos)}" '
             f'xyaxes="{camera.mujoco_xyaxes(cam_rot)}" fovy="{fovy:.6g}"/>'
             f'<geom name="floor" type="plane" size="6 6 0.1" pos="0 0 {TABLE_TOP_Z - rc.floor_below:.6g}" '
             f'rgba="{floor_rgba} 1"/>')
    model = mujoco.MjModel.from_xml_string(mjcf.scene_mjcf(dressed, extra_worldbody=extra))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    intr = camera.CameraIntrinsics(rc.size, rc.size, fovy)
    dirs_cam = camera.ray_directions_camera(intr).astype(np.float64)
    dirs = dirs_cam.reshape(-1, 3) @ cam_rot.T
    n = dirs.shape[0]
    geomid, dist, normal = np.zeros(n, np.int32), np.zeros(n), np.zeros(n * 3)
    mujoco.mj_multiRay(model, data, cam_pos, dirs.ravel(), None, 1, -1, geomid, dist, normal, n, 50.0)
    hw = (rc.size, rc.size)
    depth = camera.depth_from_ranges(dist.reshape(hw), dirs_cam).astype(np.float32)
    geomid = geomid.reshape(hw)
    body = np.where(geomid >= 0, model.geom_bodyid[np.maximum(geomid, 0)], 0)
    obj_of_pixel = np.where(geomid >= 0, body - 1, -1)  # bodies: world (0), then obj0..objN-1
    light = np.array([*rng.uniform(-0.5, 0.5, 2), 1.0])
    light /= np.linalg.norm(light)
    texture = _texture(rng, rc.size)
    stereo = sensor_depth(depth, dist.reshape(hw), rng, rc.sensor)
    rgb = None
    if rc.rgb in ("auto", "gl"):
        rgb = _gl_render(model, data, rc.size)
        if rgb is None and rc.rgb == "gl":
            raise RuntimeError("MuJoCo offscreen rendering failed (set MUJOCO_GL=egl or osmesa)")
    if rgb is None and rc.rgb != "none":
        rgb = _raycast_rgb(model, geomid, normal.reshape(*hw, 3), light, texture)
    rects = project_grasps(grasps, cam_pos, cam_rot, intr, obj_of_pixel, rc.max_oblique_deg, rc.label_margin)
    # Intrinsics in pixel-index units (integer = pixel centre), as hrg_jax.predict takes them.
    cam = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx - 0.5, "cy": intr.cy - 0.5, "fovy_deg": fovy,
           "tilt_deg": float(np.rad2deg(tilt)), "position": cam_pos.tolist(), "rotation": cam_rot.tolist(),
           "m_per_px": float(np.linalg.norm(_target_of(cam_pos, cam_rot) - cam_pos)) / intr.fy}
    return {"rgb": rgb, "depth": depth, "stereo": stereo,
            "mask": np.where(obj_of_pixel >= 0, 255, 0).astype(np.uint8), "rects": rects,
            "scene": scene, "n_objects": len(scene.objects), "camera": cam}


def _target_of(cam_pos: np.ndarray, cam_rot: np.ndarray) -> np.ndarray:
    """Where the optical axis meets the table plane."""
    axis = -cam_rot[:, 2]
    return cam_pos + axis * (TABLE_TOP_Z - cam_pos[2]) / axis[2]


def project_grasps(g: GraspSet, cam_pos: np.ndarray, cam_rot: np.ndarray,
                   intr: camera.CameraIntrinsics, obj_of_pixel: np.ndarray,
                   max_oblique_deg: float = 90.0, margin: float = 0.0,
                   max_opening: float = SceneConfig.gripper_max_opening) -> np.ndarray:
    """Image rectangles [G,5] of the world grasps whose centre pixel sees their object.

    Each grasp is drawn where the camera sees it, on its object's top (height ``g.height``):
    centre, opening and jaw ends are projected with the camera model, so a tilted view gives
    foreshortened rectangles; grasps seen more than ``max_oblique_deg`` off their (vertical)
    approach axis are dropped. The rectangle spans the opening plus ``margin`` (m) on each side,
    capped at the gripper's maximum opening.
    """
    if len(g) == 0:
        return np.zeros((0, 5), np.float32)
    top = np.c_[g.center[:, :2], TABLE_TOP_Z + g.height]
    span = np.minimum(g.opening + 2 * margin, np.maximum(g.opening, max_opening))
    open_dir = np.c_[np.cos(g.yaw), np.sin(g.yaw), np.zeros(len(g))]
    jaw_dir = np.c_[-np.sin(g.yaw), np.cos(g.yaw), np.zeros(len(g))]
    row, col, z = camera.project_points(top, cam_pos, cam_rot, intr)
    ends = [camera.project_points(top + sign * half[:, None] * d, cam_pos, cam_rot, intr)
            for d, half in ((open_dir, span / 2), (jaw_dir, g.jaw / 2)) for sign in (1.0, -1.0)]
    d_open = np.stack([ends[0][0] - ends[1][0], ends[0][1] - ends[1][1]], 1)
    d_jaw = np.stack([ends[2][0] - ends[3][0], ends[2][1] - ends[3][1]], 1)
    angle = np.arctan2(-d_open[:, 0], d_open[:, 1])  # CONTRACTS: opening direction (-sin a, cos a)
    rects = np.stack([row, col, (angle + np.pi / 2) % np.pi - np.pi / 2,
                      np.linalg.norm(d_open, axis=1), np.linalg.norm(d_jaw, axis=1)], axis=1)
    view = top - cam_pos
    oblique = np.degrees(np.arccos(np.clip(-view[:, 2] / np.linalg.norm(view, axis=1), -1, 1)))
    ri, ci = np.round(row).astype(int), np.round(col).astype(int)
    inside = (ri >= 0) & (ri < intr.height) & (ci >= 0) & (ci < intr.width) & (z > 0)
    inside &= oblique <= max_oblique_deg
    visible = np.zeros(len(g), bool)
    visible[inside] = obj_of_pixel[ri[inside], ci[inside]] == g.obj[inside]
    return rects[visible].astype(np.float32)


def _write_one(args: tuple) -> tuple[int, int, str, float]:
    """Render and write image ``i`` (worker entry point): (objects, grasps, rgb backend, m/px)."""
    out, seed, i, rc, sc = args
    s = render_sample(seed, i, rc, sc)
    name = f"scene{i:06d}"
    if len(s["rects"]):  # a view with no graspable object is not a training sample
        folder = Path(out) / name
        write_sample(folder, f"0_{name}", s["rgb"], s["depth"], s["rects"], s["mask"], s["stereo"])
        (folder / f"0_{name}_camera.json").write_text(json.dumps(s["camera"]) + "\n")
    backend = "none" if s["rgb"] is None else ("gl" if _GL_OK else "raycast")
    return s["n_objects"], len(s["rects"]), backend, s["camera"]["m_per_px"]


def generate(out: str | Path, num: int, seed: int = 0, rc: RenderConfig = RenderConfig(),
             sc: SceneConfig = SceneConfig(), progress: bool = True,
             workers: int | None = None) -> Path:
    """Write ``num`` images in Jacquard format under ``out`` (one folder per scene).

    Image i depends only on (seed, i), so any worker count writes the same files.
    """
    import multiprocessing as mp

    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    workers = min(os.cpu_count() or 1, max(num // 8, 1)) if workers is None else workers
    jobs = [(str(out), seed, i, rc, sc) for i in range(num)]
    bar = dict(total=num, desc="synthetic images", disable=not progress, unit="img")
    if workers <= 1:
        results = [_write_one(j) for j in tqdm(jobs, **bar)]
    else:  # spawn: every worker gets its own MuJoCo/GL state, no forked JAX threads
        with mp.get_context("spawn").Pool(workers) as pool:
            results = list(tqdm(pool.imap(_write_one, jobs, chunksize=4), **bar))
    objs, grs, backends, scales = zip(*results) if results else ((), (), (), ())
    kept = [m for m, g in zip(scales, grs) if g]
    meta = {"format_version": FORMAT_VERSION, "num": num, "seed": seed, "render": render_settings(rc),
            "scene": scene_settings(sc), "rgb_backend": sorted(set(backends)),
            "mean_objects": float(np.mean(objs)) if objs else 0.0,
            "mean_grasps": float(np.mean(grs)) if grs else 0.0,
            "skipped_without_grasps": int(sum(g == 0 for g in grs)),
            # Metres per image pixel at the camera's target on the table: the pixel scale a model
            # trained on this set expects (hrg_jax.data.preprocess.matched_crop_size uses it).
            "m_per_px": {"median": float(np.median(kept)), "p10": float(np.percentile(kept, 10)),
                         "p90": float(np.percentile(kept, 90))} if kept else None}
    (out / "synthetic.json").write_text(json.dumps(meta, indent=1, default=list))
    return out


def render_settings(rc: RenderConfig) -> dict:
    """The render settings as saved and hashed; ``scale`` only when set, so sets made before it
    existed keep their cache key."""
    settings = asdict(rc)
    if settings["scale"] is None:
        del settings["scale"]
    return settings


def scene_settings(sc: SceneConfig) -> dict:
    """The scene settings as saved and hashed; ``max_height`` only when set, so sets made before
    it existed keep their cache key."""
    settings = asdict(sc)
    if not settings["max_height"]:
        del settings["max_height"]
    return settings


def cache_path(cache_dir: str | Path, num: int, seed: int = 0, rc: RenderConfig = RenderConfig(),
               sc: SceneConfig = SceneConfig()) -> Path:
    """Where the set with these settings is cached under ``cache_dir`` (made or not)."""
    settings = json.dumps([render_settings(rc), scene_settings(sc)], sort_keys=True, default=list)
    key = f"synthetic_n{num}_s{seed}_px{rc.size}_{hashlib.sha256(settings.encode()).hexdigest()[:8]}"
    return Path(cache_dir) / key


def ensure(cache_dir: str | Path, num: int, seed: int = 0, rc: RenderConfig = RenderConfig(),
           sc: SceneConfig = SceneConfig()) -> Path:
    """Path of a cached synthetic set with these settings, generating it first if absent."""
    path = cache_path(cache_dir, num, seed, rc, sc)
    meta = path / "synthetic.json"
    if meta.is_file():
        m = json.loads(meta.read_text())
        same = lambda saved, settings: saved == json.loads(json.dumps(settings, default=list))  # noqa: E731
        if (m.get("format_version") == FORMAT_VERSION and m.get("num") == num and m.get("seed") == seed
                and same(m.get("render"), render_settings(rc)) and same(m.get("scene"), scene_settings(sc))):
            return path
        log.warning("%s was made with other settings: generating it again", path)
    log.info("generating %d synthetic images into %s", num, path)
    return generate(path, num, seed, rc, sc)


def main(argv: list[str] | None = None) -> None:
    """CLI: write a synthetic dataset in Jacquard format."""
    configure_xla()  # before the first jax computation: this process's XLA flags (hrg_jax.runtime)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--num", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--max-objects", type=int, default=SceneConfig.max_objects)
    ap.add_argument("--rgb", choices=["auto", "gl", "raycast", "none"], default="auto")
    ap.add_argument("--kinds", default="all",
                    help="all | primitives | irregular | meshes | a comma list of kinds (default: all)")
    ap.add_argument("--objects", type=Path, default=None,
                    help="a folder of OBJ/STL/PLY meshes (e.g. YCB, EGAD) added to the kinds")
    ap.add_argument("--tilt-max", type=float, default=RenderConfig.tilt_deg[1],
                    help="camera tilt off the vertical, uniform in [0, max] degrees")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    mesh_dir = str(a.objects) if a.objects else None
    sc = SceneConfig(max_objects=a.max_objects, kinds=kinds_from_spec(a.kinds, mesh_dir), mesh_dir=mesh_dir)
    rc = RenderConfig(size=a.size, rgb=a.rgb, tilt_deg=(0.0, a.tilt_max))
    path = generate(a.out, a.num, a.seed, rc, sc, workers=a.workers)
    print(json.dumps({k: v for k, v in json.loads((path / "synthetic.json").read_text()).items()
                      if k not in ("render", "scene")}, indent=1))


if __name__ == "__main__":
    main()
