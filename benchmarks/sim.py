"""Closed-loop grasps/s and physics steps/s: MJX (1, 16, 64 envs) beside native MuJoCo.

    python benchmarks/sim.py [--envs 1 16 64] [--devices 2] [--resolution 64] [--checkpoint DIR]

A CPU-sized HRG-Net (hrgnet_tiny, random weights unless --checkpoint) runs in the loop; the
scenes (hrg_jax.world.scenes, --seed) and the episode are the same for both paths. Compile time is
reported apart from run time. Bar (issue 6 §8): MJX >= 5 grasps/s at 64 envs.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hrg_jax.machine import machine, machine_line
from hrg_jax.runtime import setup_cpu_jax

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    """Run the benchmark and print one table plus a JSON line."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 16, 64])
    ap.add_argument("--devices", type=int, default=2, help="virtual CPU devices for MJX sharding")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args()
    setup_cpu_jax(args.devices)  # before jax is imported
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    import hrg_jax.models as models
    from sim import camera as cam
    from sim import controller as C
    from sim import env as E
    from sim import native
    from sim import rollout as R

    print(f"# {machine_line()}", flush=True)
    cfg = E.SimConfig()
    mj = E.build_model(cfg)
    idx = E.object_index(mj, cfg)
    bodies, qadr = idx.bodies, idx.qadr
    intr = cam.intrinsics(args.resolution)
    if args.checkpoint:
        pred = models.load(args.checkpoint)
        module, net, name = pred.module, pred.variables, pred.spec["model"]
    else:
        name = "hrgnet_tiny"
        module = models.get(name, input_channels=1)
        net = module.init(jax.random.key(0), jnp.zeros((1, intr.height, intr.width, 1)), train=False)
    perception = cam.network_perception(module, intr, mj.camera(cam.CAMERA).id, int(bodies[0]))
    q0 = C.start_pose(cfg.start_height)
    m = mjx.put_model(mj)
    steps = cfg.episode_steps * cfg.substeps
    ndev = len(jax.local_devices())
    rows = []
    for n in args.envs:
        n_pad = -(-n // ndev) * ndev
        params = E.params_from_scenes(args.seed, n_pad, cfg)
        mb, in_axes = E.batch_model(m, params, idx)
        mb, params_s = R.shard_envs(mb, in_axes, params)
        run_args = (mb, params_s, R.replicate(jnp.asarray(q0)), R.replicate(net))
        compiled, timing = R.compile_rollout(cfg, mj, qadr, perception, in_axes, run_args)  # always traces
        compile_s = timing["compile_s"]
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*run_args))
        mjx_s = time.perf_counter() - t0
        sub = jax.tree_util.tree_map(lambda x: x[:n], params)
        native.run_native(cfg, mj, sub, q0, perception, net, intr=intr)  # warm its jits
        t0 = time.perf_counter()
        nat = native.run_native(cfg, mj, sub, q0, perception, net, intr=intr)
        nat_s = time.perf_counter() - t0
        same = float((jax.device_get(out["success"])[:n] == nat["success"]).mean())
        rows.append({"envs": n, "mjx_grasps_per_s": n / mjx_s, "mjx_physics_steps_per_s": n * steps / mjx_s,
                     "mjx_compile_s": compile_s, "native_grasps_per_s": n / nat_s,
                     "native_physics_steps_per_s": n * steps / nat_s, "ratio_mjx_to_native": nat_s / mjx_s,
                     "outcome_agreement": same})
        r = rows[-1]
        print(f"{n:4d} envs | MJX {r['mjx_grasps_per_s']:7.2f} grasps/s {r['mjx_physics_steps_per_s']:9.0f} "
              f"steps/s (compile {compile_s:5.1f} s) | native {r['native_grasps_per_s']:7.2f} grasps/s "
              f"{r['native_physics_steps_per_s']:9.0f} steps/s | MJX/native {r['ratio_mjx_to_native']:.2f} | "
              f"agree {same:.2f}", flush=True)
    result = {"machine": machine(), "model": name, "resolution": args.resolution, "devices": ndev,
              "episode_physics_steps": steps, "rows": rows,
              "bar_mjx_64_envs_ge_5": next((r["mjx_grasps_per_s"] >= 5 for r in rows if r["envs"] == 64), None)}
    print(json.dumps(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
