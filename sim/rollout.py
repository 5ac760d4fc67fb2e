"""One jitted batched closed-loop grasp episode: vmap(envs) x scan(control) x scan(physics)."""
from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from mujoco import mjx

from hrg_jax.digest import source_digest
from sim import controller as C
from sim import env as E
from sim import handling as H
from sim import robot
from sim import tasks
from sim.perception import Perception


# jitted so its two call sites (descent, final phases) share one trace of mjx.step: halves
# the tracing time of a rollout, which dominates a compile-cache hit
physics = jax.jit(E.physics_step, static_argnums=(4,))


def _index(objects: E.ObjectIndex | np.ndarray) -> E.ObjectIndex:
    """An ObjectIndex from an index or bare qpos addresses (enough for the one-grasp task)."""
    if isinstance(objects, E.ObjectIndex):
        return objects
    none = np.zeros(0, np.int64)
    return E.ObjectIndex(none, none, none, np.asarray(objects))


def make_attempt(cfg: E.SimConfig, idx: E.ObjectIndex, perception: Perception, *,
                 open_loop: bool = False) -> Callable[..., tuple[E.State, C.CtrlState, jax.Array]]:
    """Pure single-env attempt fn(model, params, state, q_start, net, a, moving) -> (state, ctrl,
    view_xyz): start at z_max, perceive, descend (objects moving as params.move_*[a], drift),
    align, close, lift, hold. moving [K]: the objects still on the table."""
    dt = cfg.control_dt
    fast = cfg.approach_speed * dt
    max_psi = C.MAX_PSI_RATE * dt
    qadr = idx.qadr

    def attempt(m: mjx.Model, params: E.Params, state: E.State, q_start: jax.Array, net: Any,
                a: jax.Array, moving: jax.Array) -> tuple[E.State, C.CtrlState, jax.Array]:
        qpos, qvel = H.arm_at_start(state.data.qpos, state.data.qvel, q_start)
        opened = jnp.asarray(robot.FINGER_MAX)
        state = state.replace(data=state.data.replace(qpos=qpos, qvel=qvel), q_cmd=q_start, grip=opened,
                              obj_z0=E.object_heights(state, qadr))
        # one settling control step at the start pose (also computes the first viewpoint's poses)
        state = physics(m, state, q_start, opened, cfg.substeps)
        ctrl = C.initial_ctrl(q_start)
        move_t, move_d = params.move_t[a], params.move_d[a]

        def control(carry: tuple, goal: jax.Array, rate: float, grip: jax.Array) -> tuple:
            state, ctrl = carry
            ctrl, q = C.control_step(ctrl, state.q_cmd, goal, rate, rate, max_psi)
            return physics(m, state, q, grip, cfg.substeps), ctrl

        def perceive(state: E.State, ctrl: C.CtrlState, look: jax.Array) -> tuple:
            plan, look_new = perception.plan(perception.observe_mjx(m, state.data), params, net)
            return C.merge(ctrl, plan), jnp.where(plan.valid, look_new, look)

        def approach(carry: tuple, t: jax.Array) -> tuple[tuple, None]:
            state, ctrl, look = carry
            # --move / --drift: the hand (or conveyor) moves the objects in the physics state
            delta = H.motion_delta(move_t, move_d, params.drift, t, moving & ~state.failed, cfg.move_steps, dt)
            state = state.replace(data=state.data.replace(qpos=H.shift_objects(state.data.qpos, delta, qadr)))
            goal = C.approach_goal(ctrl, look, cfg.pregrasp_offset)
            state, ctrl = control((state, ctrl), goal, fast, opened)
            return (state, ctrl, look), None

        def view(carry: tuple, v: jax.Array) -> tuple[tuple, jax.Array]:
            state, ctrl, look = carry
            if not open_loop:  # paper §III-C: call the network again at each new viewpoint
                ctrl, look = perceive(state, ctrl, look)
            steps = v * cfg.steps_per_view + jnp.arange(cfg.steps_per_view)
            carry, _ = jax.lax.scan(approach, (state, ctrl, look), steps)
            return carry, ctrl.latest.xyz

        look = ctrl.cart[:2]
        if open_loop:  # --mode open / oracle-open: predict once at z_max, then execute blind
            ctrl, look = perceive(state, ctrl, look)
        (state, ctrl, _), view_xyz = jax.lax.scan(view, (state, ctrl, look), jnp.arange(cfg.views))

        goals, rates, grips = C.final_schedule(cfg, ctrl.best)
        final = lambda c, x: (control(c, *x), None)
        state, ctrl = jax.lax.scan(final, (state, ctrl), (goals, rates, grips))[0]
        return state, ctrl, view_xyz

    return attempt


def make_episode(cfg: E.SimConfig, objects: E.ObjectIndex | np.ndarray, perception: Perception, *,
                 open_loop: bool = False) -> Callable[..., dict[str, jax.Array]]:
    """Pure single-env episode fn(model, params, q_start, net_args) -> outcome dict of the task
    cfg.task (sim.tasks): its attempts, each make_attempt's (objects: an ObjectIndex, or the qpos
    addresses alone where the task needs no more)."""
    idx = _index(objects)
    attempt = make_attempt(cfg, idx, perception, open_loop=open_loop)
    return tasks.get(cfg.task).mjx_episode(cfg, idx, attempt)


def make_rollout(cfg: E.SimConfig, objects: E.ObjectIndex | np.ndarray, perception: Perception, in_axes: Any, *,
                 open_loop: bool = False) -> Callable[..., dict[str, jax.Array]]:
    """The whole batch as one jitted fn(batched_model, params[B], q_start, net_args)."""
    episode = make_episode(cfg, objects, perception, open_loop=open_loop)
    return jax.jit(jax.vmap(episode, in_axes=(in_axes, 0, None, None)))


def env_sharding() -> NamedSharding:
    """Shard a leading env axis over every process's devices (each process a contiguous block)."""
    devices = sorted(jax.devices(), key=lambda d: (d.process_index, d.id))
    return NamedSharding(Mesh(np.array(devices), ("env",)), PartitionSpec("env"))


def local_rows(num_envs: int) -> tuple[int, int]:
    """Rows [lo, hi) of a num_envs batch that this process's devices hold under env_sharding."""
    index = env_sharding().addressable_devices_indices_map((num_envs,))
    lo = min(i[0].indices(num_envs)[0] for i in index.values())
    hi = max(i[0].indices(num_envs)[1] for i in index.values())
    return lo, hi


def _put(x: Any, sharding: NamedSharding, num_envs: int | None = None) -> jax.Array:
    """This process's part of a global array: its rows of an env-batched leaf (num_envs given)
    or the whole of a replicated one; single-process placement is a plain device_put."""
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    x = np.asarray(x)
    shape = x.shape if num_envs is None else (num_envs,) + x.shape[1:]
    return jax.make_array_from_process_local_data(sharding, x, shape)


def shard_envs(model: mjx.Model, in_axes: Any, params: E.Params,
               num_envs: int | None = None) -> tuple[mjx.Model, E.Params]:
    """Place batched model fields and params env-sharded over all devices (issue 6 §4). With
    several processes, model and params hold this process's rows (local_rows) of a batch of
    num_envs; every process passes the same unbatched fields."""
    sh = env_sharding()
    if len(sh.mesh.devices.ravel()) == 1:
        return model, params
    n = num_envs if jax.process_count() > 1 else None
    rep = NamedSharding(sh.mesh, PartitionSpec())
    fields = {f: _put(getattr(model, f), sh, n) for f in E.RANDOMISED_FIELDS}
    model = jax.tree_util.tree_map(lambda x: _put(x, rep), model.tree_replace({f: None for f in fields}))
    return model.tree_replace(fields), jax.tree_util.tree_map(lambda x: _put(x, sh, n), params)


def replicate(tree: Any) -> Any:
    """Put a pytree (network variables, start pose) on every device of every process."""
    sh = env_sharding()
    if tree is None or len(sh.mesh.devices.ravel()) == 1:
        return tree
    rep = NamedSharding(sh.mesh, PartitionSpec())
    return jax.tree_util.tree_map(lambda x: _put(x, rep), tree)


def gather(out: dict[str, jax.Array]) -> dict[str, np.ndarray]:
    """Outcome arrays sharded over all processes' devices -> whole numpy arrays on every process."""
    if jax.process_count() == 1:
        return jax.device_get(out)
    from jax.experimental import multihost_utils

    return {k: np.asarray(v) for k, v in multihost_utils.process_allgather(out, tiled=True).items()}


def program_key(cfg: E.SimConfig, template: mujoco.MjModel, perception: Perception, open_loop: bool,
                leaves: list[Any]) -> str:
    """Digest of what the traced rollout depends on: config, the template model's structure and
    values (MJX reads many as trace-time constants), perception, argument shapes, shardings,
    library versions and our own source code."""
    import jaxlib

    buf = np.zeros(mujoco.mj_sizeModel(template), np.uint8)
    mujoco.mj_saveModel(template, None, buf)
    h = hashlib.sha256(buf.tobytes())
    spec = [repr(cfg), perception.kind, perception.key, str(open_loop), jax.__version__, jaxlib.__version__,
            mujoco.__version__, str(jax.local_devices()), str(jax.devices()),
            source_digest(("sim", "hrg_jax"), Path(__file__).resolve().parents[1])]
    spec += [f"{np.shape(x)}:{jnp.result_type(x)}:{getattr(x, 'sharding', None)}" for x in leaves]
    h.update("\n".join(spec).encode())
    return h.hexdigest()[:32]


def compile_rollout(cfg: E.SimConfig, template: mujoco.MjModel, qadr: np.ndarray, perception: Perception,
                    in_axes: Any, args: tuple, *, open_loop: bool = False,
                    cache_dir: Path | None = None) -> tuple[Callable[..., dict[str, jax.Array]], dict[str, Any]]:
    """make_rollout, traced and compiled for `args` = (batched_model, params, q_start, net_args).

    Tracing the vmapped MJX episode takes tens of seconds even when the persistent
    compilation cache holds the compiled program (docs/SIM_TASKS.md). With cache_dir, the traced program is stored
    as a jax.export artefact keyed by program_key, so a later run with the same key skips the
    trace: it deserialises the StableHLO and compiles it (a persistent-cache hit). Returns
    (fn(*args) -> outcome dict, timings {"trace_s", "compile_s", "export_cache"}).
    """
    leaves, treedef = jax.tree_util.tree_flatten(args)
    t0 = time.perf_counter()
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"rollout_{program_key(cfg, template, perception, open_loop, leaves)}.jaxexport"
    status = "off"
    if path is not None and path.is_file():
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
        lowered = jax.jit(exported.call).lower(*leaves)
        status = "hit"
    else:
        fn = make_rollout(cfg, E.object_index(template, cfg), perception, in_axes, open_loop=open_loop)
        flat = jax.jit(lambda *xs: fn(*jax.tree_util.tree_unflatten(treedef, xs)))
        if path is None:
            lowered = flat.lower(*leaves)
        else:
            exported = jax.export.export(flat)(*leaves)
            if jax.process_index() == 0:  # several processes trace the same program: one writes it
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.tmp")
                tmp.write_bytes(exported.serialize())
                tmp.replace(path)  # atomic: a killed run leaves no half-written artefact
            lowered = jax.jit(exported.call).lower(*leaves)
            status = "miss"
    trace_s = time.perf_counter() - t0
    compiled = lowered.compile()  # a persistent compilation-cache hit makes this a load
    timings = {"trace_s": trace_s, "compile_s": time.perf_counter() - t0, "export_cache": status}

    def run(*call_args: Any) -> dict[str, jax.Array]:
        return compiled(*jax.tree_util.tree_leaves(call_args))

    return run, timings
