"""Seeded tabletop scenes: one generator for the synthetic dataset and the MJX simulator.

Every object is a free body resting on the table (config.TABLE_TOP_Z) with only a yaw
rotation; it is made of convex parts that MJX can collide (boxes, capsules, spheres and
convex meshes of at most 32 vertices; no cylinders or ellipsoids, which MJX cannot collide
with boxes). Body frames sit on the table top under the object. ``make_object`` builds one
object of any kind (hrg_jax.world.primitives, hrg_jax.world.shapes), ``sample_scene`` places
1-5 of them; hrg_jax.world.antipodal labels a scene, hrg_jax.world.mjcf writes it for MuJoCo.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hrg_jax.world import meshes, shapes
from hrg_jax.world.scene_config import EXTRA_KINDS, IRREGULAR_KINDS, KINDS, MAX_HEIGHT_DRAWS, MESH_KIND, PRIMITIVE_KINDS, \
    TABLE_TOP_Z, SceneConfig, is_kind
from hrg_jax.world.geometry import Part, footprint_radius
from hrg_jax.world.primitives import make_primitive


@dataclass(frozen=True)
class ObjectSpec:
    """An object: kind, pose (yaw only), colour, friction, parts and grasp families."""

    kind: str
    size: tuple[float, ...]    # kind-specific dimensions (documented per builder: primitives, shapes)
    pos: tuple[float, float, float]
    yaw: float
    rgba: tuple[float, float, float, float]
    friction: float
    parts: tuple[Part, ...]
    height: float              # top of the object above the table
    radius: float              # bounding circle radius of the footprint
    mass: float | None = None  # kg; None: SceneConfig.density times the parts' volume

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


def make_object(kind: str, rng: np.random.Generator, c: SceneConfig) -> tuple[tuple, tuple[Part, ...], float]:
    """Random dimensions and parts of one object of ``kind``: (size, parts, height)."""
    if kind in PRIMITIVE_KINDS:
        return make_primitive(kind, rng, c)
    if kind in IRREGULAR_KINDS or kind in EXTRA_KINDS or kind.startswith(MESH_KIND + ":"):
        return shapes.make_irregular(kind, rng, c)
    raise ValueError(f"unknown object kind {kind!r}; expected one of {KINDS + EXTRA_KINDS} or 'mesh:<name>'")


def is_clear(xy, radius: float, others, min_gap: float) -> bool:
    """Whether a footprint circle (centre xy, radius) keeps min_gap from every object in others."""
    return all(np.hypot(*(np.asarray(xy) - o.pos[:2])) > radius + o.radius + min_gap for o in others)


def sample_scene(rng: np.random.Generator, config: SceneConfig = SceneConfig()) -> Scene:
    """Random scene of min..max objects resting on the table, bounding circles disjoint."""
    c = config
    bad = [k for k in c.kinds if not is_kind(k)]
    if bad or not c.kinds:
        raise ValueError(f"SceneConfig.kinds: {bad or 'empty'}; expected kinds of {KINDS}, "
                         f"'{MESH_KIND}' or '{MESH_KIND}:<name>'")
    n = int(rng.integers(c.min_objects, c.max_objects + 1))
    weights = None if c.kind_weights is None else np.asarray(c.kind_weights) / np.sum(c.kind_weights)
    objects: list[ObjectSpec] = []
    for _ in range(n):
        kind = str(rng.choice(list(c.kinds), p=weights))
        if kind == MESH_KIND:  # one of the library's meshes (a draw only for this kind)
            names = meshes.library_names(c)
            kind = f"{MESH_KIND}:{names[int(rng.integers(len(names)))]}"
        size, parts, height = make_object(kind, rng, c)
        for _draw in range(MAX_HEIGHT_DRAWS - 1 if c.max_height > 0 else 0):
            if height <= c.max_height:
                break
            again = make_object(kind, rng, c)
            if again[2] < height:  # a kind that cannot fit (a mug under 5 cm) keeps its lowest draw
                size, parts, height = again
        radius = footprint_radius(parts)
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
