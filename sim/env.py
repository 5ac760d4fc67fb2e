"""Pure batched grasp environment: scene, per-env randomisation, reset and physics step."""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from hrg_jax.world import scenes
from hrg_jax.world.geometry import hull_mass
from hrg_jax.world.scene_config import SceneConfig
from sim import controller, handling, robot, tasks
from sim.oracle import MESH_PREFIX, oracle_grasp


# Object kinds the simulator builds: those of the scene world (hrg_jax.world) made of primitive parts (the
# irregular "U" channel is three boxes), and "mesh:<name>", an object of SimConfig.mesh_dir at
# its own size (YCB's convex parts). The generator's "prism", "wedge" and the other irregular
# kinds (blob, rock, ...) are convex meshes of random size: MJX fixes mesh vertices when the
# model is put on the device, so one batched model cannot give each env its own mesh size; a
# mesh object has one size, so slot k holds the same object in every env of a batch.
SIM_KINDS: tuple[str, ...] = ("box", "sphere", "capsule_lying", "capsule_standing", "L", "T", "U")
MESH_KINDS_MSG = ("the random-size mesh kinds (prism, wedge, blob, rock, rock_cluster, extrusion, mug, bowl, "
                  "pan) are not simulated: MJX fixes mesh vertices when the model goes to the device, so one "
                  "batched model cannot vary them per env; objects of a folder run as 'mesh:<name>' kinds "
                  "(sim.sweep --objects-dir)")
REST_Z = 1e-3  # object body frames (their bottoms) start this far above the table

# Model fields that differ between envs, and the rows they live in (object geoms, bodies, dofs).
# All come from compiling each env's own scene, so masses, inertias, centres of mass and the
# constraint weights are MuJoCo's own, the same on the MJX and native paths.
RANDOMISED_FIELDS: dict[str, str] = {
    "geom_size": "geoms", "geom_pos": "geoms", "geom_quat": "geoms", "geom_rbound": "geoms",
    "geom_aabb": "geoms", "geom_friction": "geoms",
    "body_mass": "bodies", "body_subtreemass": "bodies", "body_inertia": "bodies",
    "body_ipos": "bodies", "body_iquat": "bodies", "body_invweight0": "bodies",
    "dof_invweight0": "dofs", "dof_M0": "dofs",
}


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """One closed-loop grasp episode: scene ranges, timing (control steps of substeps x 5 ms)."""

    num_objects: int = 1
    # object kind of each slot, cycled over the slots: one batched MJX model needs one structure,
    # so slot k holds the same kind in every env (sizes, poses, friction and mass vary)
    kinds: tuple[str, ...] = ("box",)
    start_height: float = 0.45  # z_max: TCP height above the table at the start (paper §III-C)
    substeps: int = 8  # physics steps per control step (40 ms control period)
    views: int = 6  # viewpoints during the descent (network called at each, paper §III-C)
    # control steps between viewpoints; 0: enough for the descent from start_height to reach
    # the pre-grasp height of the lowest object at approach_speed (at least 5). A fixed count
    # left far starts (0.55 m) hanging above the objects when the final phases began.
    steps_per_view: int = 0
    descend_steps: int = 20  # final descent from the last viewpoint to the grasp height
    close_steps: int = 10
    lift_steps: int = 20
    hold_steps: int = 25  # 1 s hold at 40 ms per step (success rule, issue 6 §3)
    approach_speed: float = 0.3  # m/s, horizontal and vertical during the descent
    final_speed: float = 0.1  # m/s in the final approach (Multi-View Picking: 0.05, docs/FACTS.md §8)
    pregrasp_offset: float = 0.05  # m above the grasp height at the last viewpoint
    lift_height: float = 0.15
    success_height: float = 0.08  # object >= 8 cm above its start after the hold
    # scene ranges handed to hrg_jax.world.scenes (sized so every object fits the 8 cm opening)
    half_xy: tuple[float, float] = (0.015, 0.025)  # box horizontal half extents (m)
    half_z: tuple[float, float] = (0.02, 0.035)
    radius: tuple[float, float] = (0.015, 0.03)  # spheres and capsules
    capsule_half_length: tuple[float, float] = (0.015, 0.04)
    thickness: tuple[float, float] = (0.015, 0.03)  # arms of L and T shapes
    friction: tuple[float, float] = (0.7, 1.2)
    density: float = 500.0  # kg/m^3: 8-120 g objects
    workspace_half: float = 0.12  # object centres within +-w of the workspace centre
    max_contact_points: int = -1  # a cap below the real count made MJX grasps slip (issue 6)
    # mesh objects ("mesh:<name>" kinds): a folder of object folders (URDF + convex-part OBJ, as
    # YCB) or meshes, in metres; friction and mass (the URDF's, else friction's range and
    # density) are scaled per env by a factor uniform in 1 +- mesh_variation
    mesh_dir: str | None = None
    mesh_variation: float = 0.2
    # N a finger when the hand closes; 0: the position servo to closed, whose force shrinks with
    # the opening left (2-7 N a finger on 1-4 cm objects: too weak for a 0.6 kg bottle); with a
    # force the finger command ramps from open to the force target over the close phase
    grip_force: float = 0.0
    # a task of sim.tasks (paper §IV): "grasp" one attempt; "clear" repeats attempts until the
    # table is clear, max_failures consecutive failures or `attempts` attempts (VGN's clutter removal)
    task: str = "grasp"
    attempts: int = 1  # attempts per env (clear); 1 for grasp
    max_failures: int = 2
    move_steps: int = 5  # control steps a hand takes to displace an object (--move, 0.2 s)

    def __post_init__(self) -> None:
        bad = [k for k in self.kinds if k not in SIM_KINDS and not k.startswith(MESH_PREFIX)]
        if not self.kinds or bad:
            raise ValueError(f"SimConfig.kinds: {bad or 'empty'} not simulated; choose from {SIM_KINDS} "
                             f"or 'mesh:<name>' ({MESH_KINDS_MSG})")
        if any(k.startswith(MESH_PREFIX) for k in self.kinds):
            if not self.mesh_dir:
                raise ValueError("SimConfig.kinds 'mesh:<name>' needs SimConfig.mesh_dir (a folder of objects)")
            from hrg_jax.world import meshes

            names = meshes.library_names(self.scene_config())
            missing = [k for k in self.kinds if k.startswith(MESH_PREFIX) and k[len(MESH_PREFIX):] not in names]
            if missing:
                raise ValueError(f"SimConfig.kinds {missing}: not in {self.mesh_dir} (objects: {', '.join(names)})")
        if self.task not in tasks.names():
            raise ValueError(f"SimConfig.task: {self.task!r}; choose from {tasks.names()}")
        if self.attempts < 1 or self.max_failures < 1:
            raise ValueError(f"SimConfig: attempts {self.attempts} and max_failures {self.max_failures} must be >= 1")
        tasks.get(self.task).check(self)
        if self.steps_per_view <= 0:
            lowest = controller.MIN_TCP_Z + self.pregrasp_offset  # the lowest pre-grasp height
            steps = math.ceil((self.start_height - lowest) / (self.approach_speed * self.control_dt))
            object.__setattr__(self, "steps_per_view", max(5, math.ceil(steps / self.views)))

    def slot_kind(self, k: int) -> str:
        """Object kind of slot k (the same in every env)."""
        return self.kinds[k % len(self.kinds)]

    def scene_config(self) -> SceneConfig:
        """The scene world's ranges of this config."""
        return SceneConfig(
            min_objects=self.num_objects, max_objects=self.num_objects, kinds=self.kinds,
            workspace_half=self.workspace_half, half_size=self.half_xy, half_height=self.half_z,
            radius=self.radius, capsule_half_length=self.capsule_half_length,
            thickness=self.thickness, friction=self.friction, density=self.density,
            mesh_dir=self.mesh_dir, mesh_size=None, mesh_max_parts=64)

    @property
    def close_command(self) -> float:
        """The finger command of the close, lift and hold phases."""
        return robot.grip_close_command(self.grip_force)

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
    """Per-env scene (leading env axis when batched): model rows, start poses, oracle grasps."""

    fields: dict[str, jax.Array]  # RANDOMISED_FIELDS name -> values at that field's object rows
    xy: jax.Array  # [K, 2] object positions on the table
    yaw: jax.Array  # [K]
    grasp: jax.Array  # [K, 5] an antipodal grasp in the object frame: x, y, z, yaw, opening
    # object motion during the descent (sim.handling.draw_motion; zeros: objects stay put)
    move_t: jax.Array  # [A, K] control step of the descent at which a hand starts moving each object
    move_d: jax.Array  # [A, K, 2] its displacement (m), spread over cfg.move_steps control steps
    drift: jax.Array  # [K, 2] constant sliding velocity during the descent (m/s, conveyor)


@struct.dataclass
class State:
    """Physics plus the joint/gripper commands and the failure flag of one env."""

    data: mjx.Data
    q_cmd: jax.Array  # [7] commanded arm joints
    grip: jax.Array  # [] commanded finger position (0 closed .. 0.04 open)
    obj_z0: jax.Array  # [K] object heights at reset
    failed: jax.Array  # [] bool: physics blew up (NaN), env frozen


@dataclasses.dataclass(frozen=True)
class ObjectIndex:
    """Where the objects live in the model: body, geom and dof rows, free-joint qpos addresses."""

    bodies: np.ndarray  # [K]
    geoms: np.ndarray  # [sum of parts], slot by slot
    dofs: np.ndarray  # [6K]
    qadr: np.ndarray  # [K]

    def rows(self, field: str) -> np.ndarray:
        """Rows of a RANDOMISED_FIELDS field."""
        return getattr(self, RANDOMISED_FIELDS[field])


def _part_geom(name: str, part: Any, friction: float, density: float) -> tuple[str, str]:
    """One object part as (MJCF asset, geom) of the simulator (collision bits, shared material);
    a convex mesh part is a mesh asset of the same name."""
    c, a = robot.OBJECT_BITS
    common = (f'density="{density:.9g}" condim="3" friction="{friction:.6g} 0.02 0.001" contype="{c}" '
              f'conaffinity="{a}" material="object"')
    if part.type == "mesh":
        return (f'<mesh name="{name}" vertex="{_fmt(np.ravel(part.vertices))}"/>',
                f'<geom name="{name}" type="mesh" mesh="{name}" {common}/>')
    return "", (f'<geom name="{name}" type="{part.type}" size="{_fmt(part.size)}" pos="{_fmt(part.pos)}" '
                f'quat="{_fmt(part.quat)}" {common}/>')


def _volume(parts: tuple) -> float:
    """Summed hull volume of mesh parts (m^3), as MuJoCo computes a convex mesh's mass."""
    return sum(hull_mass(p.vertices)[0] for p in parts)


def _density(obj: Any, default: float) -> float:
    """Density giving the object its mass (ObjectSpec.mass over its parts' hull volumes), else default."""
    return default if obj.mass is None else float(obj.mass / _volume(obj.parts))


def _fmt(values: Any) -> str:
    """Space-separated floats for MJCF attributes (full float64 precision)."""
    return " ".join(repr(float(v)) for v in values)


def objects_xml(cfg: SimConfig, objects: tuple | None = None) -> tuple[str, str]:
    """(assets, bodies): free bodies obj0..objK-1 whose geoms obj{k}_g{j} are the parts of the
    scene world's objects (mesh parts with their mesh assets).

    objects=None writes placeholders of each slot's kind (the template whose rows every env
    overwrites; a mesh object's parts are the same in every env); otherwise the given
    scenes.ObjectSpec per slot.
    """
    sc = cfg.scene_config()
    assets, bodies = [], []
    for k in range(cfg.num_objects):
        if objects is None:
            _, parts, _ = scenes.make_object(cfg.slot_kind(k), np.random.default_rng(k), sc)
            friction, xy, density = 1.0, (0.3 * k, 0.5), cfg.density
        else:
            o = objects[k]
            parts, friction, xy, density = o.parts, o.friction, o.pos[:2], _density(o, cfg.density)
        pieces = [_part_geom(f"obj{k}_g{j}", p, friction, density) for j, p in enumerate(parts)]
        assets += [a for a, _ in pieces if a]
        bodies.append(f'<body name="obj{k}" pos="{_fmt(xy)} {REST_Z}"><freejoint name="obj{k}_joint"/>'
                      f'{"".join(g for _, g in pieces)}</body>')
    return "".join(assets), "".join(bodies)


def build_model(cfg: SimConfig, objects: tuple | None = None) -> mujoco.MjModel:
    """Compiled MuJoCo model of the Panda, the table and the objects (placeholders if None)."""
    xml = robot.scene_xml(*objects_xml(cfg, objects), max_contact_points=cfg.max_contact_points,
                          grip_force=cfg.grip_force)
    return mujoco.MjModel.from_xml_string(xml)


def object_index(m: mujoco.MjModel, cfg: SimConfig) -> ObjectIndex:
    """Body, geom and dof rows and qpos addresses of cfg's objects in m."""
    bodies = np.array([m.body(f"obj{k}").id for k in range(cfg.num_objects)])
    geoms = np.concatenate([np.arange(m.body_geomadr[b], m.body_geomadr[b] + m.body_geomnum[b]) for b in bodies])
    joints = [m.joint(f"obj{k}_joint").id for k in range(cfg.num_objects)]
    dofs = np.concatenate([m.jnt_dofadr[j] + np.arange(6) for j in joints])
    return ObjectIndex(bodies, geoms, dofs, np.array([m.jnt_qposadr[j] for j in joints]))


def apply_params(m: mjx.Model, params: Params, idx: ObjectIndex) -> mjx.Model:
    """Model with one env's object rows written in."""
    return m.tree_replace({f: getattr(m, f).at[idx.rows(f)].set(v) for f, v in params.fields.items()})


def batch_model(m: mjx.Model, params: Params, idx: ObjectIndex) -> tuple[mjx.Model, Any]:
    """Batched MJX model (randomised fields carry a leading env axis) and its vmap in_axes."""
    fields = jax.vmap(lambda p: {f: getattr(apply_params(m, p, idx), f) for f in RANDOMISED_FIELDS})(params)
    in_axes = jax.tree_util.tree_map(lambda _: None, m).tree_replace({f: 0 for f in RANDOMISED_FIELDS})
    return m.tree_replace(fields), in_axes


def initial_qpos(m_nq: int, q_arm: jax.Array, params: Params, qadr: np.ndarray) -> jax.Array:
    """Full qpos: arm joints, fingers open, objects resting on the table at their poses."""
    qpos = jnp.zeros(m_nq).at[:7].set(q_arm).at[7:9].set(robot.FINGER_MAX)
    z = jnp.full_like(params.yaw, REST_Z)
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
    z0 = jnp.full_like(params.yaw, REST_Z)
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


def env_scenes(seed: int, num_envs: int, cfg: SimConfig, start: int = 0) -> list[tuple]:
    """Objects of envs start..start+num_envs-1 (scenes.ObjectSpec per slot) from THE scene generator, seeded per env.

    Slot k gets kind cfg.slot_kind(k); a scene where the generator could not place every
    object is redrawn from the next sub-seed (deterministic)."""
    slot_configs = [dataclasses.replace(cfg.scene_config(), kinds=(cfg.slot_kind(k),), min_objects=1, max_objects=1)
                    for k in range(cfg.num_objects)]
    out = []
    for i in range(start, start + num_envs):
        for attempt in range(20):
            rng = np.random.default_rng([seed, i, attempt])
            objs: list[Any] = []
            for sc in slot_configs:  # one object of the slot's kind, placed among the others
                placed = _place(rng, sc, objs)
                if placed is None:
                    break
                objs.append(placed)
            if len(objs) == cfg.num_objects:
                out.append(tuple(_mesh_physics(o, cfg, rng) for o in objs))
                break
        else:
            raise ValueError(f"could not place {cfg.num_objects} objects of kinds {cfg.kinds} in a "
                             f"{2 * cfg.workspace_half:.2f} m workspace (env {i}, seed {seed}); "
                             "use fewer objects or a larger workspace_half")
    return out


def _mesh_physics(obj: Any, cfg: SimConfig, rng: np.random.Generator) -> Any:
    """A mesh object with its asset's friction and mass (URDF; else the drawn friction and
    density), each scaled by a factor uniform in 1 +- cfg.mesh_variation; other kinds unchanged."""
    if not obj.kind.startswith(MESH_PREFIX):
        return obj
    from hrg_jax.world import meshes

    sc = cfg.scene_config()
    asset = meshes.mesh_asset(sc, obj.kind[len(MESH_PREFIX):])
    f_mul, m_mul = rng.uniform(1 - cfg.mesh_variation, 1 + cfg.mesh_variation, 2)
    friction = obj.friction if asset.friction is None else asset.friction
    mass = asset.mass if asset.mass is not None else cfg.density * _volume(obj.parts)
    return dataclasses.replace(obj, friction=float(friction * f_mul), mass=float(mass * m_mul))


def _place(rng: np.random.Generator, sc: Any, others: list, tries: int = 60) -> Any:
    """One object of sc's kind from the generator, clear of `others`, or None."""
    for _ in range(tries):
        for obj in scenes.sample_scene(rng, sc).objects:
            if scenes.is_clear(obj.pos[:2], obj.radius, others, sc.min_gap):
                return obj
    return None


def params_from_scenes(seed: int, num_envs: int, cfg: SimConfig, start: int = 0, *, move: float = 0.0,
                       drift: float = 0.0) -> Params:
    """Params of envs start..start+num_envs-1: each env's scene compiled by MuJoCo, its object rows
    read back; object motion (--move D m, --drift V m/s) drawn per env by sim.handling.draw_motion."""
    scenes_ = env_scenes(seed, num_envs, cfg, start)
    template_idx = object_index(build_model(cfg), cfg)
    rows: dict[str, list] = {f: [] for f in RANDOMISED_FIELDS}
    xy, yaw, grasp = [], [], []
    sc = cfg.scene_config()
    for objs in scenes_:
        m = build_model(cfg, objs)
        idx = object_index(m, cfg)
        if len(idx.geoms) != len(template_idx.geoms):
            raise AssertionError("an env's objects have a different structure from the template")
        for f in RANDOMISED_FIELDS:
            rows[f].append(np.array(getattr(m, f)[idx.rows(f)]))
        xy.append([o.pos[:2] for o in objs])
        yaw.append([o.yaw for o in objs])
        grasp.append([oracle_grasp(o, sc) for o in objs])
    f32 = lambda a: jnp.asarray(np.asarray(a), jnp.float32)
    move_t, move_d, drift_v = handling.draw_motion(seed, num_envs, cfg, move, drift, start)
    return Params({f: f32(v) for f, v in rows.items()}, f32(xy), f32(yaw), f32(grasp),
                  jnp.asarray(move_t, jnp.int32), f32(move_d), f32(drift_v))
