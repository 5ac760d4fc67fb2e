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
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from hrg_jax.runtime import setup_cpu_jax
from sim import tasks
from sim.stats import wilson_interval

MODES = ("closed", "open", "oracle", "oracle-open")
PHYSICS = ("mjx", "native")
# sim.controller.GRASP_HEIGHTS (not imported here: it computes with jax on import, and the XLA
# flags and jax.distributed must come first)
GRASP_HEIGHTS = ("top", "middle", "round")
SIZE_FIELDS = {"half_height": "half_z", "half_size": "half_xy"}  # SweepConfig's -> sim.env.SimConfig's


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """Everything that defines a sweep (the command line's flags: python -m sim.sweep --help)."""

    checkpoint: str | None = None
    num_envs: int = 16
    objects: int = 1
    kinds: str = "box"
    half_height: tuple[float, float] | None = None  # None: sim.env.SimConfig's range
    half_size: tuple[float, float] | None = None  # None: sim.env.SimConfig's range
    objects_dir: str | None = None
    grip_force: float | None = None
    workspace_half: float = 0.12
    object_names: str = ""
    start_height: float = 0.45
    mode: str = "closed"
    task: str = "grasp"
    max_attempts: int = 0
    max_failures: int = 2
    move: float = 0.0
    drift: float = 0.0
    viewpoint: str = "follow"
    grasp_height: str = "round"  # chosen on built-in objects (docs/SIM_TASKS.md)
    candidates: int = 1
    span: bool = False
    physics: str = "mjx"
    resolution: int = 64
    seed: int = 0
    devices: int = dataclasses.field(default_factory=lambda: os.cpu_count() or 1)
    render: int = 0
    chunk: int = 64
    no_program_cache: bool = False
    against: str | None = None
    out: str = "results/sweep"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"SweepConfig.mode {self.mode!r}: choose from {MODES}")
        if self.task not in tasks.names():
            raise ValueError(f"SweepConfig.task {self.task!r}: choose from {tasks.names()}")
        if self.physics not in PHYSICS:
            raise ValueError(f"SweepConfig.physics {self.physics!r}: choose from {PHYSICS}")
        for name in SIZE_FIELDS:
            r = getattr(self, name)
            if r is not None and not 0 < r[0] <= r[1]:
                raise ValueError(f"SweepConfig.{name} {r}: want 0 < LO <= HI (m)")
        if self.grasp_height not in GRASP_HEIGHTS:
            raise ValueError(f"SweepConfig.grasp_height {self.grasp_height!r}: choose from {GRASP_HEIGHTS}")
        if self.candidates < 1:
            raise ValueError(f"SweepConfig.candidates {self.candidates}: want >= 1")


def parse_args(argv: list[str] | None = None) -> SweepConfig:
    """Command-line options of a sweep, as its config (every default is SweepConfig's)."""
    ap = argparse.ArgumentParser(prog="python -m sim.sweep", description=__doc__, argument_default=argparse.SUPPRESS)
    ap.add_argument("--checkpoint", help="exported model DIR or the name of a model of hrg_jax.zoo (hrg_jax.models.load); closed/open modes")
    ap.add_argument("--num-envs", type=int)
    ap.add_argument("--objects", type=int)
    ap.add_argument("--kinds",
                    help="object kind of each slot, comma-separated and cycled over the slots "
                         "(box, sphere, capsule_lying, capsule_standing, L, T, U)")
    ap.add_argument("--half-height", type=metre_range, metavar="LO,HI",
                    help="with --kinds: half heights of the flat-topped kinds (box, L, T, U), "
                         "uniform in [LO, HI] m (default 0.02,0.035: 4-7 cm tall; 0.08,0.12: as tall as "
                         "YCB's bottles and boxes)")
    ap.add_argument("--half-size", type=metre_range, metavar="LO,HI",
                    help="with --kinds: horizontal half extents of the box kind and the arm lengths of L and T, "
                         "uniform in [LO, HI] m (default 0.015,0.025: 3-5 cm boxes; 0.03,0.08: as wide as "
                         "YCB's cracker box, wider than the 8 cm opening one way or both)")
    ap.add_argument("--objects-dir",
                    help="a folder of mesh objects (object folders with a URDF, as YCB, or OBJ/STL/PLY files, "
                         "in metres) instead of --kinds: the object list is swept over the slots, one group "
                         "of --objects objects per compiled batch, --num-envs envs per group")
    ap.add_argument("--grip-force", type=float,
                    help="N a finger when the hand closes, the command ramped over the close phase (the Franka "
                         "hand: up to 70); 0: the position servo to "
                         "closed, 2-7 N a finger, with which the primitive-kind tables were measured (default: "
                         "20 with --objects-dir, else 0)")
    ap.add_argument("--workspace-half", type=float,
                    help="object centres within +-W m of the workspace centre (5 YCB objects need 0.16)")
    ap.add_argument("--object-names",
                    help="with --objects-dir: a comma list of the folder's objects to use (default: all)")
    ap.add_argument("--start-height", type=float, help="z_max of the TCP (m)")
    ap.add_argument("--mode", choices=MODES,
                    help="closed/open: the network re-predicts at each viewpoint / once at z_max; oracle / "
                         "oracle-open: the true pose, re-read at each viewpoint / read once at z_max")
    ap.add_argument("--task", choices=tasks.names(),
                    help="grasp: one attempt per env; clear: attempts until the table is clear, "
                         "--max-failures consecutive failures or --max-attempts (paper §IV)")
    ap.add_argument("--max-attempts", type=int, help="clear: attempts per env (0: objects + 2)")
    ap.add_argument("--max-failures", type=int, help="clear: consecutive failures that end a round")
    ap.add_argument("--move", type=float,
                    help="a hand displaces each object by up to D m at a random time of the descent")
    ap.add_argument("--drift", type=float,
                    help="objects slide at V m/s in a random direction during the descent (a conveyor)")
    ap.add_argument("--viewpoint", choices=("follow", "entropy"))
    ap.add_argument("--grasp-height", choices=GRASP_HEIGHTS,
                    help="closed/open: where the hand closes below the top the network's view saw "
                         "(sim.controller.grasp_height): 'top' 2 cm below it; 'middle' half its height, "
                         "2-3.5 cm (round objects); 'round' (the default) the middle where the seen top is round, else 2 cm below it")
    ap.add_argument("--candidates", type=int,
                    help="closed/open: at each view, of the K strongest peaks the strongest whose opening "
                         "fits the open hand (8 cm), where one does (default 1: the strongest)")
    ap.add_argument("--span", action="store_true",
                    help="closed/open: centre each grasp on the run of seen surface its fingers would close on "
                         "(along its opening, above the pads' lowest point) and take that run's width as its opening")
    ap.add_argument("--physics", choices=PHYSICS)
    ap.add_argument("--resolution", type=int, help="square depth image (pixels)")
    ap.add_argument("--seed", type=int)
    ap.add_argument("--devices", type=int,
                    help="CPU: virtual devices to shard envs over (default: one per core; MJX's small "
                         "ops use one thread each, so two devices ran 1.5x faster on 2 cores; 0: XLA's default)")
    ap.add_argument("--render", type=int, help="write a video of the first K rollouts")
    ap.add_argument("--chunk", type=int,
                    help="MJX: envs per compiled batch; larger sweeps run chunk after chunk")
    ap.add_argument("--no-program-cache", action="store_true",
                    help="always trace the rollout (default: reuse the exported program of an earlier run)")
    ap.add_argument("--against", help="an earlier sweep's DIR (e.g. the other --physics) with the same envs: "
                                      "report env-by-env agreement of the outcomes, overall and per object")
    ap.add_argument("--out")
    return SweepConfig(**vars(ap.parse_args(argv)))


def metre_range(text: str) -> tuple[float, float]:
    """--half-height "0.08,0.12" -> (0.08, 0.12)."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: want LO,HI in metres, e.g. 0.08,0.12") from None


def parse_kinds(text: str) -> tuple[str, ...]:
    """--kinds "box, sphere" -> ("box", "sphere")."""
    return tuple(k.strip() for k in text.split(",") if k.strip())


def program_cache_dir() -> Path:
    """Where exported rollout programs live: $HRG_SIM_PROGRAMS, else beside the JAX cache."""
    return Path(os.environ.get("HRG_SIM_PROGRAMS", Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).parent / "sim_programs"))


def object_groups(names: tuple[str, ...], slots: int) -> list[tuple[str, ...]]:
    """The object list swept over the slots: group g holds names[(g * slots + k) % N] in slot k,
    ceil(N / slots) groups, so every object is in at least one group."""
    n = len(names)
    return [tuple(names[(g * slots + k) % n] for k in range(slots)) for g in range(-(-n // slots))]


def grip_force(args: SweepConfig) -> float:
    """--grip-force, or its default: 20 N a finger for mesh objects (a 0.6-0.9 kg bottle or drill
    slips from the servo's 4 N), the position servo (0) for the primitive kinds."""
    if args.grip_force is not None:
        if args.grip_force < 0:
            raise SystemExit(f"--grip-force {args.grip_force}: must be >= 0 N")
        return float(args.grip_force)
    return 20.0 if args.objects_dir else 0.0


def sweep_configs(args: SweepConfig) -> list[Any]:
    """The SimConfig of each compiled group: one from --kinds, or one per object group of --objects-dir."""
    from sim import env as E

    attempts = tasks.get(args.task).attempts(args.objects, args.max_attempts)
    common = dict(num_objects=args.objects, start_height=args.start_height, task=args.task, attempts=attempts,
                  max_failures=args.max_failures, grip_force=grip_force(args), workspace_half=args.workspace_half)
    try:
        given = {field: tuple(getattr(args, name)) for name, field in SIZE_FIELDS.items() if getattr(args, name) is not None}
        if args.objects_dir and given:
            raise ValueError("--half-height and --half-size size the built-in kinds; mesh objects keep their own size")
        if not args.objects_dir:
            sizes = given
            return [E.SimConfig(kinds=parse_kinds(args.kinds), **sizes, **common)]
        from hrg_jax.world import meshes
        from hrg_jax.world.scene_config import SceneConfig

        names = meshes.library_names(SceneConfig(mesh_dir=args.objects_dir, mesh_max_parts=64))
        if args.object_names:
            want = parse_kinds(args.object_names)
            bad = [w for w in want if w not in names]
            if bad:
                raise ValueError(f"--object-names {bad}: not in {args.objects_dir} ({', '.join(names)})")
            names = want
        return [E.SimConfig(kinds=tuple(E.MESH_PREFIX + n for n in g), mesh_dir=args.objects_dir, **common)
                for g in object_groups(tuple(names), args.objects)]
    except ValueError as e:
        raise SystemExit(f"--kinds {args.kinds!r} --objects-dir {args.objects_dir} --task {args.task} "
                         f"--max-attempts {args.max_attempts} --max-failures {args.max_failures}: {e}") from None


def run(args: SweepConfig) -> dict[str, Any]:
    """Run one sweep; returns the summary (and writes summary.json, outcomes.csv)."""
    setup_cpu_jax(args.devices)
    from hrg_jax import distributed  # jax is imported after the XLA flags are set

    distributed.initialize()  # no-op unless started as several processes
    import jax
    import numpy as np

    from sim import env as E

    task = tasks.get(args.task)
    if args.move < 0 or args.drift < 0:
        raise SystemExit(f"--move {args.move} and --drift {args.drift} must be >= 0 (m, m/s)")
    configs = sweep_configs(args)
    outs, infos, spec = [], [], {}
    for g, cfg in enumerate(configs):  # env ids continue over the groups: env i's scene is (seed, i)
        if len(configs) > 1:
            print(f"group {g + 1}/{len(configs)}: {', '.join(cfg.kinds)}", flush=True)
        out, info, spec = simulate(args, cfg, g * args.num_envs)
        outs.append(out)
        infos.append(info)
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    run_s = sum(t["run_s"] for t in infos)
    compile_s = sum(t["compile_s"] for t in infos)
    trace_s = sum(t["trace_s"] for t in infos)
    export_cache = ",".join(sorted({t["export_cache"] for t in infos}))
    cfg = configs[0]
    objects = [[k[len(E.MESH_PREFIX):] if k.startswith(E.MESH_PREFIX) else k
                for k in (c.slot_kind(j) for j in range(c.num_objects))] for c in configs]
    env_objects = [objects[i // args.num_envs] for i in range(len(configs) * args.num_envs)]
    n = len(env_objects)
    nproc = jax.process_count()
    wins = int(out["success"].sum())
    lo, hi = wilson_interval(wins, n)
    summary = {
        "num_envs": n, "task": args.task, "success_rate": wins / n, "ci95": [lo, hi], "successes": wins,
        "failed_nan": int(out["failed"].sum()), "grasps_per_s": n / run_s, "run_s": run_s,
        "compile_s": compile_s, "trace_s": trace_s, "export_cache": export_cache,
        "physics_steps_per_s": n * cfg.attempts * cfg.episode_steps * cfg.substeps / run_s,
        "move": args.move, "drift": args.drift,
        "mode": args.mode, "viewpoint": args.viewpoint, "grasp_height": args.grasp_height, "candidates": args.candidates, "span": args.span, "physics": args.physics, "seed": args.seed,
        "objects": args.objects, "kinds": list(cfg.kinds), "grip_force_n": cfg.grip_force,
        "workspace_half": cfg.workspace_half, "start_height": args.start_height, "resolution": args.resolution,
        "episode_physics_steps": cfg.episode_steps * cfg.substeps,
        "devices": jax.device_count() if args.physics == "mjx" else 1, "processes": nproc, "chunk": infos[0]["chunk"],
        "checkpoint": args.checkpoint, "model": spec,
    }
    if not args.objects_dir:
        summary |= {name: list(getattr(cfg, field)) for name, field in SIZE_FIELDS.items()}
    if args.objects_dir:
        summary |= {"objects_dir": args.objects_dir, "groups": objects, "envs_per_group": args.num_envs}
        summary |= object_summary(out, env_objects, task, cfg)
    summary |= task.summary(out, args.objects, run_s)
    rows = outcome_rows(out, env_objects, task, args.objects)
    if args.against:  # this sweep's rows against the other's
        from sim import agree

        summary |= {"against": args.against,
                    **agree.agreement(rows, agree.read_outcomes(Path(args.against)), f"--against {args.against}")}
    if jax.process_index() == 0:  # one summary for the whole sweep
        write(Path(args.out), summary, rows)
    if args.render > 0 and jax.process_index() == 0:
        from sim import render

        perception, net, intr, mj = infos[0]["render"]
        params = E.params_from_scenes(args.seed, args.render, cfg, move=args.move, drift=args.drift)
        q0 = infos[0]["q0"]
        summary["render"] = str(render.render_rollouts(cfg, mj, params, q0, perception, net, intr,
                                                       args.render, Path(args.out), args.mode in ("open", "oracle-open")))
    return summary


def make_perception(args: SweepConfig, mj: Any, bodies: Any, intr: Any) -> tuple[Any, Any, dict]:
    """The sweep's perception of --mode on model mj: (perception, network variables or None,
    the model's model.json record or {}); the oracle's for the oracle modes, else --checkpoint's
    network with the record's preprocessing and test-time symmetry."""
    from sim import camera as cam
    from sim.perception import oracle_perception

    if args.mode.startswith("oracle"):
        return oracle_perception(bodies), None, {}
    if not args.checkpoint:
        raise SystemExit(f"--mode {args.mode} needs --checkpoint DIR (an exported model)")
    import hrg_jax.models as models
    from hrg_jax.grasp import spec_decoding

    predictor = models.load(args.checkpoint)
    spec = predictor.spec
    if spec["input_channels"] != 1:
        raise SystemExit(f"{args.checkpoint}: the simulator renders depth only; the model expects "
                         f"{spec['input_channels']} channels (input {spec.get('input')!r})")
    perception = cam.network_perception(predictor.module, intr, mj.camera(cam.CAMERA).id,
                                        int(bodies[0]), viewpoint=args.viewpoint, grasp_height=args.grasp_height,
                                        candidates=args.candidates, span=args.span,
                                        decoding=spec_decoding(spec),
                                        tta=str(spec.get("tta", "none")),
                                        level_depth=bool((spec.get("preprocess") or {}).get("level_depth")))
    return perception, predictor.variables, spec


def simulate(args: SweepConfig, cfg: Any, env_start: int) -> tuple[dict[str, Any], dict[str, Any], dict]:
    """Envs env_start..env_start+num_envs-1 of one compiled group (cfg): (outcomes, info, model spec);
    info holds the timings and what --render re-runs (perception, network, intrinsics, model, start pose)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx

    from sim import camera as cam
    from sim import controller as C
    from sim import env as E
    from sim import rollout as R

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
    perception, net, spec = make_perception(args, mj, bodies, intr)
    open_loop = args.mode in ("open", "oracle-open")
    if args.physics == "mjx":
        m = mjx.put_model(mj, device=jax.local_devices()[0])  # not jax.devices()[0]: another process's
        net, q0_dev = R.replicate(net), R.replicate(jnp.asarray(q0))

        def chunk_args(start: int) -> tuple:
            lo, hi = R.local_rows(chunk)  # this process's rows of the chunk
            sub = E.params_from_scenes(args.seed, hi - lo, cfg, start=env_start + start + lo, **motion)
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
        params = E.params_from_scenes(args.seed, share, cfg, start=env_start + rank * share, **motion)
        out = native.run_native(cfg, mj, params, q0, perception, net, intr=intr, open_loop=open_loop)
        if nproc > 1:
            from jax.experimental import multihost_utils

            out = {k: np.asarray(v) for k, v in multihost_utils.process_allgather(out, tiled=True).items()}
        run_s, compile_s = time.perf_counter() - t0, float("nan")
        trace_s, export_cache = float("nan"), "n/a"
    out = {k: np.asarray(v)[: args.num_envs] for k, v in out.items()}
    info = {"run_s": run_s, "compile_s": compile_s, "trace_s": trace_s, "export_cache": export_cache,
            "chunk": chunk, "render": (perception, net, intr, mj), "q0": q0}
    return out, info, spec


def object_summary(out: dict[str, Any], env_objects: list[list[str]], task: Any, cfg: Any) -> dict[str, Any]:
    """Per object of an --objects-dir sweep: envs, successes (the task's per-object outcomes:
    grasp, the env's first slot's object, which the oracle grasps first; clear, objects removed
    of those placed), the rate and its Wilson interval, whether the labeller found any grasp (an
    oracle grasp exists)."""
    rows: dict[str, dict[str, Any]] = {}
    for i, objs in enumerate(env_objects):
        for name, ok in task.object_outcomes(out, i, objs):
            r = rows.setdefault(name, {"placed": 0, "successes": 0})
            r["placed"] += 1
            r["successes"] += int(ok)
    from sim import oracle

    for name, r in rows.items():  # holdability depends on the scene world's settings, not the group
        r["rate"] = r["successes"] / r["placed"]
        r["ci95"] = list(wilson_interval(r["successes"], r["placed"]))
        r |= oracle.holdability(oracle.MESH_PREFIX + name, cfg)
    holdable = [r for r in rows.values() if r["holdable"]]
    wins, placed = sum(r["successes"] for r in holdable), sum(r["placed"] for r in holdable)
    return {"per_object": dict(sorted(rows.items())),
            "unholdable": {k: r["reason"] for k, r in sorted(rows.items()) if not r["holdable"]},
            "holdable_success_rate": wins / placed if placed else None,
            "holdable_ci95": list(wilson_interval(wins, placed)), "holdable_envs": placed}


def outcome_rows(out: dict[str, Any], env_objects: list[list[str]], task: Any, placed: int) -> list[dict[str, str]]:
    """outcomes.csv's rows, as strings, one per env, in the task's columns (sim.tasks)."""
    return [dict(zip(task.COLUMNS, map(str, task.row(out, i, objs, placed)))) for i, objs in enumerate(env_objects)]


def write(out_dir: Path, summary: dict[str, Any], rows: list[dict[str, str]]) -> None:
    """DIR/summary.json and DIR/outcomes.csv (outcome_rows: one row per env)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    with open(out_dir / "outcomes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def main(argv: list[str] | None = None) -> None:
    """CLI entry point: run, print the summary."""
    s = run(parse_args(argv))
    line = tasks.get(s["task"]).report(s)
    if line:
        print(line)
    if "per_object" in s:
        for name, r in s["per_object"].items():
            print(f"  {name}: {r['successes']}/{r['placed']}" + (f" (not holdable: {r['reason']})" if r["reason"] else ""))
        if s["holdable_success_rate"] is not None:
            lo, hi = s["holdable_ci95"]
            print(f"holdable objects: success {s['holdable_success_rate']:.3f} (95% CI {lo:.3f}-{hi:.3f}, "
                  f"n={s['holdable_envs']})")
    if "agreement" in s:
        print(f"same outcome as {s['against']}: {100 * s['agreement']:.1f}% of {s['agreement_envs']} envs")
    print(f"{s['mode']}/{s['physics']}: success {s['success_rate']:.3f} "
          f"(95% CI {s['ci95'][0]:.3f}-{s['ci95'][1]:.3f}, n={s['num_envs']}), "
          f"{s['grasps_per_s']:.2f} grasps/s, compile {s['compile_s']:.1f} s, run {s['run_s']:.1f} s")
    print(json.dumps({k: s[k] for k in ("num_envs", "success_rate", "ci95", "grasps_per_s", "compile_s")}))


if __name__ == "__main__":
    main()
