"""A scene as MuJoCo MJCF: the table, a light and the objects as free bodies of convex geoms."""
from __future__ import annotations

import numpy as np

from hrg_jax.world.scene_config import TABLE_TOP_Z, SceneConfig
from hrg_jax.world.scenes import Scene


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
