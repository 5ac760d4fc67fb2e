"""--render K: videos of K rollouts (MuJoCo offscreen renderer) with the predicted grasp drawn."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import jax
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402

from sim import controller as C  # noqa: E402
from sim import env as E  # noqa: E402
from sim import native  # noqa: E402
from sim.perception import Perception  # noqa: E402


def _draw_grasp(scene: mujoco.MjvScene, plan: Any, i: int, rgba: tuple[float, ...]) -> None:
    """Two thin boxes at the planned finger positions (centre, yaw psi, opening)."""
    psi = float(plan.psi[i])
    axis = np.array([np.cos(psi), np.sin(psi), 0.0])
    rot = np.stack([axis, [-axis[1], axis[0], 0.0], [0.0, 0.0, 1.0]], axis=1)  # box x along opening
    for sign in (-1, 1):
        if scene.ngeom >= scene.maxgeom:
            return
        pos = np.asarray(plan.xyz[i], np.float64) + sign * 0.5 * float(plan.opening[i]) * axis
        mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_BOX,
                            np.array([0.004, 0.01, 0.02]), pos, rot.ravel(), np.asarray(rgba, np.float32))
        scene.ngeom += 1


def render_rollouts(cfg: E.SimConfig, mj: mujoco.MjModel, params: E.Params, q_start: np.ndarray,
                    perception: Perception, net: Any, intr: Any, k: int, out_dir: Path,
                    open_loop: bool = False, size: tuple[int, int] = (480, 360)) -> Path:
    """Re-run the first k envs on native physics and write out_dir/render_env{i}.mp4."""
    sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[:k], params)
    renderer = mujoco.Renderer(mj, size[1], size[0])
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (0.0, 0.0, 0.1)
    cam.distance, cam.azimuth, cam.elevation = 1.1, 135.0, -30.0
    frames: list[list[np.ndarray]] = [[] for _ in range(k)]
    data = mujoco.MjData(mj)

    def on_step(batch: native.NativeBatch, ctrl: C.CtrlState) -> None:
        for i in range(k):
            mujoco.mj_setState(batch.models[i], data, batch.state[i], native.SPEC)
            mujoco.mj_forward(batch.models[i], data)
            renderer.update_scene(data, cam)
            _draw_grasp(renderer.scene, ctrl.latest, i, (0.1, 0.4, 1.0, 0.6))
            _draw_grasp(renderer.scene, ctrl.best, i, (0.1, 0.9, 0.2, 0.8))
            frames[i].append(renderer.render().copy())

    native.run_native(cfg, mj, sub, q_start, perception, net, intr=intr, open_loop=open_loop,
                      on_step=on_step)
    renderer.close()
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    fps = round(1.0 / cfg.control_dt)
    for i in range(k):
        path = out_dir / f"render_env{i}.mp4"
        w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        for f in frames[i]:
            w.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        w.release()
        cv2.imwrite(str(out_dir / f"render_env{i}_last.png"), cv2.cvtColor(frames[i][-1], cv2.COLOR_RGB2BGR))
    return out_dir
