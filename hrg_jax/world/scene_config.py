"""The scene world's settings: object kinds and the ranges of a random scene (SceneConfig).

World frame: the table top is the plane z = TABLE_TOP_Z (the table is a box below it), the
workspace is centred at (0, 0). Kinds: the primitives (PRIMITIVE_KINDS, with analytic grasp
formulas, hrg_jax.world.primitives), procedural irregular objects (IRREGULAR_KINDS,
hrg_jax.world.shapes) and, with ``SceneConfig.mesh_dir``, user meshes (hrg_jax.world.meshes; "mesh" draws one of
the library at random, "mesh:<name>" a given one).
"""
from __future__ import annotations

from dataclasses import dataclass

TABLE_TOP_Z: float = 0.0
PRIMITIVE_KINDS: tuple[str, ...] = ("box", "capsule_lying", "capsule_standing", "sphere", "prism",
                                    "wedge", "L", "T")
IRREGULAR_KINDS: tuple[str, ...] = ("blob", "rock", "rock_cluster", "extrusion", "mug", "bowl",
                                    "pan", "U")
KINDS: tuple[str, ...] = PRIMITIVE_KINDS + IRREGULAR_KINDS  # every built-in kind (the default)
# irregular kinds drawn only when named (--synthetic-kinds all,tool): the default data keeps its
# kinds and cache keys
EXTRA_KINDS: tuple[str, ...] = ("tool",)
MESH_KIND = "mesh"
MAX_HEIGHT_DRAWS = 12  # draws of one object's dimensions under SceneConfig.max_height  # in SceneConfig.kinds: a random mesh of SceneConfig.mesh_dir


@dataclass(frozen=True)
class SceneConfig:
    """Ranges of a random scene (metres, radians); defaults suit the Franka hand."""

    min_objects: int = 1
    max_objects: int = 5
    kinds: tuple[str, ...] = KINDS
    kind_weights: tuple[float, ...] | None = None  # None: uniform over ``kinds``
    workspace_half: float = 0.12      # object centres in [-w, w]^2
    # > 0: an object taller than this (m) is drawn again, up to MAX_HEIGHT_DRAWS times (then kept
    # at the lowest drawn), so scenes match a real set's flat objects (docs/DATA.md); 0: no limit
    max_height: float = 0.0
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
    # Procedural irregular objects (hrg_jax.world.shapes).
    irregular_half_size: tuple[float, float] = (0.015, 0.045)  # blobs, rocks, extrusions, U
    irregular_height: tuple[float, float] = (0.02, 0.07)
    container_radius: tuple[float, float] = (0.025, 0.05)      # mugs, bowls, pans (base, outer)
    wall_thickness: tuple[float, float] = (0.004, 0.008)
    # User meshes (meshes.load_mesh_library): kinds "mesh" / "mesh:<name>".
    mesh_dir: str | None = None
    mesh_size: tuple[float, float] | None = (0.04, 0.10)  # longest bounding-box side; None: the file's size
    mesh_max_parts: int = 8
    # General grasp labeller (hrg_jax.world.labeller).
    labeller: str = "auto"            # "auto": analytic for primitives; "geometric": all kinds
    label_friction: float = 0.5       # antipodal: contact line within atan(mu) of each normal
    label_yaws: int = 12              # opening directions over a half turn
    label_spacing: float = 0.004      # between parallel opening lines
    label_level_step: float = 0.004   # between the heights tried
    min_contact_height: float = 0.003  # material above and below the grasp height at a contact
    jaw_support_tol: float = 0.004    # contact depth change across the jaw
    label_alt_levels: int = 3         # shallower heights tried when the preferred one collides


def is_kind(kind: str) -> bool:
    """Whether ``kind`` names a built-in kind, 'mesh' or 'mesh:<name>'."""
    return kind in KINDS or kind in EXTRA_KINDS or kind == MESH_KIND or kind.startswith(MESH_KIND + ":")


def kinds_from_spec(spec: str, mesh_dir: str | None = None) -> tuple[str, ...]:
    """The scene generator's kinds for ``--synthetic-kinds`` (all | primitives | irregular |
    meshes | a comma list of kinds and of those names, e.g. all,tool); ``mesh_dir`` adds its
    meshes to the named sets."""
    named = {"all": KINDS, "primitives": PRIMITIVE_KINDS, "irregular": IRREGULAR_KINDS, "meshes": ()}
    items = [k.strip() for k in spec.split(",") if k.strip()]
    kinds = tuple(dict.fromkeys(k for item in items for k in (named[item] if item in named else (item,))))
    if mesh_dir and MESH_KIND not in kinds and any(item in named for item in items):
        kinds = kinds + (MESH_KIND,)
    bad = [k for k in kinds if not is_kind(k)]
    if bad or not kinds:
        raise ValueError(f"--synthetic-kinds {spec!r}: {bad or 'no kinds'}; expected all, primitives, "
                         f"irregular, meshes (with --synthetic-meshes) or a comma list of those and of "
                         f"{KINDS + EXTRA_KINDS}")
    if any(k.startswith(MESH_KIND) for k in kinds) and not mesh_dir:
        raise ValueError(f"--synthetic-kinds {spec!r} draws user meshes: give --synthetic-meshes DIR")
    return kinds
