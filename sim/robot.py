"""Franka Panda arm + hand in MJCF, written from Franka's published parameters (docs/FACTS.md §8)."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

# docs/FACTS.md §8: Franka's modified-DH table (Craig convention), rows (a, d, alpha) for joints
# 1..7 and the flange. Frame i = frame i-1 · RotX(alpha_i) · TransX(a_i) · RotZ(q_i) · TransZ(d_i).
MDH: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
FLANGE_D = 0.107
HAND_YAW = -math.pi / 4  # hand mounted on the flange rotated -pi/4 about z (docs/FACTS.md §8)
TCP_OFFSET = 0.103  # grasp point between the fingertips, beyond the flange (docs/FACTS.md §8)
JOINT_LIMITS = np.array(
    [[-2.8973, 2.8973], [-1.7628, 1.7628], [-2.8973, 2.8973], [-3.0718, -0.0698],
     [-2.8973, 2.8973], [-0.0175, 3.7525], [-2.8973, 2.8973]]
)
READY_Q = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])
FINGER_MAX = 0.04  # each finger 0..0.04 m, 0.08 m opening (docs/FACTS.md §8)
PAD_WIDTH = 0.02  # m: each finger pad's extent along the jaw
GRASP_FORCE = 70.0  # N, continuous grasp force (docs/FACTS.md §8)
BASE_POS = (-0.5, 0.0, 0.0)  # arm base on the table, workspace centred at (0, 0)

# Link masses (kg), centres of mass (m, link frame) and principal inertias (kg m^2): APPROXIMATE
# values after the published identification of the Panda (Gaz et al., RA-L 2019), diagonal
# only (products of inertia dropped). With gravcomp="1" they matter only for dynamics.
LINK_INERTIALS: tuple[tuple[float, tuple[float, ...], tuple[float, ...]], ...] = (
    (4.97, (0.0039, 0.0021, -0.0476), (0.7034, 0.7066, 0.0091)),
    (0.65, (-0.0031, -0.0287, 0.0035), (0.0079, 0.028, 0.026)),
    (3.23, (0.0275, 0.0393, -0.0665), (0.037, 0.036, 0.011)),
    (3.59, (-0.0532, 0.1044, 0.0275), (0.026, 0.020, 0.028)),
    (1.23, (-0.0120, 0.0411, -0.0384), (0.036, 0.029, 0.0086)),
    (1.67, (0.0601, -0.0141, -0.0105), (0.0020, 0.0040, 0.0054)),
    (0.74, (0.0105, -0.0043, 0.0616), (0.0125, 0.0100, 0.0048)),
)
KP = (1000.0, 1000.0, 1000.0, 1000.0, 600.0, 600.0, 600.0)  # docs/FACTS.md §8: gains 300-1000
KV = (80.0, 80.0, 80.0, 80.0, 40.0, 40.0, 40.0)

# Collision bits (docs/FACTS.md §8: only gripper/objects/table collide). The pads touch
# objects only: the controller keeps them >= 9 mm above the table (controller.MIN_TCP_Z), and
# dropping the two pad-table pairs (8 of 56 contacts with 3 boxes) made an MJX step ~15% faster.
TABLE_BITS = (1, 2)   # contype, conaffinity
OBJECT_BITS = (2, 7)
GRIPPER_BITS = (4, 2)
# Pad contacts: condim 3 (sliding friction), not 4 (+ torsional): 4 rows instead of 6 per
# pyramidal contact, an MJX step ~30% faster (3 boxes, 64 envs); oracle success and the
# MJX-native agreement were remeasured with it (docs/SIM_TASKS.md).
PAD_CONDIM = 3
ROBOT_GROUP = 2  # geom group of every robot geom: the depth camera ignores it


def _fmt(v: np.ndarray | tuple[float, ...]) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _quat_x(alpha: float) -> np.ndarray:
    return np.array([math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0])


def mdh_body_frame(a: float, d: float, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Body pos/quat in its parent for one MDH row (joint on the body's z axis at its origin)."""
    # RotX(alpha) TransX(a) RotZ(q) TransZ(d): TransZ(d) runs along the joint axis, so it
    # commutes with RotZ(q) and folds into the body position.
    pos = np.array([a, -math.sin(alpha) * d, math.cos(alpha) * d])
    return pos, _quat_x(alpha)


def _link_geoms(i: int) -> str:
    """Visual-only capsules along each link (no contacts: docs/FACTS.md §8 filtering)."""
    a_next = MDH[i + 1][0] if i + 1 < len(MDH) else 0.0
    d_next, alpha_next = (MDH[i + 1][1], MDH[i + 1][2]) if i + 1 < len(MDH) else (FLANGE_D, 0.0)
    end = mdh_body_frame(a_next, d_next, alpha_next)[0]
    seg = [f"0 0 0 {_fmt(end)}"] if np.linalg.norm(end) > 1e-6 else ["0 0 -0.05 0 0 0.05"]
    return "".join(
        f'<geom type="capsule" fromto="{s}" size="0.05" contype="0" conaffinity="0" '
        f'group="{ROBOT_GROUP}" material="robot" mass="0"/>'
        for s in seg
    )


def _hand_xml() -> str:
    """Hand on the flange with two coupled prismatic fingers and box pads."""
    c, g = GRIPPER_BITS
    col = f'contype="{c}" conaffinity="{g}" group="{ROBOT_GROUP}" condim="{PAD_CONDIM}" friction="1.2 0.02 0.001"'
    half_yaw = HAND_YAW / 2
    fingers = ""
    for name, sign in (("left", 1), ("right", -1)):
        axis = f"0 {sign} 0"
        fingers += (
            f'<body name="{name}_finger" pos="0 0 0.0584" gravcomp="1">'
            f'<inertial pos="0 {sign * 0.01} 0.03" mass="0.015" diaginertia="2e-5 2e-5 5e-6"/>'
            f'<joint name="finger_{name}" type="slide" axis="{axis}" range="0 {FINGER_MAX}" '
            f'damping="2" armature="0.1"/>'
            f'<geom type="box" pos="0 {sign * 0.012} 0.02" size="0.01 0.006 0.02" '
            f'contype="0" conaffinity="0" group="{ROBOT_GROUP}" material="robot"/>'
            # pad: inner face at |y| = finger opening, spans hand z 0.083..0.109 (TCP at 0.103)
            f'<geom name="{name}_pad" type="box" pos="0 {sign * 0.006} 0.0376" '
            f'size="{PAD_WIDTH / 2:g} 0.006 0.013" {col} material="pad"/>'
            "</body>"
        )
    return (
        f'<body name="hand" pos="0 0 {FLANGE_D}" quat="{math.cos(half_yaw):.6g} 0 0 '
        f'{math.sin(half_yaw):.6g}" gravcomp="1">'
        '<inertial pos="0 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>'
        # palm: visual only. Grasps close 2 cm below an object's top, the palm sits 4.8 cm above
        # the TCP, so it never touches the target; dropping its box-box pairs speeds MJX ~20%
        f'<geom name="hand_box" type="box" pos="0 0 0.03" size="0.03 0.1 0.025" contype="0" '
        f'conaffinity="0" group="{ROBOT_GROUP}" material="robot"/>'
        f'<site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.005" group="{ROBOT_GROUP}"/>'
        # eye-in-hand camera looking along the hand's +z (MuJoCo cameras look down -z)
        '<camera name="wrist" pos="0.06 0 0.0" quat="0 1 0 0" fovy="58"/>'
        f"{fingers}</body>"
    )


def arm_xml() -> str:
    """Worldbody XML of the arm chain (links 1..7, hand, fingers) from the MDH table."""
    xml = f'<body name="link0" pos="{_fmt(BASE_POS)}">' \
          f'<geom type="box" size="0.06 0.06 0.05" pos="0 0 0.05" contype="0" conaffinity="0" ' \
          f'group="{ROBOT_GROUP}" material="robot" mass="0"/>'
    for i, (a, d, alpha) in enumerate(MDH):
        pos, quat = mdh_body_frame(a, d, alpha)
        mass, com, inertia = LINK_INERTIALS[i]
        lo, hi = JOINT_LIMITS[i]
        xml += (
            f'<body name="link{i + 1}" pos="{_fmt(pos)}" quat="{_fmt(quat)}" gravcomp="1">'
            f'<inertial pos="{_fmt(com)}" mass="{mass}" diaginertia="{_fmt(inertia)}"/>'
            f'<joint name="joint{i + 1}" axis="0 0 1" range="{lo} {hi}" damping="1" armature="0.1"/>'
            f"{_link_geoms(i)}"
        )
    xml += _hand_xml() + "</body>" * (len(MDH) + 1)
    return xml


GRIP_KP = 400.0  # N/m on the fingers' mean tendon
GRIP_KV_FORCE = 40.0  # N s/m with a grip force: at 60 and 100 MJX's pads passed through a 0.4 kg can (docs/SIM_TASKS.md)


def grip_close_command(grip_force: float) -> float:
    """The finger command that closes the hand: 0 (the position servo: a force of GRIP_KP times
    the opening left, 2-7 N a finger on 1-4 cm objects) or, with grip_force > 0 N, a target
    2 grip_force / GRIP_KP beyond closed: each pad then presses with grip_force plus GRIP_KP / 2
    times its finger's opening (27 N a finger on a 7 cm can at 20 N; the Franka hand grasps
    with up to 70 N)."""
    return -2.0 * grip_force / GRIP_KP if grip_force > 0 else 0.0


def actuator_xml(grip_force: float = 0.0) -> str:
    """Joint position actuators and the force-limited gripper on the fingers' mean tendon."""
    acts = "".join(
        f'<position name="act{i + 1}" joint="joint{i + 1}" kp="{KP[i]}" kv="{KV[i]}" '
        f'ctrlrange="{JOINT_LIMITS[i][0]} {JOINT_LIMITS[i][1]}"/>'
        for i in range(7)
    )
    # tendon = mean finger position; force f on it gives f/2 per finger: cap at GRASP_FORCE each
    kv = GRIP_KV_FORCE if grip_force > 0 else 20.0
    acts += (
        f'<position name="gripper" tendon="split" kp="{GRIP_KP:g}" kv="{kv:g}" '
        f'ctrlrange="{grip_close_command(grip_force):.9g} {FINGER_MAX}" '
        f'forcerange="{-2 * GRASP_FORCE} {2 * GRASP_FORCE}"/>'
    )
    return (
        '<tendon><fixed name="split"><joint joint="finger_left" coef="0.5"/>'
        '<joint joint="finger_right" coef="0.5"/></fixed></tendon>'
        '<equality><joint joint1="finger_left" joint2="finger_right" solref="0.005 1"/></equality>'
        f"<actuator>{acts}</actuator>"
    )


def scene_xml(object_assets: str = "", object_bodies: str = "", *, max_contact_points: int = -1,
              grip_force: float = 0.0) -> str:
    """Full MJCF: Panda, table plane at z = 0, objects, MJX settings from docs/FACTS.md §8."""
    tc, ta = TABLE_BITS
    numeric = (
        f'<custom><numeric name="max_contact_points" data="{max_contact_points}"/></custom>'
        if max_contact_points > 0 else ""
    )
    # Solver: 10 iterations, not the 5 of docs/FACTS.md §8's pick task: with 5 (and 8 line-search
    # steps) MJX let network grasps of boxes slip during the lift that native MuJoCo held with
    # the same plan (open loop, 3 boxes, 400 envs: 74.8% vs 97.0%); with 10/10 on the first 64
    # of those envs MJX 63/64, native 62/64. Line search: 5 steps, not 10: the same outcome in
    # every env on both paths (64 envs x 3 boxes, oracle and GG-CNN closed loop), an MJX step
    # ~1.5x faster (docs/SIM_TASKS.md).
    # impratio 10 (not 1): with 1, round objects crept out of the pads during the hold
    # (native oracle, spheres: 0/16 vs 16/16).
    return f"""<mujoco model="panda_grasp">
<compiler angle="radian" autolimits="true"/>
<option timestep="0.005" integrator="implicitfast" iterations="10" ls_iterations="5"
 cone="pyramidal" impratio="10"><flag eulerdamp="disable"/></option>
{numeric}
<visual><global offwidth="640" offheight="480"/></visual>
<asset>
<material name="robot" rgba="0.9 0.9 0.92 1"/><material name="pad" rgba="0.2 0.2 0.2 1"/>
<material name="table" rgba="0.55 0.45 0.35 1"/><material name="object" rgba="0.8 0.3 0.2 1"/>
{object_assets}
</asset>
<worldbody>
<light pos="0 0 1.5" dir="0 0 -1" directional="true"/>
<geom name="table" type="plane" size="0.6 0.6 0.01" material="table" contype="{tc}"
 conaffinity="{ta}" condim="3" friction="0.8 0.02 0.001"/>
{arm_xml()}
{object_bodies}
</worldbody>
{actuator_xml(grip_force)}
</mujoco>"""


def _rot_x(alpha: jax.Array | float) -> jax.Array:
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    return jnp.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(theta: jax.Array | float) -> jax.Array:
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def fk(q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World TCP position [3] and hand rotation [3,3] from the 7 arm joints (MDH, docs/FACTS.md §8)."""
    rot = jnp.eye(3)
    pos = jnp.asarray(BASE_POS, jnp.float32)
    for i, (a, d, alpha) in enumerate(MDH):
        rot_a = rot @ _rot_x(alpha)
        pos = pos + rot_a @ jnp.array([a, 0.0, 0.0])
        rot = rot_a @ _rot_z(q[i])
        pos = pos + rot @ jnp.array([0.0, 0.0, d])
    pos = pos + rot @ jnp.array([0.0, 0.0, FLANGE_D])
    rot = rot @ _rot_z(HAND_YAW)
    return pos + rot @ jnp.array([0.0, 0.0, TCP_OFFSET]), rot
