"""Pure batched grasp environment: scene, per-env randomisation, reset and physics step."""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from sim import robot


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """One closed-loop grasp episode: scene ranges, timing (control steps of substeps x 5 ms)."""

    num_objects: int = 1
    start_height: float = 0.45  # z_max: TCP height above the table at the start (paper §III-C)
    substeps: int = 8  # physics steps per control step (40 ms control period)
    views: int = 6  # viewpoints during the descent (network called at each, paper §III-C)
    steps_per_view: int = 5  # control steps between viewpoints
    descend_steps: int = 20  # final descent from the last viewpoint to the grasp height
    close_steps: int = 10
    lift_steps: int = 20
    hold_steps: int = 25  # 1 s hold at 40 ms per step (success rule, issue 6 §3)
    approach_speed: float = 0.3  # m/s, horizontal and vertical during the descent
    final_speed: float = 0.1  # m/s in the final approach (Multi-View Picking: 0.05, REFERENCE §8)
    pregrasp_offset: float = 0.05  # m above the grasp height at the last viewpoint
    lift_height: float = 0.15
    success_height: float = 0.08  # object >= 8 cm above its start after the hold
    half_xy: tuple[float, float] = (0.015, 0.025)  # box half extents (m), opening <= 0.08 m
    half_z: tuple[float, float] = (0.02, 0.035)
    friction: tuple[float, float] = (0.7, 1.2)
    mass: tuple[float, float] = (0.05, 0.2)
    spawn_radius: float = 0.05  # single-object scenes: centre jitter around (0, 0)
    ring_radius: float = 0.1  # multi-object scenes: objects on a ring around the centre
    max_contact_points: int = -1  # a cap below the real count made MJX grasps slip (issue 6)

    @property
    def control_dt(self) -> float:
        """Seconds per control step."""
        return self.substeps * 0.005

    @property
    def episode_steps(self) -> int:
        """Control steps per episode."""
        return (self.views * self.steps_per_view + self.descend_steps + self.close_steps
                + self.lift_steps + self.hold_steps)


@struct.dataclass
class Params:
    """Per-env randomised scene parameters (leading env axis when batched)."""

    half: jax.Array  # [K, 3] box half extents
    friction: jax.Array  # [K] sliding friction
    mass: jax.Array  # [K]
    xy: jax.Array  # [K, 2] spawn position
    yaw: jax.Array  # [K]


@struct.dataclass
class State:
    """Physics plus the joint/gripper commands and the failure flag of one env."""

    data: mjx.Data
    q_cmd: jax.Array  # [7] commanded arm joints
    grip: jax.Array  # [] commanded finger position (0 closed .. 0.04 open)
    obj_z0: jax.Array  # [K] object heights at reset
    failed: jax.Array  # [] bool: physics blew up (NaN), env frozen


def objects_xml(num_objects: int) -> str:
    """Free box bodies obj0..objK-1 (sizes, friction, poses overwritten per env)."""
    c, a = robot.OBJECT_BITS
    return "".join(
        f'<body name="obj{k}" pos="{0.3 * k} 0.5 0.03"><freejoint name="obj{k}_joint"/>'
        f'<geom name="obj{k}_geom" type="box" size="0.02 0.02 0.02" mass="0.1" condim="3" '
        f'friction="1 0.02 0.001" contype="{c}" conaffinity="{a}" material="object"/></body>'
        for k in range(num_objects)
    )


def build_model(cfg: SimConfig) -> mujoco.MjModel:
    """Compiled MuJoCo model of the Panda, the table and cfg.num_objects box objects."""
    xml = robot.scene_xml("", objects_xml(cfg.num_objects), max_contact_points=cfg.max_contact_points)
    return mujoco.MjModel.from_xml_string(xml)


def object_ids(m: mujoco.MjModel, num_objects: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body ids, geom ids and qpos addresses of the objects."""
    bodies = np.array([m.body(f"obj{k}").id for k in range(num_objects)])
    geoms = np.array([m.geom(f"obj{k}_geom").id for k in range(num_objects)])
    qadr = np.array([m.jnt_qposadr[m.joint(f"obj{k}_joint").id] for k in range(num_objects)])
    return bodies, geoms, qadr


def sample_params(rng: jax.Array, cfg: SimConfig) -> Params:
    """Random object sizes, friction, masses and poses for one env (vmap over rng)."""
    k = cfg.num_objects
    keys = jax.random.split(rng, 6)
    u = lambda key, lo_hi, shape: jax.random.uniform(key, shape, minval=lo_hi[0], maxval=lo_hi[1])
    half = jnp.concatenate([u(keys[0], cfg.half_xy, (k, 2)), u(keys[1], cfg.half_z, (k, 1))], -1)
    if k == 1:
        xy = jax.random.uniform(keys[2], (1, 2), minval=-cfg.spawn_radius, maxval=cfg.spawn_radius)
    else:  # a ring with a random phase keeps objects apart without rejection sampling
        phase = jax.random.uniform(keys[2], (), maxval=2 * jnp.pi)
        ang = phase + 2 * jnp.pi * jnp.arange(k) / k
        xy = cfg.ring_radius * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
    yaw = jax.random.uniform(keys[3], (k,), minval=-jnp.pi, maxval=jnp.pi)
    return Params(half, u(keys[4], cfg.friction, (k,)), u(keys[5], cfg.mass, (k,)), xy, yaw)


def box_inertia(half: jax.Array, mass: jax.Array) -> jax.Array:
    """Principal inertia of a solid box from half extents [..., 3] and mass [...]."""
    sq = half ** 2
    return mass[..., None] / 3 * jnp.stack([sq[..., 1] + sq[..., 2], sq[..., 0] + sq[..., 2],
                                            sq[..., 0] + sq[..., 1]], -1)


def apply_params(m: mjx.Model, params: Params, bodies: np.ndarray, geoms: np.ndarray) -> mjx.Model:
    """Model with one env's object sizes, friction and masses written in."""
    return m.tree_replace({
        "geom_size": m.geom_size.at[geoms].set(params.half),
        "geom_rbound": m.geom_rbound.at[geoms].set(jnp.linalg.norm(params.half, axis=-1)),
        "geom_friction": m.geom_friction.at[geoms, 0].set(params.friction),
        "body_mass": m.body_mass.at[bodies].set(params.mass),
        "body_inertia": m.body_inertia.at[bodies].set(box_inertia(params.half, params.mass)),
    })


RANDOMISED_FIELDS = ("geom_size", "geom_rbound", "geom_friction", "body_mass", "body_inertia")


def batch_model(m: mjx.Model, params: Params, bodies: np.ndarray, geoms: np.ndarray) -> tuple[mjx.Model, Any]:
    """Batched MJX model (randomised fields carry a leading env axis) and its vmap in_axes."""
    fields = jax.vmap(
        lambda p: {f: getattr(apply_params(m, p, bodies, geoms), f) for f in RANDOMISED_FIELDS}
    )(params)
    in_axes = jax.tree_util.tree_map(lambda _: None, m).tree_replace({f: 0 for f in RANDOMISED_FIELDS})
    return m.tree_replace(fields), in_axes


def initial_qpos(m_nq: int, q_arm: jax.Array, params: Params, qadr: np.ndarray) -> jax.Array:
    """Full qpos: arm joints, fingers open, objects resting on the table at their poses."""
    qpos = jnp.zeros(m_nq).at[:7].set(q_arm).at[7:9].set(robot.FINGER_MAX)
    z = params.half[:, 2] + 1e-3
    quat = jnp.stack([jnp.cos(params.yaw / 2), 0 * params.yaw, 0 * params.yaw,
                      jnp.sin(params.yaw / 2)], -1)
    obj = jnp.concatenate([params.xy, z[:, None], quat], -1)  # [K, 7]
    idx = jnp.asarray(qadr)[:, None] + jnp.arange(7)[None, :]
    return qpos.at[idx].set(obj)


def reset(m: mjx.Model, params: Params, q_start: jax.Array, qadr: np.ndarray) -> State:
    """Env state at the start pose q_start with its objects placed (pure; kinematics not yet
    computed: step it once, as sim.rollout and sim.native do, before reading poses)."""
    qpos = initial_qpos(m.nq, q_start, params, qadr)
    ctrl = jnp.concatenate([q_start, jnp.array([robot.FINGER_MAX])])
    # no mjx.forward here: the rollout's first (settling) control step computes kinematics
    # with the already-traced mjx.step, which saves a whole trace of the forward pipeline
    d = mjx.make_data(m).replace(qpos=qpos, ctrl=ctrl)
    z0 = params.half[:, 2] + 1e-3
    return State(d, q_start, jnp.asarray(robot.FINGER_MAX), z0, jnp.asarray(False))


def physics_step(m: mjx.Model, state: State, q_cmd: jax.Array, grip: jax.Array, substeps: int) -> State:
    """Hold (q_cmd, grip) for `substeps` physics steps; a NaN freezes this env as failed."""
    ctrl = jnp.concatenate([q_cmd, grip[None]])
    d0 = state.data.replace(ctrl=ctrl)

    def sub(d: mjx.Data, _: None) -> tuple[mjx.Data, None]:
        return mjx.step(m, d), None

    d1, _ = jax.lax.scan(sub, d0, None, length=substeps)
    ok = jnp.all(jnp.isfinite(d1.qpos)) & jnp.all(jnp.isfinite(d1.qvel)) & ~state.failed
    # select, not lax.cond: under vmap a cond runs both branches anyway (issue 6 §4)
    d = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), d1, state.data)
    return state.replace(data=d, q_cmd=q_cmd, grip=grip, failed=~ok)


def object_heights(state: State, qadr: np.ndarray) -> jax.Array:
    """Object z positions [K]."""
    return state.data.qpos[jnp.asarray(qadr) + 2]


def finger_opening(state: State) -> jax.Array:
    """Distance between the finger pads (m)."""
    return state.data.qpos[7] + state.data.qpos[8]


def success(state: State, qadr: np.ndarray, cfg: SimConfig) -> jax.Array:
    """Lifted >= success_height above its start, fingers not closed on nothing, no NaN."""
    lifted = jnp.max(object_heights(state, qadr) - state.obj_z0) >= cfg.success_height
    holding = finger_opening(state) > 0.004
    return lifted & holding & ~state.failed


def params_from_scenes(seed: int, num_envs: int, cfg: SimConfig) -> Params:
    """Per-env box scenes from THE scene generator (hrg_jax.scenes), seeded per env.

    The batched MJX model needs one structure, so every env holds cfg.num_objects boxes; a
    scene with fewer placed objects parks the rest outside the workspace.
    """
    from hrg_jax import scenes

    sc = scenes.SceneConfig(min_objects=cfg.num_objects, max_objects=cfg.num_objects, kinds=("box",),
                            half_size=cfg.half_xy, half_height=cfg.half_z, friction=cfg.friction)
    k = cfg.num_objects
    half, fric, mass = np.zeros((num_envs, k, 3)), np.ones((num_envs, k)), np.ones((num_envs, k))
    xy, yaw = np.zeros((num_envs, k, 2)), np.zeros((num_envs, k))
    for i in range(num_envs):
        scene = scenes.sample_scene(np.random.default_rng([seed, i]), sc)
        for j in range(k):
            if j < len(scene.objects):
                o = scene.objects[j]
                half[i, j], fric[i, j], yaw[i, j] = o.size[:3], o.friction, o.yaw
                xy[i, j] = o.pos[:2]
            else:  # parked off the workspace
                half[i, j], xy[i, j] = (0.02, 0.02, 0.02), (0.4, 0.4 + 0.1 * j)
            mass[i, j] = sc.density * 8 * np.prod(half[i, j])
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return Params(f32(half), f32(fric), f32(mass), f32(xy), f32(yaw))
