"""What an attempt perceives: a viewpoint -> a grasp plan, shared by the MJX and native paths.

A ``Perception`` pairs an observation of the physics state (MJX here; sim.native reads the same
layout from C MuJoCo) with a pure planner. The network's perception (the eye-in-hand camera and
the deployable predictor's core) is built by sim.camera; the oracle's, from the true object
poses, here.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from sim import controller as C
from sim import env as E
from sim import handling as H


@dataclasses.dataclass(frozen=True)
class Perception:
    """A viewpoint -> plan: `observe_mjx(m, d)` (or sim.native's C twin) then the shared
    `plan(obs, params, net) -> (Plan, look_xy)`; look_xy is where the descent steers."""

    observe_mjx: Callable[[mjx.Model, mjx.Data], Any]
    plan: Callable[[Any, E.Params, Any], tuple[C.Plan, jax.Array]]
    body: int  # object 0's body
    kind: str  # "oracle" | "network"
    key: str = ""  # everything that shapes the traced program (keys the exported-program cache)
    bodies: tuple[int, ...] = ()  # oracle: every object's body, in slot order
    # network: the maps its plan decodes, maps(depth [H, W], net) -> {pos, cos, sin, width} [H, W]
    maps: Callable[[Any, Any], dict[str, jax.Array]] | None = None


def oracle_perception(bodies: int | Sequence[int]) -> Perception:
    """Plans from the true pose of the first object still on the table that has a grasp
    (--mode oracle: a ceiling, and for tests); with every object present, object 0."""
    bodies = (int(bodies),) if np.ndim(bodies) == 0 else tuple(int(b) for b in bodies)
    rows = np.asarray(bodies)

    def observe(m: mjx.Model, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        return d.xpos[rows], d.xmat[rows].reshape(-1, 3, 3)

    def plan(obs: tuple[jax.Array, jax.Array], params: E.Params, _: Any) -> tuple[C.Plan, jax.Array]:
        pos, mat = obs
        grasp = params.grasp[: len(bodies)]
        ok = H.on_table(pos[:, :2]) & jnp.all(jnp.isfinite(grasp), axis=-1)
        k = jnp.argmax(ok)  # the first candidate in slot order
        p = C.oracle_plan(pos[k], mat[k], grasp[k])
        p = p.replace(valid=p.valid & ok[k], quality=jnp.where(ok[k], p.quality, -1.0))
        return p, p.xyz[:2]

    return Perception(observe, plan, bodies[0], "oracle", f"oracle bodies={bodies}", bodies)
