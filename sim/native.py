"""The same episodes on native MuJoCo: mujoco.rollout physics (C, threads), JAX controller and
network batched per control step (--physics native), for CPU speed and env-by-env cross-checks."""
from __future__ import annotations

import copy
import functools
import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import rollout as mj_rollout

from sim import camera as cam
from sim import controller as C
from sim import env as E
from sim import robot
from sim import handling as H
from sim import tasks
from sim.perception import Perception

SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS


@struct.dataclass
class _Qpos:
    """Just the qpos of a native state, shaped like mjx.Data for the shared outcome()."""

    qpos: jax.Array


def env_models(mj: mujoco.MjModel, params: E.Params, idx: E.ObjectIndex) -> list[mujoco.MjModel]:
    """One MjModel per env with its object rows written in (as env.apply_params does on MJX).

    The template's compile-time shortcuts for the objects (same-frame and simple-body flags)
    are switched off, as they depend on the sizes each env overwrites; so is the midphase,
    whose per-body bounding-volume trees hold the template's part boxes: with them, pads
    missed contacts with an L or T larger than its placeholder (native oracle T 20/32 -> 32/32)."""
    template = copy.deepcopy(mj)
    template.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    template.body_sameframe[idx.bodies] = 0
    template.geom_sameframe[idx.geoms] = 0
    template.body_simple[idx.bodies] = 0
    template.dof_simplenum[idx.dofs] = 0
    fields = jax.device_get(params.fields)
    out = []
    for i in range(params.yaw.shape[0]):
        m = copy.deepcopy(template)
        for f, v in fields.items():
            getattr(m, f)[idx.rows(f)] = v[i]
        out.append(m)
    return out


class NativeBatch:
    """B envs on C MuJoCo, stepped together by mujoco.rollout in a thread pool."""

    def __init__(self, cfg: E.SimConfig, mj: mujoco.MjModel, params: E.Params, q_start: np.ndarray,
                 nthread: int | None = None) -> None:
        self.cfg = cfg
        self.index = E.object_index(mj, cfg)
        self.qadr = self.index.qadr
        self.models = env_models(mj, params, self.index)
        n = len(self.models)
        nthread = nthread or min(n, os.cpu_count() or 1)
        self.datas = [mujoco.MjData(mj) for _ in range(nthread)]
        self.scratch = mujoco.MjData(mj)
        qpos = np.asarray(jax.vmap(lambda p: E.initial_qpos(mj.nq, jnp.asarray(q_start), p, self.qadr))(params))
        size = mujoco.mj_stateSize(mj, SPEC)
        self.state = np.zeros((n, size))
        for i, m in enumerate(self.models):
            d = self.scratch
            mujoco.mj_resetData(m, d)
            d.qpos[:] = qpos[i]
            mujoco.mj_forward(m, d)
            mujoco.mj_getState(m, d, self.state[i], SPEC)
        self.z0 = np.full(np.shape(params.yaw), E.REST_Z)
        self.failed = np.zeros(n, bool)
        self.pool = mj_rollout.Rollout(nthread=nthread if nthread > 1 else 0)

    @property
    def qpos(self) -> np.ndarray:
        """Joint positions [B, nq] (FULLPHYSICS state = time, qpos, qvel, ...)."""
        return self.state[:, 1:1 + self.models[0].nq]

    def step(self, q_cmd: np.ndarray, grip: np.ndarray) -> None:
        """Hold the commands for cfg.substeps physics steps; NaN envs are frozen as failed."""
        ctrl = np.concatenate([q_cmd, grip[:, None]], -1).astype(np.float64)
        ctrl = np.repeat(ctrl[:, None], self.cfg.substeps, axis=1)
        states, _ = self.pool.rollout(self.models, self.datas, self.state, ctrl,
                                      nstep=self.cfg.substeps)
        new = states[:, -1]
        ok = np.all(np.isfinite(new), axis=1) & ~self.failed
        self.state = np.where(ok[:, None], new, self.state)
        self.failed |= ~ok

    def observe(self, perception: Perception, intr: Any) -> Any:
        """Batched observation in the layout perception.plan expects (oracle or camera)."""
        obs = []
        for i, m in enumerate(self.models):
            d = self.scratch
            mujoco.mj_setState(m, d, self.state[i], SPEC)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_camlight(m, d)
            if perception.kind == "oracle":
                b = list(perception.bodies or (perception.body,))
                obs.append((d.xpos[b].copy(), d.xmat[b].reshape(-1, 3, 3).copy()))
            else:
                cid = m.camera(cam.CAMERA).id
                obs.append((cam.depth_native(m, d, cid, intr), d.cam_xpos[cid].copy(),
                            d.cam_xmat[cid].reshape(3, 3).copy()))
        return jax.tree_util.tree_map(lambda *x: jnp.asarray(np.stack(x), jnp.float32), *obs)

    @property
    def qvel(self) -> np.ndarray:
        """Joint velocities [B, nv] (a view into the state)."""
        nq = self.models[0].nq
        return self.state[:, 1 + nq:1 + nq + self.models[0].nv]

    def heights(self) -> np.ndarray:
        """Object z positions [B, K]."""
        return self.qpos[:, self.qadr + 2].copy()

    def start_attempt(self, q_start: np.ndarray) -> None:
        """Arm at the start pose, fingers open, at rest; object heights recorded (as sim.handling.arm_at_start)."""
        keep = self.failed  # a failed env stays frozen
        qpos, qvel = self.qpos, self.qvel
        qpos[~keep, :7] = q_start
        qpos[~keep, 7:9] = robot.FINGER_MAX
        qvel[~keep, :9] = 0.0
        self.z0 = self.heights()

    def shift(self, delta: np.ndarray) -> None:
        """Move each object's x, y by delta [B, K, 2] (sim.handling.shift_objects)."""
        for j in range(2):
            self.qpos[:, self.qadr + j] += delta[..., j]

    def park(self, lifted: np.ndarray) -> None:
        """Lifted objects [B, K] at rest at their parking spots (sim.handling.park_objects)."""
        qpos, qvel = self.qpos, self.qvel
        for k, a in enumerate(self.qadr):
            rows = lifted[:, k]
            spot = [H.PARK_XY[0] + H.PARK_STEP * k, H.PARK_XY[1], 1e-3, 1.0, 0.0, 0.0, 0.0]
            qpos[rows, a:a + 7] = spot
            qvel[np.ix_(rows, self.index.dofs[6 * k:6 * k + 6])] = 0.0

    def snapshot(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(state, failed, z0) copies, to restore envs whose round has ended."""
        return self.state.copy(), self.failed.copy(), self.z0.copy()

    def restore(self, snap: tuple[np.ndarray, np.ndarray, np.ndarray], keep: np.ndarray) -> None:
        """Put back the snapshot of envs `keep` [B] (finished rounds: they stay as they were)."""
        self.state[keep], self.failed[keep], self.z0[keep] = snap[0][keep], snap[1][keep], snap[2][keep]

    def as_state(self, q_cmd: jax.Array) -> E.State:
        """The batch as the E.State the tasks' outcome functions read (qpos only)."""
        n = len(self.models)
        return E.State(_Qpos(jnp.asarray(self.qpos, jnp.float32)), q_cmd, jnp.zeros(n),
                       jnp.asarray(self.z0, jnp.float32), jnp.asarray(self.failed))

    def close(self) -> None:
        """Stop the thread pool."""
        self.pool.close()


@functools.lru_cache(maxsize=16)
def _jitted(cfg: E.SimConfig, perception: Perception) -> tuple[Any, ...]:
    """Batched jitted controller pieces, built once per (config, perception): a second
    run_native call neither retraces nor recompiles."""
    dt = cfg.control_dt
    fast, max_psi = cfg.approach_speed * dt, C.MAX_PSI_RATE * dt
    plan_b = jax.jit(jax.vmap(perception.plan, in_axes=(0, 0, None)))
    merge_b = jax.jit(jax.vmap(C.merge))
    approach_b = jax.jit(jax.vmap(lambda c, q, look: C.control_step(
        c, q, C.approach_goal(c, look, cfg.pregrasp_offset), fast, fast, max_psi)))
    phase_b = jax.jit(jax.vmap(lambda c, q, g, r: C.control_step(c, q, g, r, r, max_psi)))
    init_b = jax.jit(jax.vmap(C.initial_ctrl))
    sched_b = jax.jit(jax.vmap(lambda b: C.final_schedule(cfg, b)))
    delta_b = jax.jit(jax.vmap(lambda mt, md, dr, t, mv: H.motion_delta(mt, md, dr, t, mv, cfg.move_steps, dt),
                               in_axes=(0, 0, 0, None, 0)))
    return plan_b, merge_b, approach_b, phase_b, init_b, sched_b, delta_b


def run_native(cfg: E.SimConfig, mj: mujoco.MjModel, params: E.Params, q_start: np.ndarray,
               perception: Perception, net: Any = None, *, intr: Any = None,
               open_loop: bool = False, on_step: Any = None, on_view: Any = None) -> dict[str, np.ndarray]:
    """The episode of sim.rollout.make_episode (the task cfg.task, sim.tasks) with C physics;
    returns the same outcome dict. on_step(batch, ctrl), if given, is called after every
    control step (used by sim.render); on_view(obs, plan) after every viewpoint's prediction
    with the batch's observation and plans (used by sim.views)."""
    batch = NativeBatch(cfg, mj, params, q_start)

    def attempt(a: int, moving: np.ndarray) -> tuple[C.CtrlState, jax.Array]:
        return _attempt(batch, cfg, params, q_start, perception, net, intr, open_loop, a, moving, on_step, on_view)

    try:
        return tasks.get(cfg.task).native_episode(batch, cfg, q_start, attempt)
    finally:
        batch.close()


def _attempt(batch: NativeBatch, cfg: E.SimConfig, params: E.Params, q_start: np.ndarray, perception: Perception,
             net: Any, intr: Any, open_loop: bool, a: int, moving: np.ndarray,
             on_step: Any, on_view: Any = None) -> tuple[C.CtrlState, jax.Array]:
    """One attempt of every env of the batch (sim.rollout.make_attempt): (ctrl, q_cmd)."""
    plan_b, merge_b, approach_b, phase_b, init_b, sched_b, delta_b = _jitted(cfg, perception)
    n = len(batch.models)
    batch.start_attempt(np.asarray(q_start))
    q_cmd = jnp.tile(jnp.asarray(q_start, jnp.float32), (n, 1))
    ctrl = init_b(q_cmd)
    look = ctrl.cart[:, :2]
    move_t, move_d = params.move_t[:, a], params.move_d[:, a]

    def perceive(ctrl: C.CtrlState, look: jax.Array) -> tuple[C.CtrlState, jax.Array]:
        obs = batch.observe(perception, intr)
        plan, look_new = plan_b(obs, params, net)
        if on_view is not None:
            on_view(obs, plan)
        return merge_b(ctrl, plan), jnp.where(plan.valid[:, None], look_new, look)

    opened = np.full(n, robot.FINGER_MAX)
    batch.step(np.asarray(q_cmd), opened)  # the settling control step of sim.rollout
    if open_loop:
        ctrl, look = perceive(ctrl, look)
    still = bool(np.any(params.move_d)) or bool(np.any(params.drift))
    for v in range(cfg.views):
        if not open_loop:
            ctrl, look = perceive(ctrl, look)
        for s in range(cfg.steps_per_view):
            if still:  # --move / --drift (sim.handling.motion_delta)
                delta = delta_b(move_t, move_d, params.drift, v * cfg.steps_per_view + s,
                                  moving & ~batch.failed[:, None])
                batch.shift(np.asarray(delta, np.float64))
            ctrl, q_cmd = approach_b(ctrl, q_cmd, look)
            batch.step(np.asarray(q_cmd), opened)
            if on_step is not None:
                on_step(batch, ctrl)
    goals, rates, grips = jax.device_get(sched_b(ctrl.best))
    for t in range(goals.shape[1]):
        ctrl, q_cmd = phase_b(ctrl, q_cmd, goals[:, t], rates[:, t])
        batch.step(np.asarray(q_cmd), np.asarray(grips[:, t]))
        if on_step is not None:
            on_step(batch, ctrl)
    return ctrl, q_cmd
