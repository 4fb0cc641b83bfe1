"""The MJCF of the pushing scene (:func:`make_model_xml`) and its parts, shared with the GL reference
renderer (:mod:`evf_rl.testing`): the object's footprint prisms (:func:`object_mjcf`), the visual
settings, the light and the materials. Pure strings and NumPy, no MuJoCo; the physics settings are
those of :mod:`evf_rl.envs.pushing` (elliptic cones, Newton, ``implicitfast``, dt = 5 ms).
"""

from __future__ import annotations

import numpy as np

from evf_rl.envs.objects import ObjectSpec
from evf_rl.envs.scene import (
    EMISSION,
    FLOOR_RGBA,
    LIGHT_AMBIENT,
    LIGHT_DIFFUSE,
    PHYSICS_DT,
    PUSHER_HALF_HEIGHT,
    PUSHER_RADIUS,
    PUSHER_RGBA,
    VIEW_SIZE,
)

__all__ = ["FLOOR_MATERIAL_XML", "LIGHT_XML", "PUSHER_MATERIAL_XML", "VISUAL_XML", "make_model_xml", "object_mjcf"]


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.ravel(values))


def object_mjcf(spec: ObjectSpec, *, prefix: str = "", physics: bool = True) -> tuple[str, str]:
    """MJCF snippets (assets, geoms) of an object's footprint prisms (and hidden weights).

    Args:
        spec: the object.
        prefix: name prefix (arenas of a tiled render model).
        physics: include masses, friction, contact bits and the hidden weights; ``False`` gives
            visual-only geoms for render models.

    Returns:
        ``(asset_xml, geom_xml)``.
    """
    assets, geoms = [], []
    h = spec.half_height
    area = spec.area
    assets.append(f'<material name="{prefix}object" rgba="{_fmt(spec.rgba)}" emission="{EMISSION}" '
                  f'specular="0" shininess="0"/>')
    for k, part in enumerate(spec.parts):
        verts = np.concatenate([np.c_[part, np.full(len(part), -h)], np.c_[part, np.full(len(part), h)]])
        assets.append(f'<mesh name="{prefix}part{k}" vertex="{_fmt(verts)}"/>')
        extra = (f'mass="{spec.mass * abs(_area(part)) / area:.6g}" contype="2" conaffinity="1" condim="3" '
                 f'friction="{spec.friction:.6g} 0.005 0.0001"' if physics else 'contype="0" conaffinity="0"')
        geoms.append(f'<geom name="{prefix}object_part{k}" type="mesh" mesh="{prefix}part{k}" '
                     f'material="{prefix}object" {extra}/>')
    if physics:
        for k, (x, y, m) in enumerate(spec.weights):
            geoms.append(f'<geom name="weight{k}" type="sphere" size="0.005" pos="{x:.6g} {y:.6g} 0" '
                         f'mass="{m:.6g}" contype="0" conaffinity="0" group="3" rgba="0 0 0 0"/>')
    return "\n".join(assets), "\n".join(geoms)


def _area(part: np.ndarray) -> float:
    x, y = part[:, 0], part[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


VISUAL_XML = """
  <visual>
    <global offwidth="{offsize}" offheight="{offsize}"/>
    <quality offsamples="0" shadowsize="0"/>
    <headlight active="0"/>
  </visual>"""
# Only a directional light (no headlight, no specular): shading does not depend on where an object
# is in the frame, so a tile of a tiled render equals a single-view render.
LIGHT_XML = (f'<light name="sun" directional="true" castshadow="false" pos="0 0 2" dir="0 0 -1" '
             f'ambient="{_fmt([LIGHT_AMBIENT] * 3)}" diffuse="{_fmt([LIGHT_DIFFUSE] * 3)}" specular="0 0 0"/>')
FLOOR_MATERIAL_XML = f'<material name="floor" rgba="{_fmt(FLOOR_RGBA)}" specular="0" shininess="0"/>'
PUSHER_MATERIAL_XML = f'<material name="pusher" rgba="{_fmt(PUSHER_RGBA)}" specular="0" emission="{EMISSION}"/>'


def make_model_xml(spec: ObjectSpec, *, image_size: int = 64) -> str:
    """The MJCF of the pushing scene for one object.

    Args:
        spec: the object.
        image_size: largest render size needed (sets the offscreen buffer).

    Returns:
        the MJCF string (no external assets).
    """
    obj_assets, obj_geoms = object_mjcf(spec)
    return f"""<mujoco model="pushing-{spec.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{PHYSICS_DT}" cone="elliptic" integrator="implicitfast" solver="Newton"/>
  {VISUAL_XML.format(offsize=max(64, image_size))}
  <asset>
    {FLOOR_MATERIAL_XML}
    {PUSHER_MATERIAL_XML}
    {obj_assets}
  </asset>
  <worldbody>
    {LIGHT_XML}
    <geom name="floor" type="plane" size="1 1 0.1" material="floor" contype="1" conaffinity="0"
          friction="0.1 0.005 0.0001"/>
    <camera name="top" pos="0 0 1" projection="orthographic" fovy="{VIEW_SIZE}"/>
    <body name="object" pos="0 0 {spec.half_height:.6g}">
      <freejoint name="object"/>
      {obj_geoms}
    </body>
    <body name="pusher" pos="0 0 {PUSHER_HALF_HEIGHT + 0.001}">
      <joint name="pusher_x" type="slide" axis="1 0 0" range="-0.2 0.2" armature="0.1"/>
      <joint name="pusher_y" type="slide" axis="0 1 0" range="-0.2 0.2" armature="0.1"/>
      <geom name="pusher" type="cylinder" size="{PUSHER_RADIUS} {PUSHER_HALF_HEIGHT}" mass="1" material="pusher"
            contype="4" conaffinity="2" condim="3" priority="1"
            friction="{spec.pusher_friction:.6g} 0.005 0.0001"/>
    </body>
  </worldbody>
  <actuator>
    <intvelocity name="pusher_x" joint="pusher_x" kp="3000" kv="100" ctrlrange="-0.3 0.3" actrange="-0.2 0.2"
                 forcerange="-40 40"/>
    <intvelocity name="pusher_y" joint="pusher_y" kp="3000" kv="100" ctrlrange="-0.3 0.3" actrange="-0.2 0.2"
                 forcerange="-40 40"/>
  </actuator>
</mujoco>"""
