"""Task "grasp": one attempt per env; success = the object lifted and held (paper §IV)."""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from sim import controller as C
from sim import env as E

NAME = "grasp"
COLUMNS = ("env", "objects", "success", "failed_nan", "lift_dz", "opening", "grasp_x", "grasp_y",
           "grasp_z", "grasp_psi", "grasp_opening", "grasp_quality", "grasp_valid")


def check(cfg: E.SimConfig) -> None:
    """One attempt, exactly."""
    if cfg.attempts != 1:
        raise ValueError(f"task 'grasp': exactly one attempt, got attempts {cfg.attempts}")


def attempts(objects: int, max_attempts: int) -> int:
    """Always one."""
    return 1


def outcome(state: E.State, ctrl: C.CtrlState, qadr: np.ndarray, cfg: E.SimConfig) -> dict[str, jax.Array]:
    """Per-env result of a one-grasp episode (shared by the MJX and native paths)."""
    dz = E.object_heights(state, qadr) - state.obj_z0
    best = ctrl.best
    return {
        "success": E.success(state, qadr, cfg),
        "failed": state.failed,
        "lift_dz": jnp.max(dz),
        "opening": E.finger_opening(state),
        "grasp_xyz": best.xyz,
        "grasp_psi": best.psi,
        "grasp_opening": best.opening,
        "grasp_quality": best.quality,
        "grasp_valid": best.valid,
    }


def mjx_episode(cfg: E.SimConfig, idx: E.ObjectIndex, attempt: Callable[..., Any]) -> Callable[..., dict[str, jax.Array]]:
    """Single-env episode fn(model, params, q_start, net) -> outcome (objects may be bare qpos addresses)."""
    qadr, k = idx.qadr, len(idx.qadr)

    def episode(m: mjx.Model, params: E.Params, q_start: jax.Array, net: Any) -> dict[str, jax.Array]:
        state = E.reset(m, params, q_start, qadr)
        state, ctrl, view_xyz = attempt(m, params, state, q_start, net, 0, jnp.ones(k, bool))
        return outcome(state, ctrl, qadr, cfg) | {"view_xyz": view_xyz}

    return episode


def native_episode(batch: Any, cfg: E.SimConfig, q_start: np.ndarray, attempt: Callable[..., Any]) -> dict[str, np.ndarray]:
    """The same episode on sim.native's batch: attempt(a, moving [B, K]) -> (ctrl, q_cmd)."""
    n, k = len(batch.models), len(batch.qadr)
    ctrl, q_cmd = attempt(0, np.ones((n, k), bool))
    return jax.device_get(jax.vmap(lambda s, c: outcome(s, c, batch.qadr, cfg))(batch.as_state(q_cmd), ctrl))


def summary(out: dict[str, Any], objects: int, run_s: float) -> dict[str, Any]:
    """Nothing beyond the sweep's success rate."""
    return {}


def object_outcomes(out: dict[str, Any], i: int, objects: list[str]) -> list[tuple[str, bool]]:
    """Env i's grasp counts for its first slot's object (the one the oracle grasps first)."""
    return [(objects[0], bool(out["success"][i]))]


def row(out: dict[str, Any], i: int, objects: list[str], placed: int) -> list[Any]:
    """Env i's outcome, the grasp it executed included."""
    x, y, z = (float(v) for v in out["grasp_xyz"][i])
    return [i, "+".join(objects), int(out["success"][i]), int(out["failed"][i]), f"{out['lift_dz'][i]:.5f}",
            f"{out['opening'][i]:.5f}", f"{x:.5f}", f"{y:.5f}", f"{z:.5f}",
            f"{out['grasp_psi'][i]:.4f}", f"{out['grasp_opening'][i]:.5f}",
            f"{out['grasp_quality'][i]:.4f}", int(out["grasp_valid"][i])]


def report(s: dict[str, Any]) -> str | None:
    """The sweep's last line says it all."""
    return None
