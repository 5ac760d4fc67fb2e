"""Closed-loop grasp controller pieces: DLS IK, Cartesian servo, grasp plans (paper §III-C)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sim import robot

LIMITS = jnp.asarray(robot.JOINT_LIMITS, jnp.float32)
MIN_TCP_Z = 0.015  # keep the pads (6 mm below the TCP) off the table
GRASP_DEPTH = 0.02  # close this far below the object's top surface
MAX_GRASP_DEPTH = 0.035  # "middle": at most this far below it (the palm ~4 cm above the TCP)
# "round": the seen top curves down along the opening at least as a sphere of ROUND_RADIUS,
# probed about ROUND_PROBE to either side of the grasp centre; a step larger than ROUND_MAX_STEP
# there is an edge (sim.camera.top_is_round)
ROUND_RADIUS = 0.04
ROUND_PROBE = 0.008
ROUND_MAX_STEP = 0.012
GRASP_HEIGHTS = ("top", "middle", "round")
HAND_OPENING = 2 * robot.FINGER_MAX  # m: the widest opening the open hand spans
PAD_BELOW = 0.006  # m: the finger pads' lowest point under the TCP (sim.robot's hand)
SPAN_SAMPLES = 48  # depth samples to either side of a grasp centre, a hand's opening each way (sim.camera.seen_span)
SAME_TARGET = 0.03  # m: predictions closer than this to the best one are the same target


@struct.dataclass
class Plan:
    """A world-frame grasp: TCP position, opening yaw, opening (m), reliability."""

    xyz: jax.Array  # [3]
    psi: jax.Array  # [] direction the fingers open along, world yaw
    opening: jax.Array  # []
    quality: jax.Array  # [] Q at the grasp (oracle: 1)
    valid: jax.Array  # [] bool


@struct.dataclass
class CtrlState:
    """Cartesian command (x, y, z, psi), the latest plan (followed) and the most reliable one."""

    cart: jax.Array  # [4]
    latest: Plan
    best: Plan


def rot_des(psi: jax.Array) -> jax.Array:
    """Top-down hand rotation: z axis down, fingers opening along world yaw psi."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    return jnp.array([[-s, c, 0.0], [c, s, 0.0], [0.0, 0.0, -1.0]])


def hand_psi(q: jax.Array) -> jax.Array:
    """World yaw of the finger opening axis (hand y) at joints q."""
    _, rot = robot.fk(q)
    return jnp.arctan2(rot[1, 1], rot[0, 1])


def nearest_psi(psi: jax.Array, ref: jax.Array) -> jax.Array:
    """psi or psi + pi (the gripper is symmetric), whichever is closer to ref."""
    return ref + (psi - ref + jnp.pi / 2) % jnp.pi - jnp.pi / 2


def _residual(q: jax.Array, p_des: jax.Array, r_des: jax.Array) -> jax.Array:
    pos, rot = robot.fk(q)
    rot_err = 0.5 * jnp.sum(jnp.cross(rot.T, r_des.T), axis=0)
    return jnp.concatenate([pos - p_des, rot_err])


def ik_step(q: jax.Array, p_des: jax.Array, psi: jax.Array, damping: float = 0.05,
            max_dq: float = 0.08) -> jax.Array:
    """One damped-least-squares step of q toward the top-down pose (p_des, psi)."""
    r_des = rot_des(psi)
    res = _residual(q, p_des, r_des)
    jac = jax.jacfwd(_residual)(q, p_des, r_des)  # [6, 7]
    # small pull toward the ready pose keeps the redundant elbow near a well-conditioned posture
    pull = 0.02 * (q - jnp.asarray(robot.READY_Q, jnp.float32)).at[6].set(0.0)
    hess = jac.T @ jac + damping ** 2 * jnp.eye(7)
    dq = -jnp.linalg.solve(hess, jac.T @ res + 0.02 * pull)
    dq = jnp.clip(dq, -max_dq, max_dq)
    return jnp.clip(q + dq, LIMITS[:, 0] + 1e-3, LIMITS[:, 1] - 1e-3)


def solve_ik(q0: jax.Array, p_des: jax.Array, psi: jax.Array, iters: int = 60) -> jax.Array:
    """Joint angles reaching the top-down pose (p_des, psi) from q0."""
    step = lambda q, _: (ik_step(q, p_des, psi, max_dq=0.2), None)
    return jax.lax.scan(step, q0, None, length=iters)[0]


def servo(cart: jax.Array, goal: jax.Array, max_xy: float, max_z: float,
          max_psi: float) -> jax.Array:
    """Move the Cartesian command (x, y, z, psi) toward goal, rate-limited per step."""
    dxy = goal[:2] - cart[:2]
    norm = jnp.linalg.norm(dxy)
    dxy = dxy * jnp.minimum(1.0, max_xy / jnp.maximum(norm, 1e-9))
    dz = jnp.clip(goal[2] - cart[2], -max_z, max_z)
    dpsi = jnp.clip(nearest_psi(goal[3], cart[3]) - cart[3], -max_psi, max_psi)
    return cart + jnp.concatenate([dxy, dz[None], dpsi[None]])


def check_grasp_height(rule: str) -> None:
    """Refuse a grasp height rule that is not one of GRASP_HEIGHTS."""
    if rule not in GRASP_HEIGHTS:
        raise ValueError(f"grasp height rule {rule!r}: choose from {GRASP_HEIGHTS}")


def grasp_height(top_z: jax.Array, rule: str = "top", rounded: jax.Array | bool = False) -> jax.Array:
    """TCP height of a network's grasp whose view saw the object's top at world height TOP_Z
    (the table top at z = 0). "top": GRASP_DEPTH below the top. "middle": half the top's height
    below it, between GRASP_DEPTH and MAX_GRASP_DEPTH: round objects (spheres, lying capsules,
    fruit) are widest at their middle, where the labeller's and the oracle's grasps sit; closed
    2 cm below the top the fingers squeeze them out (docs/SIM_TASKS.md). "round": "middle" where
    the seen top is ``rounded`` (sim.camera.top_is_round), "top" on a flat one (tall flat-topped
    boxes lost grasps closed deeper)."""
    check_grasp_height(rule)
    middle = jnp.clip(top_z / 2, GRASP_DEPTH, MAX_GRASP_DEPTH)
    if rule == "top":
        below = GRASP_DEPTH
    elif rule == "middle":
        below = middle
    else:
        below = jnp.where(rounded, middle, GRASP_DEPTH)
    return jnp.maximum(top_z - below, MIN_TCP_Z)


def empty_plan(xyz: jax.Array, psi: jax.Array) -> Plan:
    """An invalid plan that keeps the hand where it is."""
    return Plan(xyz, psi, jnp.asarray(robot.FINGER_MAX * 2), jnp.asarray(-1.0), jnp.asarray(False))


def merge(ctrl: CtrlState, new: Plan) -> CtrlState:
    """Follow the newest valid plan; keep the most reliable one for the final grasp (§III-C)."""
    pick = lambda a, b, c: jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)
    latest = pick(new, ctrl.latest, new.valid)
    # a prediction on another object (farther than SAME_TARGET from the best) restarts the
    # record: the final grasp is the most reliable view of the object being approached, not a
    # far one the hand could not reach in the final descent
    moved = jnp.linalg.norm(new.xyz[:2] - ctrl.best.xyz[:2]) > SAME_TARGET
    better = (new.quality >= ctrl.best.quality) | moved | ~ctrl.best.valid
    best = pick(new, ctrl.best, new.valid & better)
    return ctrl.replace(latest=latest, best=best)


def oracle_plan(obj_pos: jax.Array, obj_mat: jax.Array, grasp: jax.Array) -> Plan:
    """The true object pose with the object-frame grasp (x, y, z, yaw, opening) of
    sim.oracle.oracle_grasp, as a world-frame plan (invalid if the object has no grasp)."""
    xyz = obj_pos + obj_mat @ jnp.array([grasp[0], grasp[1], grasp[2]])
    axis = obj_mat @ jnp.array([jnp.cos(grasp[3]), jnp.sin(grasp[3]), 0.0])
    psi = jnp.arctan2(axis[1], axis[0])
    ok = jnp.all(jnp.isfinite(grasp))
    xyz = jnp.where(ok, xyz.at[2].set(jnp.maximum(xyz[2], MIN_TCP_Z)), obj_pos)
    return Plan(xyz, jnp.where(ok, psi, 0.0), jnp.where(ok, grasp[4], 0.0), jnp.where(ok, 1.0, -1.0), ok)


def grip_open(plan: Plan) -> jax.Array:
    """Finger command before closing: the planned opening plus margin, at most fully open."""
    return jnp.clip(plan.opening / 2 + 0.015, 0.02, robot.FINGER_MAX)


def approach_goal(ctrl: CtrlState, look: jax.Array, pregrasp: float) -> jax.Array:
    """Descent goal (x, y, z, psi): steer toward `look`, down to pregrasp above the latest plan."""
    p = ctrl.latest
    z = jnp.where(p.valid, p.xyz[2] + pregrasp, ctrl.cart[2])
    return jnp.concatenate([look, jnp.maximum(z, MIN_TCP_Z)[None], p.psi[None]])


def control_step(ctrl: CtrlState, q_cmd: jax.Array, goal: jax.Array, max_xy: jax.Array,
                 max_z: jax.Array, max_psi: jax.Array) -> tuple[CtrlState, jax.Array]:
    """Servo the Cartesian command toward goal, then one IK step: (ctrl, joint command)."""
    cart = servo(ctrl.cart, goal, max_xy, max_z, max_psi)
    return ctrl.replace(cart=cart), ik_step(q_cmd, cart[:3], cart[3])


def final_phases(cfg: "SimConfigLike", best: Plan) -> list[tuple[jax.Array, int, float, jax.Array]]:
    """After the last viewpoint: (goal, steps, rate m/step, finger command, or one per step) of
    descend, close, lift and hold, aligned to the most reliable plan (paper §III-C)."""
    dt = cfg.control_dt
    goal = jnp.concatenate([best.xyz, best.psi[None]])
    lift = goal.at[2].add(cfg.lift_height)
    lift_rate = cfg.lift_height / max(cfg.lift_steps * 0.7, 1.0)
    opened, closed = grip_open(best), jnp.full_like(best.opening, cfg.close_command)
    closing = closed
    if cfg.grip_force > 0:  # the close ramps from open to the force target (docs/SIM_TASKS.md:
        # a step to it hit light parts at full speed: medium clamp 16/32, scissors 0/32 native)
        closing = opened + (closed - opened) * (jnp.arange(1, cfg.close_steps + 1, dtype=jnp.float32) / cfg.close_steps)
    return [
        (goal, cfg.descend_steps, cfg.final_speed * dt, opened),
        (goal, cfg.close_steps, cfg.final_speed * dt, closing),
        (lift, cfg.lift_steps, lift_rate, closed),
        (lift, cfg.hold_steps, lift_rate, closed),
    ]


def final_schedule(cfg: "SimConfigLike", best: Plan) -> tuple[jax.Array, jax.Array, jax.Array]:
    """final_phases unrolled per control step: goals [T, 4], rates [T], finger commands [T]
    (one scan over them traces the physics once, not once per phase)."""
    phases = final_phases(cfg, best)
    goals = jnp.concatenate([jnp.broadcast_to(g, (n, 4)) for g, n, _, _ in phases])
    rates = jnp.concatenate([jnp.full((n,), r, jnp.float32) for _, n, r, _ in phases])
    grips = jnp.concatenate([jnp.broadcast_to(f, (n,)) for _, n, _, f in phases])
    return goals, rates, grips


def initial_ctrl(q_start: jax.Array) -> CtrlState:
    """Controller state at the start pose: command = current TCP, no plan yet."""
    tcp, _ = robot.fk(q_start)
    psi = hand_psi(q_start)
    plan = empty_plan(tcp, psi)
    return CtrlState(jnp.concatenate([tcp, psi[None]]), plan, plan)


SimConfigLike = object  # sim.env.SimConfig (not imported: env imports nothing from here)
MAX_PSI_RATE = 2.0  # rad/s yaw rate of the hand


def start_pose(start_height: float) -> np.ndarray:
    """Arm joints with the TCP at (0, 0, start_height), pointing down (computed once, numpy)."""
    q0 = jnp.asarray(robot.READY_Q, jnp.float32)
    psi = hand_psi(q0)
    q = jax.jit(solve_ik, static_argnames="iters")(q0, jnp.array([0.0, 0.0, start_height]), psi,
                                                   iters=200)
    return np.asarray(q)
