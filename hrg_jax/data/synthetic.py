"""Built-in synthetic grasp data: scenes.py scenes rendered by MuJoCo, written as Jacquard.

Each image i comes from ``np.random.default_rng([seed, i])``: a scene (hrg_jax.scenes, the
generator the simulator uses too), a top-down camera at a random height (near and far views,
the paper's key scenario), depth by ``mujoco.mj_multiRay`` (z-depth, no GL needed), RGB by
MuJoCo's offscreen renderer when a GL backend works (else ray-cast shading), a mask and the
scene's antipodal grasps projected to rectangles.

CLI: ``python -m hrg_jax.data.synthetic --out DIR --num N --seed S [--size 224]``.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported; ignored if already set

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from hrg_jax import camera, scenes  # noqa: E402
from hrg_jax.data.jacquard import write_sample  # noqa: E402

log = logging.getLogger("hrg_jax.data.synthetic")
FORMAT_VERSION = 1


@dataclass(frozen=True)
class RenderConfig:
    """Camera and sensor ranges of the synthetic images."""

    size: int = 224
    fovy_deg: float = camera.DEFAULT_FOVY_DEG
    height: tuple[float, float] = (0.35, 1.0)   # camera above the table (m): near and far
    xy_offset: float = 0.03
    rgb: str = "auto"                 # "auto" (GL renderer if it works), "gl", "raycast", "none"
    noise_k: float = 0.002            # stereo depth noise sigma = k * z^2 (m), RealSense-like
    hole_edge_prob: float = 0.5       # holes at depth edges in the stereo depth
    hole_blobs: int = 3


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


def _raycast_rgb(model: mujoco.MjModel, geomid: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """RGB from each ray's geom colour with Lambert shading under a fixed light."""
    light = np.array([0.15, -0.1, 1.0]) / np.linalg.norm([0.15, -0.1, 1.0])
    rgba = np.where((model.geom_matid >= 0)[:, None], model.mat_rgba[model.geom_matid], model.geom_rgba)
    col = np.where((geomid >= 0)[..., None], rgba[np.maximum(geomid, 0), :3], 0.0)
    shade = 0.4 + 0.6 * np.clip(np.abs(normal @ light), 0, 1)
    return np.clip(col * shade[..., None] * 255, 0, 255).astype(np.uint8)


def _stereo(depth: np.ndarray, rng: np.random.Generator, rc: RenderConfig) -> np.ndarray:
    """Depth with z^2-scaled noise and holes (0) at edges and in a few random blobs."""
    import cv2

    noisy = depth + rng.normal(0, 1, depth.shape).astype(np.float32) * rc.noise_k * depth ** 2
    gy, gx = np.gradient(depth)
    edges = np.hypot(gx, gy) > 0.01
    holes = edges & (rng.random(depth.shape) < rc.hole_edge_prob)
    blobs = np.zeros(depth.shape, np.uint8)
    for _ in range(int(rng.integers(0, rc.hole_blobs + 1))):
        c = tuple(int(v) for v in rng.integers(0, depth.shape[0], 2))
        axes = tuple(int(v) for v in rng.integers(1, max(2, depth.shape[0] // 20), 2))
        cv2.ellipse(blobs, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return np.where(holes | (blobs > 0), 0.0, noisy).astype(np.float32)


def render_sample(seed: int, index: int, rc: RenderConfig = RenderConfig(),
                  sc: scenes.SceneConfig = scenes.SceneConfig()) -> dict:
    """Render image ``index``: rgb, depth (z, m), stereo depth, mask, rects [G,5], scene."""
    rng = np.random.default_rng([seed, index])
    scene = scenes.sample_scene(rng, sc)
    grasps = scenes.grasp_candidates(scene)
    cam_pos, cam_rot = camera.topdown_camera(
        (*rng.uniform(-rc.xy_offset, rc.xy_offset, 2), scenes.TABLE_TOP_Z + rng.uniform(*rc.height)),
        float(rng.uniform(-np.pi, np.pi)))
    cam_xml = (f'<camera name="hrg_cam" pos="{" ".join(f"{v:.6g}" for v in cam_pos)}" '
               f'xyaxes="{camera.mujoco_xyaxes(cam_rot)}" fovy="{rc.fovy_deg:g}"/>')
    model = mujoco.MjModel.from_xml_string(scenes.scene_mjcf(scene, extra_worldbody=cam_xml))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    intr = camera.CameraIntrinsics(rc.size, rc.size, rc.fovy_deg)
    dirs_cam = camera.ray_directions_camera(intr).astype(np.float64)
    dirs = dirs_cam.reshape(-1, 3) @ cam_rot.T
    n = dirs.shape[0]
    geomid, dist, normal = np.zeros(n, np.int32), np.zeros(n), np.zeros(n * 3)
    mujoco.mj_multiRay(model, data, cam_pos, dirs.ravel(), None, 1, -1, geomid, dist, normal, n, 50.0)
    hw = (rc.size, rc.size)
    depth = camera.depth_from_ranges(dist.reshape(hw), dirs_cam).astype(np.float32)
    geomid = geomid.reshape(hw)
    body = np.where(geomid >= 0, model.geom_bodyid[np.maximum(geomid, 0)], 0)
    obj_of_pixel = body - 1  # bodies: world (0), then obj0..objN-1
    rgb = None
    if rc.rgb in ("auto", "gl"):
        rgb = _gl_render(model, data, rc.size)
        if rgb is None and rc.rgb == "gl":
            raise RuntimeError("MuJoCo offscreen rendering failed (set MUJOCO_GL=egl or osmesa)")
    if rgb is None and rc.rgb != "none":
        rgb = _raycast_rgb(model, geomid, normal.reshape(*hw, 3))
    rects = project_grasps(grasps, cam_pos, cam_rot, intr, obj_of_pixel)
    return {"rgb": rgb, "depth": depth, "stereo": _stereo(depth, rng, rc),
            "mask": np.where(obj_of_pixel >= 0, 255, 0).astype(np.uint8), "rects": rects,
            "scene": scene, "n_objects": len(scene.objects)}


def project_grasps(g: scenes.GraspSet, cam_pos: np.ndarray, cam_rot: np.ndarray,
                   intr: camera.CameraIntrinsics, obj_of_pixel: np.ndarray) -> np.ndarray:
    """Image rectangles [G,5] of the world grasps whose centre pixel sees their object."""
    if len(g) == 0:
        return np.zeros((0, 5), np.float32)
    row, col, z = camera.project_points(g.center, cam_pos, cam_rot, intr)
    tip = g.center + 0.5 * g.opening[:, None] * np.c_[np.cos(g.yaw), np.sin(g.yaw), np.zeros(len(g))]
    r2, c2, _ = camera.project_points(tip, cam_pos, cam_rot, intr)
    angle = np.arctan2(-(r2 - row), c2 - col)  # CONTRACTS: opening direction (-sin a, cos a)
    f = intr.fx
    rects = np.stack([row, col, (angle + np.pi / 2) % np.pi - np.pi / 2,
                      g.opening * f / z, g.jaw * f / z], axis=1)
    ri, ci = np.round(row).astype(int), np.round(col).astype(int)
    inside = (ri >= 0) & (ri < intr.height) & (ci >= 0) & (ci < intr.width) & (z > 0)
    visible = np.zeros(len(g), bool)
    visible[inside] = obj_of_pixel[ri[inside], ci[inside]] == g.obj[inside]
    return rects[visible].astype(np.float32)


def _write_one(args: tuple) -> tuple[int, int, str]:
    """Render and write image ``i`` (worker entry point): (objects, grasps, rgb backend)."""
    out, seed, i, rc, sc = args
    s = render_sample(seed, i, rc, sc)
    name = f"scene{i:06d}"
    if len(s["rects"]):  # a view with no graspable object is not a training sample
        write_sample(Path(out) / name, f"0_{name}", s["rgb"], s["depth"], s["rects"], s["mask"], s["stereo"])
    backend = "none" if s["rgb"] is None else ("gl" if _GL_OK else "raycast")
    return s["n_objects"], len(s["rects"]), backend


def generate(out: str | Path, num: int, seed: int = 0, rc: RenderConfig = RenderConfig(),
             sc: scenes.SceneConfig = scenes.SceneConfig(), progress: bool = True,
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
    objs, grs, backends = zip(*results) if results else ((), (), ())
    meta = {"format_version": FORMAT_VERSION, "num": num, "seed": seed, "render": asdict(rc),
            "scene": asdict(sc), "rgb_backend": sorted(set(backends)),
            "mean_objects": float(np.mean(objs)) if objs else 0.0,
            "mean_grasps": float(np.mean(grs)) if grs else 0.0,
            "skipped_without_grasps": int(sum(g == 0 for g in grs))}
    (out / "synthetic.json").write_text(json.dumps(meta, indent=1, default=list))
    return out


def ensure(cache_dir: str | Path, num: int, seed: int = 0, rc: RenderConfig = RenderConfig(),
           sc: scenes.SceneConfig = scenes.SceneConfig()) -> Path:
    """Path of a cached synthetic set with these settings, generating it first if absent."""
    settings = json.dumps([asdict(rc), asdict(sc)], sort_keys=True, default=list)
    key = f"synthetic_n{num}_s{seed}_px{rc.size}_{hashlib.sha256(settings.encode()).hexdigest()[:8]}"
    path = Path(cache_dir) / key
    meta = path / "synthetic.json"
    if meta.is_file():
        m = json.loads(meta.read_text())
        same = lambda saved, cfg: saved == json.loads(json.dumps(asdict(cfg), default=list))  # noqa: E731
        if (m.get("format_version") == FORMAT_VERSION and m.get("num") == num and m.get("seed") == seed
                and same(m.get("render"), rc) and same(m.get("scene"), sc)):
            return path
        log.warning("%s was made with other settings: generating it again", path)
    log.info("generating %d synthetic images into %s", num, path)
    return generate(path, num, seed, rc, sc)


def main(argv: list[str] | None = None) -> None:
    """CLI: write a synthetic dataset in Jacquard format."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--num", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--max-objects", type=int, default=scenes.SceneConfig.max_objects)
    ap.add_argument("--rgb", choices=["auto", "gl", "raycast", "none"], default="auto")
    ap.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sc = scenes.SceneConfig(max_objects=a.max_objects)
    path = generate(a.out, a.num, a.seed, RenderConfig(size=a.size, rgb=a.rgb), sc, workers=a.workers)
    print(json.dumps({k: v for k, v in json.loads((path / "synthetic.json").read_text()).items()
                      if k not in ("render", "scene")}, indent=1))


if __name__ == "__main__":
    main()
