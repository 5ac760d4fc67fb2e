"""Task "clear": the paper's table clearing (§IV) as VGN's clutter-removal rounds.

Attempts repeat until the table is clear, `max_failures` consecutive failures or `attempts`
attempts. An object lifted by a successful attempt is removed: parked out of the workspace, at
rest (sim.handling.park_objects). A failed attempt leaves the scene as physics left it. The arm
starts every attempt at z_max (moved there directly; the return is timed at the approach speed,
see attempt_time). Figures: grasp success rate (successes / attempts) and declutter rate
(objects removed / objects placed), each with its Wilson interval.
"""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from sim import controller as C
from sim import env as E
from sim import handling as H
from sim import robot

NAME = "clear"
COLUMNS = ("env", "objects", "cleared", "failed_nan", "attempts", "successes", "removed", "placed",
           "sim_time_s", "attempt_log")


def check(cfg: E.SimConfig) -> None:
    """Anything with at least one attempt (checked by SimConfig)."""


def attempts(objects: int, max_attempts: int) -> int:
    """--max-attempts, or the objects plus two."""
    return max_attempts or objects + 2


def attempt_steps(cfg: E.SimConfig) -> int:
    """Control steps of one attempt (the settling step included)."""
    return 1 + cfg.episode_steps


def attempt_time(steps: int, dt: float, tcp_end: jax.Array, tcp_start: jax.Array, speed: float) -> jax.Array:
    """Simulated robot seconds of one attempt: its control steps, plus the return from where it
    ended to z_max at the approach speed (the return itself is not simulated)."""
    return steps * dt + jnp.linalg.norm(tcp_end - tcp_start) / speed


@struct.dataclass
class Round:
    """Per-env counters of a clearing round."""

    removed: jax.Array  # [K] bool: parked
    times_removed: jax.Array  # [K] int: how often each object was counted as removed (tests: 1)
    attempts: jax.Array  # [] int
    successes: jax.Array  # [] int
    consecutive: jax.Array  # [] int: consecutive failures
    done: jax.Array  # [] bool
    sim_time: jax.Array  # [] s


def new_round(k: int) -> Round:
    """Counters before the first attempt."""
    z = jnp.asarray(0, jnp.int32)
    return Round(jnp.zeros(k, bool), jnp.zeros(k, jnp.int32), z, z, z, jnp.asarray(False), jnp.asarray(0.0))


def lifted_objects(heights: jax.Array, z0: jax.Array, success: jax.Array, removed: jax.Array,
                   success_height: float) -> jax.Array:
    """[K] objects a successful attempt removes: those lifted >= success_height (usually one)."""
    # a select rather than a chain of boolean ands: XLA's CPU backend failed to compile the
    # fused [16, 5] boolean and-and of the native round (LLVM "Cannot select", jaxlib 0.12.1)
    return jnp.where(success & (heights - z0 >= success_height), ~removed, False)


def advance(r: Round, success: jax.Array, lifted: jax.Array, failed: jax.Array, seconds: jax.Array,
            max_failures: int) -> Round:
    """Counters after one attempt of an active env (the caller keeps them where inactive)."""
    removed = r.removed | lifted
    consecutive = jnp.where(success, 0, r.consecutive + 1)
    done = jnp.all(removed) | (consecutive >= max_failures) | failed
    return Round(removed, r.times_removed + lifted.astype(jnp.int32), r.attempts + 1,
                 r.successes + success.astype(jnp.int32), consecutive, done, r.sim_time + seconds)


def select(active: jax.Array, new: object, old: object) -> object:
    """new where active else old, leaf by leaf (vmap-friendly: no lax.cond)."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), new, old)


def clear_step(cfg: E.SimConfig, idx: E.ObjectIndex, r: Round, after: E.State,
               ctrl: C.CtrlState, q_start_tcp: jax.Array) -> tuple[Round, jax.Array, jax.Array, jax.Array]:
    """Bookkeeping after one attempt of a clearing round (shared by both physics paths):
    (round, active, success, lifted [K]); `after` still holds the lifted objects."""
    active = ~r.done
    ok = E.success(after, idx.qadr, cfg)
    lifted = lifted_objects(E.object_heights(after, idx.qadr), after.obj_z0, ok, r.removed, cfg.success_height)
    seconds = attempt_time(attempt_steps(cfg), cfg.control_dt, ctrl.cart[:3], q_start_tcp, cfg.approach_speed)
    new = advance(r, ok, lifted, after.failed, seconds, cfg.max_failures)
    return select(active, new, r), active, ok & active, lifted & active


def round_outcome(state: E.State, r: Round, qadr: np.ndarray) -> dict[str, jax.Array]:
    """Per-env result of a clearing round (shared by the MJX and native paths)."""
    idx = jnp.asarray(qadr)[:, None] + jnp.arange(2)[None, :]
    return {"success": jnp.all(r.removed), "failed": state.failed, "attempts": r.attempts,
            "successes": r.successes, "removed": jnp.sum(r.removed), "times_removed": r.times_removed,
            "sim_time": r.sim_time, "obj_xy": state.data.qpos[idx]}


def mjx_episode(cfg: E.SimConfig, idx: E.ObjectIndex, attempt: Callable[..., Any]) -> Callable[..., dict[str, jax.Array]]:
    """Single-env round fn(model, params, q_start, net) -> outcome: a scan over cfg.attempts
    attempts (idx the full ObjectIndex: removed objects are parked by their dofs)."""
    if len(idx.dofs) != 6 * len(idx.qadr):
        raise ValueError("task 'clear' needs the ObjectIndex (sim.env.object_index), not bare qpos addresses")
    qadr, dofs = idx.qadr, idx.dofs
    k = len(qadr)

    def episode(m: mjx.Model, params: E.Params, q_start: jax.Array, net: Any) -> dict[str, jax.Array]:
        state = E.reset(m, params, q_start, qadr)
        tcp0 = robot.fk(q_start)[0]

        def one(carry: tuple, a: jax.Array) -> tuple[tuple, dict[str, jax.Array]]:
            state, r = carry
            after, ctrl, _ = attempt(m, params, state, q_start, net, a, ~r.removed)
            r, active, ok, lifted = clear_step(cfg, idx, r, after, ctrl, tcp0)
            qpos, qvel = H.park_objects(after.data.qpos, after.data.qvel, lifted, qadr, dofs)
            after = after.replace(data=after.data.replace(qpos=qpos, qvel=qvel))
            state = select(active, after, state)  # a finished round's env stays as it was
            log = {"active": active, "success": ok, "removed": jnp.where(jnp.any(lifted), jnp.argmax(lifted), -1),
                   "grasp_xyz": ctrl.best.xyz}
            return (state, r), log

        (state, r), log = jax.lax.scan(one, (state, new_round(k)), jnp.arange(cfg.attempts))
        return round_outcome(state, r, qadr) | {f"log_{key}": v for key, v in log.items()}

    return episode


def native_episode(batch: Any, cfg: E.SimConfig, q_start: np.ndarray, attempt: Callable[..., Any]) -> dict[str, np.ndarray]:
    """The same round on sim.native's batch, attempt after attempt: attempt(a, moving [B, K]) -> (ctrl, q_cmd)."""
    n, k = len(batch.models), len(batch.qadr)
    r = jax.vmap(lambda _: new_round(k))(jnp.arange(n))
    tcp0 = robot.fk(jnp.asarray(q_start, jnp.float32))[0]
    step_b = jax.jit(jax.vmap(lambda r, after, c: clear_step(cfg, batch.index, r, after, c, tcp0)))
    logs: dict[str, list] = {"active": [], "success": [], "removed": [], "grasp_xyz": []}
    for a in range(cfg.attempts):
        active = ~np.asarray(r.done)
        if not active.any():  # every round has ended: the remaining attempts change nothing
            for key, v in (("active", False), ("success", False), ("removed", -1)):
                logs[key].append(np.full(n, v))
            logs["grasp_xyz"].append(np.full((n, 3), np.nan, np.float32))
            continue
        snap = batch.snapshot()
        ctrl, q_cmd = attempt(a, ~np.asarray(r.removed))
        r, act, ok, lifted = jax.device_get(step_b(r, batch.as_state(q_cmd), ctrl))
        batch.park(np.asarray(lifted))
        batch.restore(snap, ~np.asarray(act))
        logs["active"].append(np.asarray(act))
        logs["success"].append(np.asarray(ok))
        logs["removed"].append(np.where(lifted.any(1), lifted.argmax(1), -1))
        logs["grasp_xyz"].append(np.asarray(ctrl.best.xyz))
    state = batch.as_state(jnp.zeros((n, 7)))
    out = jax.device_get(jax.vmap(lambda s, rr: round_outcome(s, rr, batch.qadr))(state, r))
    out["obj_xy"] = batch.qpos[:, (batch.qadr[:, None] + np.arange(2)).ravel()].reshape(n, k, 2)
    return out | {f"log_{key}": np.stack(v, 1) for key, v in logs.items()}


def summary(out: dict[str, Any], objects: int, run_s: float) -> dict[str, Any]:
    """Clutter-removal metrics (VGN): pooled grasp success rate (successes / attempts) and
    declutter rate (objects removed / objects placed), each with a Wilson 95% interval; mean
    attempts; simulated robot time. success_rate / ci95 become the grasp success rate."""
    from sim.stats import wilson_interval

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


def _removed(out: dict[str, Any], i: int) -> set[int]:
    return {int(r) for a, s, r in zip(out["log_active"][i], out["log_success"][i], out["log_removed"][i]) if a and s}


def object_outcomes(out: dict[str, Any], i: int, objects: list[str]) -> list[tuple[str, bool]]:
    """Every object env i placed, and whether its round removed it."""
    removed = _removed(out, i)
    return [(name, k in removed) for k, name in enumerate(objects)]


def row(out: dict[str, Any], i: int, objects: list[str], placed: int) -> list[Any]:
    """Env i's round, with its attempt log (S<k> a success that removed object k, F a failure)."""
    log = [f"S{int(r)}" if s else "F" for a, s, r in
           zip(out["log_active"][i], out["log_success"][i], out["log_removed"][i]) if a]
    return [i, "+".join(objects), int(out["success"][i]), int(out["failed"][i]), int(out["attempts"][i]),
            int(out["successes"][i]), int(out["removed"][i]), placed, f"{out['sim_time'][i]:.2f}", " ".join(log)]


def report(s: dict[str, Any]) -> str | None:
    """Grasp success, declutter rate, tables cleared, attempts, simulated time to clear."""
    g, d = s["grasp_ci95"], s["declutter_ci95"]
    return (f"clear {s['mode']}/{s['physics']}: grasp success {s['grasp_success_rate']:.3f} ({g[0]:.3f}-{g[1]:.3f}, "
            f"{s['attempts']} attempts), declutter {s['declutter_rate']:.3f} ({d[0]:.3f}-{d[1]:.3f}), "
            f"{s['tables_cleared']}/{s['num_envs']} tables cleared, {s['mean_attempts']:.2f} attempts/env, "
            f"simulated time to clear {s['time_to_clear_s']} s, run {s['run_s']:.1f} s")
