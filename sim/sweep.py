"""Seeded grasp sweeps: `python -m sim.sweep --num-envs N --mode {closed,open,oracle,oracle-open} ...`.

`--task clear --objects N` runs the paper's table clearing (§IV) as VGN's clutter-removal rounds;
`--move D` / `--drift V` move the objects during the descent (docs/SIM_TASKS.md).

Started as several processes (hrg_jax.distributed: JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES,
JAX_PROCESS_ID), the envs are split over every process's devices: MJX chunks are global
arrays over all devices, each process placing and simulating its own rows; on native physics
each process simulates a contiguous block of envs. Outcomes are gathered and process 0 writes
the one summary.json and outcomes.csv. Env i's scene depends only on (seed, i).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from hrg_jax.runtime import setup_cpu_jax


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options of a sweep."""
    ap = argparse.ArgumentParser(prog="python -m sim.sweep", description=__doc__)
    ap.add_argument("--checkpoint", help="exported model DIR (hrg_jax.models.load); closed/open modes")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--objects", type=int, default=1)
    ap.add_argument("--kinds", default="box",
                    help="object kind of each slot, comma-separated and cycled over the slots "
                         "(box, sphere, capsule_lying, capsule_standing, L, T)")
    ap.add_argument("--start-height", type=float, default=0.45, help="z_max of the TCP (m)")
    ap.add_argument("--mode", choices=("closed", "open", "oracle", "oracle-open"), default="closed",
                    help="closed/open: the network re-predicts at each viewpoint / once at z_max; oracle / "
                         "oracle-open: the true pose, re-read at each viewpoint / read once at z_max")
    ap.add_argument("--task", choices=("grasp", "clear"), default="grasp",
                    help="grasp: one attempt per env; clear: attempts until the table is clear, "
                         "--max-failures consecutive failures or --max-attempts (paper §IV)")
    ap.add_argument("--max-attempts", type=int, default=0, help="clear: attempts per env (0: objects + 2)")
    ap.add_argument("--max-failures", type=int, default=2, help="clear: consecutive failures that end a round")
    ap.add_argument("--move", type=float, default=0.0,
                    help="a hand displaces each object by up to D m at a random time of the descent")
    ap.add_argument("--drift", type=float, default=0.0,
                    help="objects slide at V m/s in a random direction during the descent (a conveyor)")
    ap.add_argument("--viewpoint", choices=("follow", "entropy"), default="follow")
    ap.add_argument("--physics", choices=("mjx", "native"), default="mjx")
    ap.add_argument("--resolution", type=int, default=64, help="square depth image (pixels)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="CPU: virtual devices to shard envs over (default: one per core; MJX's small "
                         "ops use one thread each, so two devices ran 1.5x faster on 2 cores; 0: XLA's default)")
    ap.add_argument("--render", type=int, default=0, help="write a video of the first K rollouts")
    ap.add_argument("--chunk", type=int, default=64,
                    help="MJX: envs per compiled batch; larger sweeps run chunk after chunk")
    ap.add_argument("--no-program-cache", action="store_true",
                    help="always trace the rollout (default: reuse the exported program of an earlier run)")
    ap.add_argument("--out", default="results/sweep")
    return ap.parse_args(argv)


def parse_kinds(text: str) -> tuple[str, ...]:
    """--kinds "box, sphere" -> ("box", "sphere")."""
    return tuple(k.strip() for k in text.split(",") if k.strip())


def program_cache_dir() -> Path:
    """Where exported rollout programs live: $HRG_SIM_PROGRAMS, else beside the JAX cache."""
    return Path(os.environ.get("HRG_SIM_PROGRAMS", Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).parent / "sim_programs"))


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run one sweep; returns the summary (and writes summary.json, outcomes.csv)."""
    setup_cpu_jax(args.devices)
    from hrg_jax import distributed  # jax is imported after the XLA flags are set

    distributed.initialize()  # no-op unless started as several processes
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx

    from sim import camera as cam
    from sim import controller as C
    from sim import env as E
    from sim import rollout as R

    clear = args.task == "clear"
    attempts = (args.max_attempts or args.objects + 2) if clear else 1
    try:
        cfg = E.SimConfig(num_objects=args.objects, start_height=args.start_height,
                          kinds=parse_kinds(args.kinds), task=args.task, attempts=attempts,
                          max_failures=args.max_failures)
    except ValueError as e:
        raise SystemExit(f"--kinds {args.kinds!r} --task {args.task} --max-attempts {args.max_attempts} "
                         f"--max-failures {args.max_failures}: {e}") from None
    if args.move < 0 or args.drift < 0:
        raise SystemExit(f"--move {args.move} and --drift {args.drift} must be >= 0 (m, m/s)")
    motion = {"move": args.move, "drift": args.drift}
    if args.physics == "mjx" and any(k.startswith("capsule") for k in cfg.kinds):
        print("warning: MJX's capsule-box collider lets capsules slip out of the pads that native "
              "MuJoCo holds (oracle, 64 envs: lying 43/64 vs 64/64, standing 20/64 vs 64/64); "
              "prefer --physics native for capsule kinds", file=sys.stderr, flush=True)
    mj = E.build_model(cfg)
    idx = E.object_index(mj, cfg)
    bodies, qadr = idx.bodies, idx.qadr
    nproc, rank = jax.process_count(), jax.process_index()
    # MJX: envs sharded over every process's devices; native: one block of envs per process
    ndev = jax.device_count() if args.physics == "mjx" else nproc
    # MJX runs the envs in chunks of one compiled batch size (memory: 400 envs at 96 px in one
    # batch were killed for memory on 24 GiB); the last chunk (native: the last process's block)
    # is filled with further seeded scenes whose outcomes are dropped. Env i's scene depends on
    # (seed, i) only, so each process generates just the scenes it simulates.
    chunk = args.num_envs if args.physics == "native" else min(args.chunk, args.num_envs)
    chunk = -(-chunk // ndev) * ndev  # a multiple of the devices (native: of the processes)
    n_pad = -(-args.num_envs // chunk) * chunk
    q0 = C.start_pose(cfg.start_height)
    intr = cam.intrinsics(args.resolution)
    net, spec = None, {}
    if args.mode.startswith("oracle"):
        perception = R.oracle_perception(bodies)
    else:
        if not args.checkpoint:
            raise SystemExit(f"--mode {args.mode} needs --checkpoint DIR (an exported model)")
        import hrg_jax.models as models

        predictor = models.load(args.checkpoint)
        spec = predictor.spec
        if spec["input_channels"] != 1:
            raise SystemExit(f"{args.checkpoint}: the simulator renders depth only; the model expects "
                             f"{spec['input_channels']} channels (input {spec.get('input')!r})")
        net = predictor.variables
        perception = cam.network_perception(predictor.module, intr, mj.camera(cam.CAMERA).id,
                                            int(bodies[0]), viewpoint=args.viewpoint,
                                            width_scale=float(spec.get("width_scale", 150.0)))
    open_loop = args.mode in ("open", "oracle-open")
    if args.physics == "mjx":
        m = mjx.put_model(mj, device=jax.local_devices()[0])  # not jax.devices()[0]: another process's
        net, q0_dev = R.replicate(net), R.replicate(jnp.asarray(q0))

        def chunk_args(start: int) -> tuple:
            lo, hi = R.local_rows(chunk)  # this process's rows of the chunk
            sub = E.params_from_scenes(args.seed, hi - lo, cfg, start=start + lo, **motion)
            mb, in_axes = E.batch_model(m, sub, idx)
            mb, sub = R.shard_envs(mb, in_axes, sub, chunk)
            return (mb, sub, q0_dev, net), in_axes

        first, in_axes = chunk_args(0)
        cache_dir = None if args.no_program_cache else program_cache_dir()
        compiled, timing = R.compile_rollout(cfg, mj, qadr, perception, in_axes, first, open_loop=open_loop,
                                             cache_dir=cache_dir)
        compile_s, trace_s, export_cache = timing["compile_s"], timing["trace_s"], timing["export_cache"]
        print(f"trace {trace_s:.1f} s, trace + compile {compile_s:.1f} s "
              f"(exported-program cache: {export_cache}); {n_pad // chunk} chunk(s) of {chunk} envs",
              flush=True)
        t0 = time.perf_counter()
        parts = [R.gather(compiled(*(first if start == 0 else chunk_args(start)[0])))
                 for start in range(0, n_pad, chunk)]
        out = {k: np.concatenate([np.asarray(p_[k]) for p_ in parts]) for k in parts[0]}
        run_s = time.perf_counter() - t0
    else:
        from sim import native

        t0 = time.perf_counter()  # the native path's jits compile on its first control step
        share = n_pad // nproc  # this process's block of envs, C threads per process
        params = E.params_from_scenes(args.seed, share, cfg, start=rank * share, **motion)
        out = native.run_native(cfg, mj, params, q0, perception, net, intr=intr, open_loop=open_loop)
        if nproc > 1:
            from jax.experimental import multihost_utils

            out = {k: np.asarray(v) for k, v in multihost_utils.process_allgather(out, tiled=True).items()}
        run_s, compile_s = time.perf_counter() - t0, float("nan")
        trace_s, export_cache = float("nan"), "n/a"
    out = {k: np.asarray(v)[: args.num_envs] for k, v in out.items()}
    n = args.num_envs
    wins = int(out["success"].sum())
    lo, hi = wilson_interval(wins, n)
    summary = {
        "num_envs": n, "task": args.task, "success_rate": wins / n, "ci95": [lo, hi], "successes": wins,
        "failed_nan": int(out["failed"].sum()), "grasps_per_s": n / run_s, "run_s": run_s,
        "compile_s": compile_s, "trace_s": trace_s, "export_cache": export_cache,
        "physics_steps_per_s": n * cfg.attempts * cfg.episode_steps * cfg.substeps / run_s,
        "move": args.move, "drift": args.drift,
        "mode": args.mode, "viewpoint": args.viewpoint, "physics": args.physics, "seed": args.seed,
        "objects": args.objects, "kinds": list(cfg.kinds), "start_height": args.start_height, "resolution": args.resolution,
        "episode_physics_steps": cfg.episode_steps * cfg.substeps,
        "devices": jax.device_count() if args.physics == "mjx" else 1, "processes": nproc, "chunk": chunk,
        "checkpoint": args.checkpoint, "model": spec,
    }
    if clear:
        summary |= clear_summary(out, args.objects, run_s)
    if rank == 0:  # one summary for the whole sweep
        (write_clear if clear else write)(Path(args.out), summary, out)
    if args.render > 0 and rank == 0:
        from sim import render

        params = E.params_from_scenes(args.seed, args.render, cfg, **motion)
        summary["render"] = str(render.render_rollouts(cfg, mj, params, q0, perception, net, intr,
                                                       args.render, Path(args.out), open_loop))
    return summary


def clear_summary(out: dict[str, Any], objects: int, run_s: float) -> dict[str, Any]:
    """Clutter-removal metrics of a clearing sweep (VGN): pooled grasp success rate (successes /
    attempts) and declutter rate (objects removed / objects placed), each with a Wilson 95%
    interval; mean attempts; simulated robot time. success_rate / ci95 become the grasp success rate."""
    import numpy as np

    n = len(out["success"])
    att, wins, removed = int(out["attempts"].sum()), int(out["successes"].sum()), int(out["removed"].sum())
    cleared = np.asarray(out["success"], bool)
    g, d = wilson_interval(wins, att), wilson_interval(removed, n * objects)
    return {
        "grasp_success_rate": wins / max(att, 1), "grasp_ci95": list(g),
        "declutter_rate": removed / (n * objects), "declutter_ci95": list(d),
        "attempts": att, "grasp_successes": wins, "objects_removed": removed, "objects_placed": n * objects,
        "mean_attempts": att / n, "tables_cleared": int(cleared.sum()),
        "sim_time_s": float(np.mean(out["sim_time"])),  # simulated robot seconds per round
        "time_to_clear_s": float(np.mean(out["sim_time"][cleared])) if cleared.any() else None,
        "time_per_object_s": float(np.sum(out["sim_time"]) / removed) if removed else None,
        "success_rate": wins / max(att, 1), "ci95": list(g), "successes": wins, "grasps_per_s": att / run_s,
    }


def write_clear(out_dir: Path, summary: dict[str, Any], out: dict[str, Any]) -> None:
    """DIR/summary.json and DIR/outcomes.csv of a clearing sweep (one row per env, with its attempt
    log: S<k> a success that removed object k, F a failure)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    with open(out_dir / "outcomes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env", "cleared", "failed_nan", "attempts", "successes", "removed", "placed", "sim_time_s",
                    "attempt_log"])
        for i in range(summary["num_envs"]):
            log = [f"S{int(r)}" if s else "F" for a, s, r in
                   zip(out["log_active"][i], out["log_success"][i], out["log_removed"][i]) if a]
            w.writerow([i, int(out["success"][i]), int(out["failed"][i]), int(out["attempts"][i]),
                        int(out["successes"][i]), int(out["removed"][i]), summary["objects"],
                        f"{out['sim_time'][i]:.2f}", " ".join(log)])


def write(out_dir: Path, summary: dict[str, Any], out: dict[str, Any]) -> None:
    """DIR/summary.json and DIR/outcomes.csv (one row per env)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    with open(out_dir / "outcomes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env", "success", "failed_nan", "lift_dz", "opening", "grasp_x", "grasp_y",
                    "grasp_z", "grasp_psi", "grasp_opening", "grasp_quality", "grasp_valid"])
        for i in range(summary["num_envs"]):
            x, y, z = (float(v) for v in out["grasp_xyz"][i])
            w.writerow([i, int(out["success"][i]), int(out["failed"][i]), f"{out['lift_dz'][i]:.5f}",
                        f"{out['opening'][i]:.5f}", f"{x:.5f}", f"{y:.5f}", f"{z:.5f}",
                        f"{out['grasp_psi'][i]:.4f}", f"{out['grasp_opening'][i]:.5f}",
                        f"{out['grasp_quality'][i]:.4f}", int(out["grasp_valid"][i])])


def main(argv: list[str] | None = None) -> None:
    """CLI entry point: run, print the summary."""
    s = run(parse_args(argv))
    if s["task"] == "clear":
        g, d = s["grasp_ci95"], s["declutter_ci95"]
        print(f"clear {s['mode']}/{s['physics']}: grasp success {s['grasp_success_rate']:.3f} ({g[0]:.3f}-{g[1]:.3f}, "
              f"{s['attempts']} attempts), declutter {s['declutter_rate']:.3f} ({d[0]:.3f}-{d[1]:.3f}), "
              f"{s['tables_cleared']}/{s['num_envs']} tables cleared, {s['mean_attempts']:.2f} attempts/env, "
              f"simulated time to clear {s['time_to_clear_s']} s, run {s['run_s']:.1f} s")
    print(f"{s['mode']}/{s['physics']}: success {s['success_rate']:.3f} "
          f"(95% CI {s['ci95'][0]:.3f}-{s['ci95'][1]:.3f}, n={s['num_envs']}), "
          f"{s['grasps_per_s']:.2f} grasps/s, compile {s['compile_s']:.1f} s, run {s['run_s']:.1f} s")
    print(json.dumps({k: s[k] for k in ("num_envs", "success_rate", "ci95", "grasps_per_s", "compile_s")}))


if __name__ == "__main__":
    main()
