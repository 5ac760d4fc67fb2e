"""What the network saw where its grasps failed: `python -m sim.views NET_DIR --oracle ORACLE_DIR --out FIG.png`.

NET_DIR is a one-grasp network sweep (sim.sweep --mode closed or open, --task grasp). Its envs
are run again on native physics from its summary.json (env i's scene depends on the seed and i
only) and, for each env drawn, the figure shows what the eye-in-hand camera saw at the viewpoint
whose prediction the hand executed (the most reliable one, paper §III-C), the network's Q map of
that view, and the executed grasp (green: held, red: lost) as its two finger positions joined by
the opening line; with ORACLE_DIR (sim.sweep --mode oracle of the same envs) the oracle's grasp of
the env (blue) and sim.attribute's cause of the failure. By default one failed env per object, up
to --max rows; --envs picks them. An env whose native re-run ends otherwise than NET_DIR recorded
(an MJX sweep) is drawn and its label says so.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from hrg_jax.runtime import setup_cpu_jax
from sim import attribute
from sim.agree import read_outcomes

SCALE = 3  # screen pixels per depth pixel
GREEN, RED, BLUE, WHITE = (60, 200, 60), (40, 40, 230), (230, 140, 30), (255, 255, 255)  # BGR


def sweep_args(folder: Path) -> Any:
    """The SweepConfig that made folder (its summary.json), on native physics."""
    import json

    from sim import sweep

    path = folder / "summary.json"
    if not path.is_file():
        raise SystemExit(f"{folder}: no summary.json there (the --out DIR of a sim.sweep run)")
    s = json.loads(path.read_text())
    if s.get("task") != "grasp" or s.get("mode") not in ("closed", "open"):
        raise SystemExit(f"{path}: a network's one-grasp sweep is needed (--task grasp, --mode closed or open), "
                         f"got task {s.get('task')!r}, mode {s.get('mode')!r}")
    common = dict(checkpoint=s["checkpoint"], objects=s["objects"], workspace_half=s["workspace_half"],
                  start_height=s["start_height"], mode=s["mode"], move=s["move"], drift=s["drift"],
                  viewpoint=s["viewpoint"], grasp_height=s.get("grasp_height") or "top",
                  candidates=int(s.get("candidates") or 1),
                  span=bool(s.get("span")), physics="native",
                  resolution=s["resolution"], seed=s["seed"], grip_force=s["grip_force_n"])
    if "objects_dir" in s:
        names = list(dict.fromkeys(n for g in s["groups"] for n in g))  # sweep.object_groups' order
        return sweep.SweepConfig(num_envs=s["envs_per_group"], objects_dir=s["objects_dir"],
                                 object_names=",".join(names), **common)
    sizes = {name: tuple(s[name]) for name in sweep.SIZE_FIELDS if s.get(name)}
    return sweep.SweepConfig(num_envs=s["num_envs"], kinds=",".join(s["kinds"]), **sizes, **common)


def pick_envs(net: list[dict[str, str]], limit: int) -> list[int]:
    """The first failed env of each object, in env order, at most limit."""
    seen: dict[str, int] = {}
    for r in net:
        obj = r["objects"].split("+")[0]
        if not int(r["success"]) and obj not in seen:
            seen[obj] = int(r["env"])
    return sorted(seen.values())[:limit]


def rerun(args: Any, envs: list[int]) -> list[dict[str, Any]]:
    """Run envs again on native physics; per env its executed view: depth, camera pose, Q map,
    the executed plan and the re-run's success."""
    import jax
    import jax.numpy as jnp

    from sim import camera as cam
    from sim import controller as C
    from sim import env as E
    from sim import native
    from sim import sweep

    configs = sweep.sweep_configs(args)
    intr = cam.intrinsics(args.resolution)
    q0 = C.start_pose(args.start_height)
    found: dict[int, dict[str, Any]] = {}
    for g, cfg in enumerate(configs):
        mine = [i for i in envs if i // args.num_envs == g]
        if not mine:
            continue
        mj = E.build_model(cfg)
        bodies = E.object_index(mj, cfg).bodies
        perception, net, _ = sweep.make_perception(args, mj, bodies, intr)
        q_map = jax.jit(lambda d, v: perception.maps(d, v)["pos"])  # the maps its plans decode
        parts = [E.params_from_scenes(args.seed, 1, cfg, start=i, move=args.move, drift=args.drift) for i in mine]
        params = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *parts)
        views: list[tuple[Any, Any]] = []
        out = native.run_native(cfg, mj, params, q0, perception, net, intr=intr, open_loop=args.mode == "open",
                                on_view=lambda obs, plan: views.append(jax.device_get((obs, plan))))
        for b, i in enumerate(mine):
            # the executed grasp is the plan of one view (the most reliable, controller.merge)
            gap = [np.abs(np.asarray(p.xyz[b]) - out["grasp_xyz"][b]).sum() + abs(float(p.quality[b] - out["grasp_quality"][b]))
                   for _, p in views]
            v = int(np.argmin(gap))
            (depth, cam_pos, cam_mat), plan = views[v]
            found[i] = {"depth": np.asarray(depth[b]), "cam_pos": np.asarray(cam_pos[b]), "cam_mat": np.asarray(cam_mat[b]),
                        "q": np.asarray(q_map(jnp.asarray(depth[b]), net)), "view": v,
                        "plan": jax.tree_util.tree_map(lambda x: np.asarray(x[b]), plan),
                        "success": bool(out["success"][b])}
    return [found[i] for i in envs]


def grasp_pixels(xyz: np.ndarray, psi: float, opening: float, shot: dict[str, Any], res: int) -> np.ndarray:
    """The two finger positions of a world grasp in the view's pixels [2, (col, row)], scaled."""
    from hrg_jax.world import camera as hcam
    from sim import camera as cam

    half = 0.5 * opening * np.array([np.cos(psi), np.sin(psi), 0.0])
    row, col, _ = hcam.project_points(np.stack([xyz - half, xyz + half]), shot["cam_pos"], shot["cam_mat"],
                                      cam.intrinsics(res))
    return np.round((np.stack([col, row], -1) + 0.5) * SCALE).astype(int)


def draw_grasp(img: np.ndarray, tips: np.ndarray, colour: tuple[int, int, int]) -> None:
    """The opening line and a dot at each finger."""
    import cv2

    cv2.line(img, tuple(map(int, tips[0])), tuple(map(int, tips[1])), colour, 2, cv2.LINE_AA)
    for t in tips:
        cv2.circle(img, tuple(map(int, t)), 4, colour, -1, cv2.LINE_AA)


def in_view(tips: np.ndarray, res: int) -> bool:
    """Whether a finger of the grasp (grasp_pixels) falls inside the view."""
    return bool(np.any(np.all((tips >= 0) & (tips < res * SCALE), axis=-1)))


def panel_row(shot: dict[str, Any], label: str, res: int, oracle: dict[str, str] | None) -> np.ndarray:
    """One env: [depth | Q map], the grasps drawn on both, a label strip above."""
    import cv2

    d = shot["depth"]
    near = (d.max() - d) / max(float(d.max() - d.min()), 1e-6)  # nearer is brighter
    depth = cv2.cvtColor((255 * near).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    q = cv2.applyColorMap((255 * np.clip(shot["q"], 0, 1)).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    size = (res * SCALE, res * SCALE)
    panels = [cv2.resize(p, size, interpolation=cv2.INTER_NEAREST) for p in (depth, q)]
    p = shot["plan"]
    ours = grasp_pixels(np.asarray(p.xyz), float(p.psi), float(p.opening), shot, res)
    theirs = None
    if oracle is not None:
        xyz = np.array([float(oracle[k]) for k in ("grasp_x", "grasp_y", "grasp_z")])
        theirs = grasp_pixels(xyz, float(oracle["grasp_psi"]), float(oracle["grasp_opening"]), shot, res)
        if not in_view(theirs, res):
            label += "; the oracle's grasp is outside this view"
    for img in panels:
        if theirs is not None:
            draw_grasp(img, theirs, BLUE)
        draw_grasp(img, ours, GREEN if shot["success"] else RED)
    row = np.concatenate(panels, axis=1)
    strip = np.zeros((22, row.shape[1], 3), np.uint8)
    cv2.putText(strip, label, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, WHITE, 1, cv2.LINE_AA)
    return np.concatenate([strip, row], axis=0)


def main(argv: list[str] | None = None) -> Path:
    """CLI: write the figure, print one line per env drawn."""
    ap = argparse.ArgumentParser(prog="python -m sim.views", description=__doc__.splitlines()[0])
    ap.add_argument("network", type=Path, help="a network's one-grasp sweep (--out DIR)")
    ap.add_argument("--oracle", type=Path, help="the oracle's sweep of the same envs: its grasps and the causes")
    ap.add_argument("--envs", help="comma-separated env ids (default: the first failed env of each object)")
    ap.add_argument("--max", type=int, default=8, help="at most this many envs by default")
    ap.add_argument("--out", type=Path, required=True, help="the figure (PNG)")
    a = ap.parse_args(argv)
    setup_cpu_jax(1)
    args = sweep_args(a.network)
    net = read_outcomes(a.network)
    oracle = read_outcomes(a.oracle) if a.oracle else None
    if oracle is not None:
        attribute.attribute(net, oracle, f"{a.network} vs {a.oracle}")  # the same envs, or a clear error
    try:
        envs = [int(e) for e in a.envs.split(",")] if a.envs else pick_envs(net, a.max)
    except ValueError:
        raise SystemExit(f"--envs {a.envs!r}: want comma-separated env ids, e.g. 3,17") from None
    bad = [e for e in envs if not 0 <= e < len(net)]
    if bad or not envs:
        raise SystemExit(f"--envs {bad or envs}: {a.network} has envs 0-{len(net) - 1}"
                         + ("" if envs else "; none failed"))
    shots = rerun(args, envs)
    rows = []
    for i, shot in zip(envs, shots):
        rec = net[i]
        obj = rec["objects"].split("+")[0]
        why = "held" if int(rec["success"]) else "lost"
        if oracle is not None and not int(rec["success"]):
            why = attribute.cause(rec, oracle[i]) if int(oracle[i]["success"]) else "lost (the oracle's too)"
        if shot["success"] != bool(int(rec["success"])):
            why += f"; the native re-run {'held' if shot['success'] else 'lost'} it"
        label = f"env {i} {obj}: {why} (view {shot['view'] + 1}, Q {float(shot['plan'].quality):.2f})"
        print(label, flush=True)
        rows.append(panel_row(shot, label, args.resolution, None if oracle is None else oracle[i]))
    import cv2

    a.out.parent.mkdir(parents=True, exist_ok=True)
    width = max(r.shape[1] for r in rows)
    fig = np.concatenate([np.pad(r, ((0, 2), (0, width - r.shape[1]), (0, 0))) for r in rows], axis=0)
    if not cv2.imwrite(str(a.out), fig):
        raise SystemExit(f"--out {a.out}: could not write the figure there (a .png path)")
    return a.out


if __name__ == "__main__":
    main()
