"""What moves in the physics state besides the physics, shared by every task (sim.tasks) on the
MJX and native paths: pure pieces.

- Objects that move: a hand displaces each object by up to D metres at a random control step
  of the descent (--move D), or objects slide at a constant speed (--drift V, a conveyor).
  Both change the objects' poses in the physics state, not a label.
- The arm set back to its start pose (z_max) before an attempt, and objects parked out of the
  workspace once removed (a clearing round, sim.tasks.clear).
"""
from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp

from sim import robot

PARK_XY = (3.0, 3.0)  # first parking spot: far outside the workspace and every camera view (m)
PARK_STEP = 0.3  # m between parked objects (they never touch)
IN_WORKSPACE = 1.0  # m: an object farther than this from the workspace centre is parked


def descent_steps(cfg: "SimConfigLike") -> int:
    """Control steps of the viewpoint descent (where objects move)."""
    return cfg.views * cfg.steps_per_view


def draw_motion(seed: int, num_envs: int, cfg: "SimConfigLike", move: float, drift: float,
                start: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-env object motion of envs start..start+num_envs-1, seeded by (seed, env) alone.

    move_t [B, A, K]: the control step of the descent at which the hand starts moving each object,
    uniform so that the move ends at least one viewpoint before the last (the paper moves objects
    by hand while the arm descends, under 10 cm: paper §IV); move_d [B, A, K, 2]: a displacement of
    uniform length in [0, move] and uniform direction; drift [B, K, 2]: speed `drift` in a uniform
    direction. Zero move and drift give zeros (objects stay put)."""
    if move < 0 or drift < 0:
        raise ValueError(f"--move {move} and --drift {drift} must be >= 0")
    k, a = cfg.num_objects, cfg.attempts
    last = max(0, (cfg.views - 2) * cfg.steps_per_view - cfg.move_steps)  # latest start step
    move_t = np.zeros((num_envs, a, k), np.int64)
    move_d = np.zeros((num_envs, a, k, 2))
    drift_v = np.zeros((num_envs, k, 2))
    for i in range(num_envs):
        rng = np.random.default_rng([seed, start + i, 0x6D6F7665])  # its own stream: scenes unchanged
        t = rng.integers(0, last + 1, size=(a, k))
        r, th = move * rng.uniform(0.0, 1.0, size=(a, k)), rng.uniform(0.0, 2 * np.pi, size=(a, k))
        phi = rng.uniform(0.0, 2 * np.pi, size=k)
        move_t[i] = t
        move_d[i] = np.stack([r * np.cos(th), r * np.sin(th)], -1)
        drift_v[i] = drift * np.stack([np.cos(phi), np.sin(phi)], -1)
    return move_t, move_d, drift_v


def motion_delta(move_t: jax.Array, move_d: jax.Array, drift: jax.Array, t: jax.Array,
                 moving: jax.Array, move_steps: int, dt: float) -> jax.Array:
    """xy shift [K, 2] of each object over descent control step t (moving [K]: objects still on the table)."""
    in_move = (t >= move_t) & (t < move_t + move_steps)
    delta = jnp.where(in_move[:, None], move_d / move_steps, 0.0) + drift * dt
    return jnp.where(moving[:, None], delta, 0.0)


def shift_objects(qpos: jax.Array, delta: jax.Array, qadr: np.ndarray) -> jax.Array:
    """qpos with each object's free-joint x, y moved by delta [K, 2] (the hand carries it)."""
    idx = jnp.asarray(qadr)[:, None] + jnp.arange(2)[None, :]
    return qpos.at[idx].add(delta.astype(qpos.dtype))


def park_objects(qpos: jax.Array, qvel: jax.Array, lifted: jax.Array, qadr: np.ndarray,
                 dofs: np.ndarray) -> tuple[jax.Array, jax.Array]:
    """qpos, qvel with the lifted objects [K] at rest at their parking spots (removed from the scene)."""
    k = len(qadr)
    spot = jnp.stack([PARK_XY[0] + PARK_STEP * jnp.arange(k), jnp.full(k, PARK_XY[1]),
                      jnp.full(k, 1e-3), jnp.ones(k), jnp.zeros(k), jnp.zeros(k), jnp.zeros(k)], -1)
    idx = jnp.asarray(qadr)[:, None] + jnp.arange(7)[None, :]
    qpos = qpos.at[idx].set(jnp.where(lifted[:, None], spot.astype(qpos.dtype), qpos[idx]))
    vidx = jnp.asarray(dofs).reshape(k, 6)
    qvel = qvel.at[vidx].set(jnp.where(lifted[:, None], 0.0, qvel[vidx]))
    return qpos, qvel


def arm_at_start(qpos: jax.Array, qvel: jax.Array, q_start: jax.Array) -> tuple[jax.Array, jax.Array]:
    """qpos, qvel with the arm at the start pose (z_max), fingers open, at rest."""
    qpos = qpos.at[:7].set(q_start.astype(qpos.dtype)).at[7:9].set(robot.FINGER_MAX)
    return qpos, qvel.at[:9].set(0.0)


def on_table(obj_xy: jax.Array) -> jax.Array:
    """[K] bool: objects not parked."""
    return jnp.linalg.norm(obj_xy, axis=-1) < IN_WORKSPACE


SimConfigLike = object  # sim.env.SimConfig (not imported: env imports this module)
