"""The primitive kinds (config.PRIMITIVE_KINDS): random dimensions, parts and analytic grasps.

Boxes, spheres, capsules (lying and standing), regular prisms, wedges and L/T shapes. Their
top-down antipodal grasps follow from the geometry: parallel face pairs of polygonal
footprints, any diameter of a round one, across or along a lying capsule, across a wedge's
triangular faces where the ramp is high enough. hrg_jax.world.antipodal filters them for the
gripper like the geometric labeller's.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from hrg_jax.world.scene_config import PRIMITIVE_KINDS, TABLE_TOP_Z, SceneConfig
from hrg_jax.world.geometry import Part, prism_vertices, quat_y90

Grasp = tuple[float, float, float, float, float, float]  # object frame: x, y, z, yaw, opening, jaw


def make_primitive(kind: str, rng: np.random.Generator, c: SceneConfig) -> tuple[tuple, tuple[Part, ...], float]:
    """Random dimensions and parts of one primitive of ``kind``: (size, parts, height)."""
    u = rng.uniform
    if kind == "box":  # size = half sizes (hx, hy, hz)
        hx, hy, hz = u(*c.half_size), u(*c.half_size), u(*c.half_height)
        return (hx, hy, hz), (Part("box", (hx, hy, hz), (0, 0, hz)),), 2 * hz
    if kind == "sphere":  # size = (radius,)
        r = u(*c.radius)
        return (r,), (Part("sphere", (r,), (0, 0, r)),), 2 * r
    if kind == "capsule_lying":  # size = (radius, half length), axis along object x
        r, hl = u(*c.radius), u(*c.capsule_half_length)
        return (r, hl), (Part("capsule", (r, hl), (0, 0, r), quat_y90()),), 2 * r
    if kind == "capsule_standing":  # size = (radius, half length), axis vertical
        r, hl = u(*c.radius), u(*c.capsule_half_length)
        return (r, hl), (Part("capsule", (r, hl), (0, 0, r + hl)),), 2 * (r + hl)
    if kind == "prism":  # size = (sides, circumradius, height): regular polygon, vertical
        n = int(rng.choice(c.prism_sides))
        rr, h = u(*c.radius), 2 * u(*c.half_height)
        ang = 2 * np.pi * np.arange(n) / n
        poly = rr * np.c_[np.cos(ang), np.sin(ang)]
        return (n, rr, h), (Part("mesh", (), (0, 0, 0), vertices=prism_vertices(poly, 0, h)),), h
    if kind == "wedge":  # size = (half length x, half width y, height): ramp falling to +x
        hx, hy, h = u(*c.half_size), u(*c.half_size), 2 * u(*c.half_height)
        v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [-hx, -hy, h],
                      [-hx, hy, 0], [hx, hy, 0], [-hx, hy, h]])
        return (hx, hy, h), (Part("mesh", (), (0, 0, 0), vertices=v),), h
    if kind in ("L", "T"):  # size = (arm1 length, arm2 length, thickness, height)
        t, hz = u(*c.thickness), u(*c.half_height)
        a1, a2 = 2 * u(*c.half_size), 2 * u(*c.half_size)
        a1, a2 = max(a1, 2 * t), max(a2, 2 * t)
        if kind == "L":  # arm 1 along x from the corner, arm 2 along y, corner at -x/-y
            p1 = Part("box", (a1 / 2, t / 2, hz), (a1 / 2 - a1 / 2, t / 2 - a2 / 2, hz))
            p2 = Part("box", (t / 2, a2 / 2, hz), (t / 2 - a1 / 2, 0.0, hz))
        else:  # T: bar along x at +y, stem along y below its middle
            p1 = Part("box", (a1 / 2, t / 2, hz), (0.0, a2 / 2 - t / 2, hz))
            p2 = Part("box", (t / 2, a2 / 2, hz), (0.0, 0.0, hz))
        return (a1, a2, t, 2 * hz), (p1, p2), 2 * hz
    raise ValueError(f"unknown primitive kind {kind!r}; expected one of {PRIMITIVE_KINDS}")


def face_pairs(poly: np.ndarray) -> list[tuple[float, float, np.ndarray, float]]:
    """Parallel edge pairs of a CCW convex polygon: (yaw, opening, centre xy, overlap length)."""
    n = len(poly)
    edges = [(poly[i], poly[(i + 1) % n]) for i in range(n)]
    out = []
    for i in range(n):
        for k in range(i + 1, n):
            (a0, a1), (b0, b1) = edges[i], edges[k]
            ti, tk = (a1 - a0) / np.linalg.norm(a1 - a0), (b1 - b0) / np.linalg.norm(b1 - b0)
            if ti @ tk > -0.999:  # not antiparallel: not an antipodal face pair
                continue
            nrm = np.array([ti[1], -ti[0]])  # outward normal of edge i (CCW polygon)
            opening = float(nrm @ (a0 - b0))
            s_a, s_b = sorted([ti @ a0, ti @ a1]), sorted([ti @ b0, ti @ b1])
            lo, hi = max(s_a[0], s_b[0]), min(s_a[1], s_b[1])
            if hi - lo <= 0:
                continue
            mid = a0 - nrm * opening / 2
            centre = mid + ti * ((lo + hi) / 2 - ti @ mid)
            out.append((float(np.arctan2(nrm[1], nrm[0])), opening, centre, hi - lo))
    return out


def primitive_grasps(kind: str, size: tuple[float, ...], parts: tuple[Part, ...],
                     c: SceneConfig) -> list[Grasp]:
    """Analytic antipodal grasps of one primitive, object frame: (x, y, z, yaw, opening, jaw)."""
    min_z = TABLE_TOP_Z + c.finger_tip_below + c.clearance
    out: list[Grasp] = []

    def along(centre, yaw: float, opening: float, z: float | Callable, seg_len: float,
              face_len: float | None) -> None:
        # Centres along the segment (perpendicular to the opening); jaws must fit the face.
        t = np.array([-np.sin(yaw), np.cos(yaw)])
        for jaw in c.jaw_sizes:
            room = (seg_len if face_len is None else face_len - jaw)
            if room < -1e-9:
                continue
            num = int(np.floor(max(room, 0) / c.grasp_spacing)) + 1
            for s in (np.arange(num) - (num - 1) / 2) * c.grasp_spacing:
                p = np.asarray(centre) + s * t
                out.append((float(p[0]), float(p[1]), z(s) if callable(z) else z, yaw, opening, jaw))

    def round_(centre, opening: float, z: float) -> None:
        for yaw in np.arange(c.round_angles) * np.pi / c.round_angles:
            along(centre, float(yaw), opening, z, 0.0, None)

    for p in parts:
        px, py, pz = p.pos
        if p.type == "box" or (p.type == "mesh" and kind == "prism"):
            if p.type == "box":
                hx, hy, hz = p.size
                poly = np.array([[px - hx, py - hy], [px + hx, py - hy], [px + hx, py + hy], [px - hx, py + hy]])
                top = pz + hz
            else:
                v = p.vertices
                poly, top = v[v[:, 2] == v[:, 2].min()][:, :2], float(v[:, 2].max())
            for yaw, opening, centre, overlap in face_pairs(poly):
                along(centre, yaw, opening, max(top - c.grasp_depth, min_z), overlap, overlap)
        elif p.type == "sphere":
            round_((px, py), 2 * p.size[0], pz)
        elif p.type == "capsule" and kind == "capsule_lying":
            r, hl = p.size
            along((px, py), np.pi / 2, 2 * r, pz, 2 * hl, None)  # across the axis
            along((px, py), 0.0, 2 * (r + hl), pz, 0.0, None)    # end to end
        elif p.type == "capsule":
            r, hl = p.size
            round_((px, py), 2 * r, float(np.clip(pz + hl + r - c.grasp_depth, pz - hl, pz + hl)))
        elif kind == "wedge":  # grasp across the triangular faces where the ramp is high enough
            hx, hy, h = size
            height = lambda x: h * (hx - x) / (2 * hx)  # noqa: E731
            x_max = hx - 2 * hx * (min_z + 0.005) / h
            if x_max > -hx:
                along(((x_max - hx) / 2, 0.0), np.pi / 2, 2 * hy,
                      lambda s: max(height((x_max - hx) / 2 - s) - c.grasp_depth, min_z),
                      x_max + hx, x_max + hx)
    return out
