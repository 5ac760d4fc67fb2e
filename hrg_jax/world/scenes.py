"""Seeded tabletop scenes: one generator for the synthetic dataset and the MJX simulator.

World frame: the table top is the plane z = TABLE_TOP_Z (the table is a box below it), the
workspace is centred at (0, 0). Every object is a free body resting on the table with only a
yaw rotation; it is made of convex parts that MJX can collide (boxes, capsules, spheres and
convex meshes of at most 32 vertices; no cylinders or ellipsoids, which MJX cannot collide
with boxes). Body frames sit on the table top under the object (z = TABLE_TOP_Z).

Kinds: the primitives (PRIMITIVE_KINDS, with analytic grasp formulas), procedural irregular
objects (IRREGULAR_KINDS, built in hrg_jax.shapes) and, with ``SceneConfig.mesh_dir``, user
meshes ("mesh" draws one of the library at random, "mesh:<name>" a given one; see
shapes.load_mesh_library). The default kinds are PRIMITIVE_KINDS + IRREGULAR_KINDS.
``grasp_candidates`` gives top-down antipodal grasps for a parallel-jaw gripper (Franka
hand, docs/FACTS.md §8): analytic per primitive, from hrg_jax.labeller's ray casting for every
other kind (or for all with ``labeller="geometric"``), then one gripper collision filter.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TABLE_TOP_Z: float = 0.0
PRIMITIVE_KINDS: tuple[str, ...] = ("box", "capsule_lying", "capsule_standing", "sphere", "prism",
                                    "wedge", "L", "T")
IRREGULAR_KINDS: tuple[str, ...] = ("blob", "rock", "rock_cluster", "extrusion", "mug", "bowl",
                                    "pan", "U")
KINDS: tuple[str, ...] = PRIMITIVE_KINDS + IRREGULAR_KINDS  # every built-in kind (the default)
MESH_KIND = "mesh"  # in SceneConfig.kinds: a random mesh of SceneConfig.mesh_dir


@dataclass(frozen=True)
class SceneConfig:
    """Ranges of a random scene (metres, radians); defaults suit the Franka hand."""

    min_objects: int = 1
    max_objects: int = 5
    kinds: tuple[str, ...] = KINDS
    kind_weights: tuple[float, ...] | None = None  # None: uniform over ``kinds``
    workspace_half: float = 0.12      # object centres in [-w, w]^2
    min_gap: float = 0.004            # between bounding circles of two objects
    half_size: tuple[float, float] = (0.012, 0.06)   # box / L / T / wedge horizontal half sizes
    half_height: tuple[float, float] = (0.012, 0.05)
    radius: tuple[float, float] = (0.015, 0.04)      # spheres, capsules, prisms
    capsule_half_length: tuple[float, float] = (0.015, 0.06)
    thickness: tuple[float, float] = (0.015, 0.035)  # arms of L and T shapes
    prism_sides: tuple[int, ...] = (6, 8)            # even: parallel faces; <= 16 sides
    friction: tuple[float, float] = (0.5, 1.0)
    density: float = 500.0
    table_half_size: tuple[float, float, float] = (0.8, 0.8, 0.02)
    table_rgba: tuple[float, float, float, float] = (0.55, 0.45, 0.35, 1.0)
    # Gripper (Franka hand, docs/FACTS.md §8) used to generate and filter grasps.
    gripper_max_opening: float = 0.08
    opening_margin: float = 0.006     # an opening must leave this much play
    jaw_sizes: tuple[float, ...] = (0.01, 0.02, 0.03)
    finger_thickness: float = 0.012   # along the opening direction
    finger_length: float = 0.05       # fingertip to palm
    finger_tip_below: float = 0.008   # how far the finger extends below the grasp point
    hand_half_extent: tuple[float, float] = (0.105, 0.03)  # palm, along opening / jaw
    grasp_depth: float = 0.02         # grasp point below the object's top
    clearance: float = 0.002
    grasp_spacing: float = 0.012      # between grasp centres along a face
    round_angles: int = 6             # angles per round grasp (spheres, standing capsules)
    # Procedural irregular objects (hrg_jax.shapes).
    irregular_half_size: tuple[float, float] = (0.015, 0.045)  # blobs, rocks, extrusions, U
    irregular_height: tuple[float, float] = (0.02, 0.07)
    container_radius: tuple[float, float] = (0.025, 0.05)      # mugs, bowls, pans (base, outer)
    wall_thickness: tuple[float, float] = (0.004, 0.008)
    # User meshes (shapes.load_mesh_library): kinds "mesh" / "mesh:<name>".
    mesh_dir: str | None = None
    mesh_size: tuple[float, float] = (0.04, 0.10)  # longest bounding-box side of a mesh object
    mesh_max_parts: int = 8
    # General grasp labeller (hrg_jax.labeller).
    labeller: str = "auto"            # "auto": analytic for primitives; "geometric": all kinds
    label_friction: float = 0.5       # antipodal: contact line within atan(mu) of each normal
    label_yaws: int = 12              # opening directions over a half turn
    label_spacing: float = 0.004      # between parallel opening lines
    label_level_step: float = 0.004   # between the heights tried
    min_contact_height: float = 0.003  # material above and below the grasp height at a contact
    jaw_support_tol: float = 0.004    # contact depth change across the jaw
    label_alt_levels: int = 3         # shallower heights tried when the preferred one collides


@dataclass(frozen=True)
class Part:
    """One convex geom of an object, in the object's frame."""

    type: str                  # "box" | "sphere" | "capsule" | "mesh"
    size: tuple[float, ...]    # MuJoCo geom size (box half sizes; radius[, half length])
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    vertices: np.ndarray | None = None  # [V, 3] (mesh only, part frame), V <= 32

    def __eq__(self, other: object) -> bool:
        """Field-wise equality, vertex arrays compared by value."""
        if not isinstance(other, Part):
            return NotImplemented
        same_v = (self.vertices is None and other.vertices is None) or (
            self.vertices is not None and other.vertices is not None
            and np.array_equal(self.vertices, other.vertices))
        fields = lambda q: (q.type, q.size, q.pos, q.quat)  # noqa: E731
        return fields(self) == fields(other) and same_v

    __hash__ = None  # mutable vertex arrays: not hashable


@dataclass(frozen=True)
class ObjectSpec:
    """An object: kind, pose (yaw only), colour, friction, parts and grasp families."""

    kind: str
    size: tuple[float, ...]    # kind-specific dimensions (documented in _make_object)
    pos: tuple[float, float, float]
    yaw: float
    rgba: tuple[float, float, float, float]
    friction: float
    parts: tuple[Part, ...]
    height: float              # top of the object above the table
    radius: float              # bounding circle radius of the footprint

    @property
    def quat(self) -> tuple[float, float, float, float]:
        """Body orientation as a MuJoCo quaternion (w, x, y, z)."""
        return (float(np.cos(self.yaw / 2)), 0.0, 0.0, float(np.sin(self.yaw / 2)))


@dataclass(frozen=True)
class Scene:
    """A sampled scene: objects on the table and the config that produced it."""

    objects: tuple[ObjectSpec, ...]
    config: SceneConfig = field(default_factory=SceneConfig)

    @property
    def heights(self) -> np.ndarray:
        """Top z of every object above the table [N]."""
        return np.array([o.height for o in self.objects], dtype=np.float64)


def _quat_y90() -> tuple[float, float, float, float]:
    """Quaternion turning a part's z axis onto its x axis (capsules lying along x)."""
    return (float(np.sqrt(0.5)), 0.0, float(np.sqrt(0.5)), 0.0)


def _prism_vertices(poly_xy: np.ndarray, z0: float, z1: float) -> np.ndarray:
    """Vertices [2V, 3] of a vertical prism over a convex polygon."""
    n = len(poly_xy)
    return np.concatenate([np.c_[poly_xy, np.full(n, z0)], np.c_[poly_xy, np.full(n, z1)]])


def _make_object(kind: str, rng: np.random.Generator, c: SceneConfig) -> tuple[tuple, tuple[Part, ...], float]:
    """Random dimensions and parts of one object of ``kind``: (size, parts, height)."""
    u = rng.uniform
    if kind == "box":  # size = half sizes (hx, hy, hz)
        hx, hy, hz = u(*c.half_size), u(*c.half_size), u(*c.half_height)
        return (hx, hy, hz), (Part("box", (hx, hy, hz), (0, 0, hz)),), 2 * hz
    if kind == "sphere":  # size = (radius,)
        r = u(*c.radius)
        return (r,), (Part("sphere", (r,), (0, 0, r)),), 2 * r
    if kind == "capsule_lying":  # size = (radius, half length), axis along object x
        r, hl = u(*c.radius), u(*c.capsule_half_length)
        return (r, hl), (Part("capsule", (r, hl), (0, 0, r), _quat_y90()),), 2 * r
    if kind == "capsule_standing":  # size = (radius, half length), axis vertical
        r, hl = u(*c.radius), u(*c.capsule_half_length)
        return (r, hl), (Part("capsule", (r, hl), (0, 0, r + hl)),), 2 * (r + hl)
    if kind == "prism":  # size = (sides, circumradius, height): regular polygon, vertical
        n = int(rng.choice(c.prism_sides))
        rr, h = u(*c.radius), 2 * u(*c.half_height)
        ang = 2 * np.pi * np.arange(n) / n
        poly = rr * np.c_[np.cos(ang), np.sin(ang)]
        return (n, rr, h), (Part("mesh", (), (0, 0, 0), vertices=_prism_vertices(poly, 0, h)),), h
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
    if kind in IRREGULAR_KINDS or kind.startswith(MESH_KIND + ":"):
        from hrg_jax import shapes  # size, parts and height documented per builder there

        return shapes.make_object(kind, rng, c)
    raise ValueError(f"unknown object kind {kind!r}; expected one of {KINDS} or 'mesh:<name>'")


def _footprint_radius(parts: tuple[Part, ...]) -> float:
    """Radius of a circle about the object origin containing every part's footprint."""
    radii = []
    for p in parts:
        if p.type == "mesh":
            radii.append(np.linalg.norm(np.asarray(p.vertices)[:, :2], axis=1).max())
        elif p.type == "box":
            radii.append(np.hypot(abs(p.pos[0]) + p.size[0], abs(p.pos[1]) + p.size[1]))
        else:  # sphere or capsule, its axis along x or z
            lying = p.type == "capsule" and abs(p.quat[0]) < 0.99
            reach = p.size[0] + (p.size[1] if lying else 0.0)
            radii.append(np.hypot(p.pos[0], p.pos[1]) + reach)
    return float(max(radii))


def is_clear(xy, radius: float, others, min_gap: float) -> bool:
    """Whether a footprint circle (centre xy, radius) keeps min_gap from every object in others."""
    return all(np.hypot(*(np.asarray(xy) - o.pos[:2])) > radius + o.radius + min_gap for o in others)


def sample_scene(rng: np.random.Generator, config: SceneConfig = SceneConfig()) -> Scene:
    """Random scene of min..max objects resting on the table, bounding circles disjoint."""
    c = config
    bad = [k for k in c.kinds if k not in KINDS and k != MESH_KIND and not k.startswith(MESH_KIND + ":")]
    if bad or not c.kinds:
        raise ValueError(f"SceneConfig.kinds: {bad or 'empty'}; expected kinds of {KINDS}, "
                         f"'{MESH_KIND}' or '{MESH_KIND}:<name>'")
    n = int(rng.integers(c.min_objects, c.max_objects + 1))
    weights = None if c.kind_weights is None else np.asarray(c.kind_weights) / np.sum(c.kind_weights)
    objects: list[ObjectSpec] = []
    for _ in range(n):
        kind = str(rng.choice(list(c.kinds), p=weights))
        if kind == MESH_KIND:  # one of the library's meshes (a draw only for this kind)
            from hrg_jax import shapes

            names = shapes.library_names(c)
            kind = f"{MESH_KIND}:{names[int(rng.integers(len(names)))]}"
        size, parts, height = _make_object(kind, rng, c)
        radius = _footprint_radius(parts)
        yaw = float(rng.uniform(-np.pi, np.pi))
        rgba = (*(float(v) for v in rng.uniform(0.08, 0.95, 3)), 1.0)
        friction = float(rng.uniform(*c.friction))
        for _try in range(60):  # rejection sampling of a free spot
            xy = rng.uniform(-c.workspace_half, c.workspace_half, 2)
            if is_clear(xy, radius, objects, c.min_gap):
                objects.append(ObjectSpec(kind, tuple(float(s) for s in size),
                                          (float(xy[0]), float(xy[1]), TABLE_TOP_Z), yaw, rgba,
                                          friction, parts, float(height), radius))
                break
    return Scene(tuple(objects), c)


def _f(values) -> str:
    """Space-separated floats for MJCF attributes."""
    return " ".join(f"{float(v):.6g}" for v in values)


def object_xml(scene: Scene, prefix: str = "obj") -> tuple[str, str]:
    """(assets_xml, worldbody_xml) of the objects: free bodies ``obj{i}`` with materials."""
    assets, bodies = [], []
    for i, o in enumerate(scene.objects):
        name = f"{prefix}{i}"
        assets.append(f'<material name="{name}_mat" rgba="{_f(o.rgba)}"/>')
        geoms = []
        for j, p in enumerate(o.parts):
            common = (f'name="{name}_g{j}" material="{name}_mat" friction="{o.friction:.4g} 0.005 0.0001" '
                      f'density="{scene.config.density:g}"')
            if p.type == "mesh":
                assets.append(f'<mesh name="{name}_m{j}" vertex="{_f(np.ravel(p.vertices))}"/>')
                geoms.append(f'<geom type="mesh" mesh="{name}_m{j}" {common}/>')
            else:
                geoms.append(f'<geom type="{p.type}" size="{_f(p.size)}" pos="{_f(p.pos)}" '
                             f'quat="{_f(p.quat)}" {common}/>')
        bodies.append(f'<body name="{name}" pos="{_f(o.pos)}" quat="{_f(o.quat)}">'
                      f'<freejoint name="{name}_free"/>{"".join(geoms)}</body>')
    return "\n".join(assets), "\n".join(bodies)


def table_xml(config: SceneConfig) -> tuple[str, str]:
    """(assets_xml, worldbody_xml) of the table box whose top is at TABLE_TOP_Z."""
    hx, hy, hz = config.table_half_size
    asset = f'<material name="table_mat" rgba="{_f(config.table_rgba)}"/>'
    geom = (f'<geom name="table" type="box" size="{_f((hx, hy, hz))}" '
            f'pos="0 0 {TABLE_TOP_Z - hz:.6g}" material="table_mat"/>')
    return asset, geom


def scene_mjcf(scene: Scene, *, with_table: bool = True, extra_worldbody: str = "",
               extra_assets: str = "") -> str:
    """A complete MJCF model of the scene (table, light, objects) as a string."""
    obj_assets, obj_bodies = object_xml(scene)
    tab_asset, tab_geom = table_xml(scene.config) if with_table else ("", "")
    return f"""<mujoco model="hrg_scene">
  <compiler angle="radian"/>
  <visual><headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>
    <global offwidth="1024" offheight="1024"/></visual>
  <asset>
{tab_asset}
{obj_assets}
{extra_assets}
  </asset>
  <worldbody>
    <light name="sun" pos="0.3 -0.2 2.0" dir="-0.15 0.1 -1" directional="true" diffuse="0.5 0.5 0.5"/>
{tab_geom}
{obj_bodies}
{extra_worldbody}
  </worldbody>
</mujoco>
"""


# ----------------------------------------------------------------------------------------
# Geometry of parts: interior points (for jaw collision checks) and antipodal grasps.

def quat_to_mat(q) -> np.ndarray:
    """Rotation matrix of a MuJoCo quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _hull_planes(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward face planes (normals [F,3], offsets [F]) of the convex hull of a few vertices."""
    key = np.ascontiguousarray(v, dtype=np.float64).tobytes()
    if key not in _HULL_CACHE:
        if len(_HULL_CACHE) > 512:
            _HULL_CACHE.clear()
        _HULL_CACHE[key] = _hull_planes_uncached(np.asarray(v, dtype=np.float64))
    return _HULL_CACHE[key]


_HULL_CACHE: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}


def _hull_planes_uncached(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hull faces from qhull, one plane per distinct facet: outward normals [F,3], offsets [F]."""
    from scipy.spatial import ConvexHull

    eq = ConvexHull(v).equations                     # rows (n, d): n @ x + d <= 0 inside
    eq = np.unique(np.round(eq, 12), axis=0)          # coplanar triangles share one plane
    return eq[:, :3], -eq[:, 3]


def _inside(part: Part, pts: np.ndarray) -> np.ndarray:
    """Whether points [P,3] given in the part's own frame lie inside it."""
    if part.type == "box":
        return np.all(np.abs(pts) <= np.asarray(part.size) + 1e-9, axis=1)
    if part.type == "sphere":
        return np.linalg.norm(pts, axis=1) <= part.size[0] + 1e-9
    if part.type == "capsule":
        r, hl = part.size
        nearest = np.c_[np.zeros((len(pts), 2)), np.clip(pts[:, 2], -hl, hl)]
        return np.linalg.norm(pts - nearest, axis=1) <= r + 1e-9
    normals, offsets = _hull_planes(np.asarray(part.vertices))
    return np.all(pts @ normals.T <= offsets + 1e-9, axis=1)


def _extent(part: Part) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of a part in its own frame."""
    if part.type == "box":
        return -np.asarray(part.size), np.asarray(part.size)
    if part.type == "sphere":
        return np.full(3, -part.size[0]), np.full(3, part.size[0])
    if part.type == "capsule":
        r, hl = part.size
        return np.array([-r, -r, -hl - r]), np.array([r, r, hl + r])
    v = np.asarray(part.vertices)
    return v.min(0), v.max(0)


def part_points(part: Part, spacing: float = 0.004) -> np.ndarray:
    """Points [P,3] on a part's boundary shell (object frame), at most ``spacing`` apart.

    A shell suffices for the jaw checks: every checked region is unbounded upwards, so it
    meets a solid only if it contains some of the solid's boundary.
    """
    lo, hi = _extent(part)
    axes = [np.linspace(a, b, max(2, int(np.ceil((b - a) / spacing)) + 1)) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    inside = _inside(part, grid.reshape(-1, 3)).reshape(grid.shape[:3])
    padded = np.pad(inside, 1, constant_values=False)
    interior = inside.copy()
    for ax in range(3):
        for sh in (-1, 1):
            interior &= np.roll(padded, sh, axis=ax)[1:-1, 1:-1, 1:-1]
    pts = grid[inside & ~interior]
    return pts @ quat_to_mat(part.quat).T + np.asarray(part.pos)


def _face_pairs(poly: np.ndarray) -> list[tuple[float, float, np.ndarray, float]]:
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


def _local_grasps(o: ObjectSpec, c: SceneConfig) -> list[tuple[float, float, float, float, float, float]]:
    """Antipodal grasps of one object, object frame: (x, y, z, yaw, opening, jaw)."""
    min_z = TABLE_TOP_Z + c.finger_tip_below + c.clearance
    out: list[tuple[float, float, float, float, float, float]] = []

    def along(centre, yaw, opening, z, seg_len, face_len):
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

    def round_(centre, opening, z):
        for yaw in np.arange(c.round_angles) * np.pi / c.round_angles:
            along(centre, float(yaw), opening, z, 0.0, None)

    for p in o.parts:
        px, py, pz = p.pos
        if p.type == "box" or (p.type == "mesh" and o.kind == "prism"):
            if p.type == "box":
                hx, hy, hz = p.size
                poly = np.array([[px - hx, py - hy], [px + hx, py - hy], [px + hx, py + hy], [px - hx, py + hy]])
                top = pz + hz
            else:
                v = p.vertices
                poly, top = v[v[:, 2] == v[:, 2].min()][:, :2], float(v[:, 2].max())
            for yaw, opening, centre, overlap in _face_pairs(poly):
                along(centre, yaw, opening, max(top - c.grasp_depth, min_z), overlap, overlap)
        elif p.type == "sphere":
            round_((px, py), 2 * p.size[0], pz)
        elif p.type == "capsule" and o.kind == "capsule_lying":
            r, hl = p.size
            along((px, py), np.pi / 2, 2 * r, pz, 2 * hl, None)  # across the axis
            along((px, py), 0.0, 2 * (r + hl), pz, 0.0, None)    # end to end
        elif p.type == "capsule":
            r, hl = p.size
            round_((px, py), 2 * r, float(np.clip(pz + hl + r - c.grasp_depth, pz - hl, pz + hl)))
        elif o.kind == "wedge":  # grasp across the triangular faces where the ramp is high enough
            hx, hy, h = o.size
            height = lambda x: h * (hx - x) / (2 * hx)  # noqa: E731
            x_max = hx - 2 * hx * (min_z + 0.005) / h
            if x_max > -hx:
                along(((x_max - hx) / 2, 0.0), np.pi / 2, 2 * hy,
                      lambda s: max(height((x_max - hx) / 2 - s) - c.grasp_depth, min_z),
                      x_max + hx, x_max + hx)
    return out


@dataclass(frozen=True)
class GraspSet:
    """World-frame top-down grasps: centre [G,3], yaw, opening, jaw [G], object, height [G]."""

    center: np.ndarray
    yaw: np.ndarray      # angle of the opening direction about world z, in [-pi/2, pi/2)
    opening: np.ndarray  # distance between the contact faces (m)
    jaw: np.ndarray      # finger (jaw) size along the contact face (m)
    obj: np.ndarray      # object index (int32)
    height: np.ndarray   # top z of that object above the table

    def __len__(self) -> int:
        """Number of grasps."""
        return len(self.yaw)


def _wrap_half_pi(a: np.ndarray) -> np.ndarray:
    """Wrap angles into [-pi/2, pi/2) (grasps are symmetric under a half turn)."""
    return (a + np.pi / 2) % np.pi - np.pi / 2


def _object_rows(o: ObjectSpec, c: SceneConfig) -> np.ndarray:
    """Object-frame grasp rows (x, y, z, yaw, opening, jaw, line, position, rank) of one object:
    analytic for primitives (each its own line, rank 0) or from hrg_jax.labeller."""
    if c.labeller not in ("auto", "geometric"):
        raise ValueError(f"SceneConfig.labeller must be 'auto' or 'geometric', got {c.labeller!r}")
    if c.labeller == "auto" and o.kind in PRIMITIVE_KINDS:
        rows = np.array(_local_grasps(o, c), dtype=np.float64).reshape(-1, 6)
        rows = rows[rows[:, 4] <= c.gripper_max_opening - c.opening_margin]
        return np.c_[rows, np.arange(len(rows)), np.zeros((len(rows), 2))]
    from hrg_jax import labeller

    return labeller.label_object(o.parts, c)


def object_grasps(o: ObjectSpec, c: SceneConfig) -> np.ndarray:
    """Antipodal grasps of one object alone (before collision checks), object frame: rows
    (x, y, z, yaw, opening, jaw), the preferred height of each only."""
    rows = _object_rows(o, c)
    return rows[rows[:, 8] == 0, :6]


def _best_per_line(g: np.ndarray) -> np.ndarray:
    """Mask keeping, per (object, line) and cluster of positions within 1 cm, the lowest rank."""
    order = np.lexsort((g[:, 10], g[:, 9], g[:, 8], g[:, 6]))
    s = g[order]
    new = np.r_[True, (np.diff(s[:, 6]) != 0) | (np.diff(s[:, 8]) != 0) | (np.diff(s[:, 9]) > 0.01)]
    cluster = np.cumsum(new) - 1
    best = np.full(cluster[-1] + 1, np.inf)
    np.minimum.at(best, cluster, s[:, 10])
    first = np.zeros(len(s), bool)
    pick = s[:, 10] == best[cluster]
    _, idx = np.unique(cluster[pick], return_index=True)
    first[np.nonzero(pick)[0][idx]] = True
    keep = np.zeros(len(g), bool)
    keep[order] = first
    return keep


def _jaws_clear(g: np.ndarray, q: np.ndarray, own: np.ndarray, c: SceneConfig) -> np.ndarray:
    """Whether each grasp row's open fingers, palm and the gap between the fingers are free of
    the scene's shell points q [P,3] (owner object own [P]); points that cannot be in any of
    these regions (too far or too low for a whole object's grasps) are dropped first."""
    cl, ft, half_open = c.clearance, c.finger_thickness, c.gripper_max_opening / 2
    ok = np.ones(len(g), bool)
    r_fingers = np.hypot(half_open + ft + cl, max(c.jaw_sizes, default=0.0) / 2 + cl) + 1e-6
    r_palm = np.hypot(c.hand_half_extent[0] + cl, c.hand_half_extent[1] + cl) + 1e-6
    for i in np.unique(g[:, 6]):
        sel = np.nonzero(g[:, 6] == i)[0]
        gi = g[sel]
        lo, hi, z0 = gi[:, :2].min(0), gi[:, :2].max(0), gi[:, 2].min()
        near = lambda r: np.all((q[:, :2] >= lo - r) & (q[:, :2] <= hi + r), axis=1)  # noqa: E731
        keep = ((near(r_fingers) & (q[:, 2] >= z0 - c.finger_tip_below - cl - 1e-6))
                | (near(r_palm) & (q[:, 2] >= z0 + c.finger_length - c.finger_tip_below - cl - 1e-6)))
        qs, os_ = q[keep], own[keep]
        for k0 in range(0, len(gi), 256):  # bounded [G,P] temporaries
            gk = gi[k0:k0 + 256]
            rel = qs[None, :, :] - gk[:, None, :3]                                    # [G,P,3]
            a = rel[..., 0] * np.cos(gk[:, 3:4]) + rel[..., 1] * np.sin(gk[:, 3:4])   # along opening
            b = -rel[..., 0] * np.sin(gk[:, 3:4]) + rel[..., 1] * np.cos(gk[:, 3:4])  # along jaw
            h = rel[..., 2]
            below = h >= -c.finger_tip_below - cl
            in_jaw = np.abs(b) <= gk[:, 5:6] / 2 + cl
            finger = in_jaw & below & (np.abs(np.abs(a) - half_open - ft / 2) <= ft / 2 + cl)
            palm = ((np.abs(a) <= c.hand_half_extent[0] + cl) & (np.abs(b) <= c.hand_half_extent[1] + cl)
                    & (h >= c.finger_length - c.finger_tip_below - cl))
            # Nothing may lie between the open fingers except the grasped object within its opening.
            beyond_faces = (os_[None, :] != gk[:, 6:7]) | (np.abs(a) > gk[:, 4:5] / 2 + cl)
            between = in_jaw & below & (np.abs(a) <= half_open) & beyond_faces
            ok[sel[k0:k0 + 256]] = ~np.any(finger | palm | between, axis=1)
    return ok


def grasp_candidates(scene: Scene, spacing: float = 0.004) -> GraspSet:
    """Antipodal top-down grasps of every object whose open jaws and palm hit nothing."""
    c = scene.config
    rows, pts, owner = [], [], []
    for i, o in enumerate(scene.objects):
        rot = quat_to_mat(o.quat)
        for p in o.parts:
            q = part_points(p, spacing) @ rot.T + np.asarray(o.pos)
            pts.append(q)
            owner.append(np.full(len(q), i))
        local = _object_rows(o, c)
        if len(local):
            xy = local[:, :2] @ rot[:2, :2].T + np.asarray(o.pos[:2])
            n = len(local)
            rows.append(np.c_[xy, o.pos[2] + local[:, 2], o.yaw + local[:, 3], local[:, 4:6],
                              np.full(n, i), np.full(n, o.height), local[:, 6:9]])
    if not rows:
        e = np.zeros((0,))
        return GraspSet(np.zeros((0, 3)), e, e, e, e.astype(np.int32), e)
    g = np.concatenate(rows)
    ok = _jaws_clear(g, np.concatenate(pts), np.concatenate(owner), c)
    ok &= g[:, 2] - c.finger_tip_below >= TABLE_TOP_Z + c.clearance - 1e-9  # fingers above table
    g = g[ok]
    if len(g):  # one height per grasp: the preferred one that is clear
        g = g[_best_per_line(g)]
    return GraspSet(g[:, :3].copy(), _wrap_half_pi(g[:, 3]), g[:, 4].copy(), g[:, 5].copy(),
                    g[:, 6].astype(np.int32), g[:, 7].copy())
