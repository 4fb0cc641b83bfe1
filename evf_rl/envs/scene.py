"""The pushing scene's constants: timing, push geometry, the view and the look. Pure numbers, no
MuJoCo: the data layers and the pixel helpers read them without loading the simulator."""

from __future__ import annotations

__all__ = [
    "FRAMES_PER_PUSH",
    "PHYSICS_DT",
    "FRAME_SUBSTEPS",
    "FRAME_DT",
    "PUSH_DURATION",
    "PUSH_DISTANCE",
    "CONTACT_GAP",
    "PUSH_SPEED",
    "VIEW_SIZE",
    "PUSHER_RADIUS",
    "PUSHER_HALF_HEIGHT",
    "ACTION_DIM",
    "MAX_PUSH_OFFSET",
    "FLOOR_RGBA",
    "PUSHER_RGBA",
    "LIGHT_AMBIENT",
    "LIGHT_DIFFUSE",
    "EMISSION",
]

FRAMES_PER_PUSH = 12
PHYSICS_DT = 0.005
FRAME_SUBSTEPS = 18
FRAME_DT = PHYSICS_DT * FRAME_SUBSTEPS  # 0.09 s between frames
PUSH_DURATION = FRAME_DT * (FRAMES_PER_PUSH - 1)  # 0.99 s
PUSH_DISTANCE = 0.05
CONTACT_GAP = 0.005
PUSH_SPEED = (PUSH_DISTANCE + CONTACT_GAP) / PUSH_DURATION  # nominal pusher speed, m/s
VIEW_SIZE = 0.30
PUSHER_RADIUS = 0.01
PUSHER_HALF_HEIGHT = 0.02
ACTION_DIM = 4
MAX_PUSH_OFFSET = 0.03
"""Lateral push offset (metres) at push action ``a[1] = ±1``.

A *push action*, the one unit every push-level env and planner of the library takes, is 2-d in
``[-1, 1]``: ``[direction / pi, lateral_offset / MAX_PUSH_OFFSET]`` (direction in the world frame,
0 is +x, counter-clockwise; the offset is to the left of the push direction).
"""

FLOOR_RGBA = (0.55, 0.55, 0.58, 1.0)
PUSHER_RGBA = (0.12, 0.12, 0.14, 1.0)
# The look: one directional light straight down (no headlight, no specular); objects and the pusher
# glow a little. Every face seen by the top-down camera is therefore flat-coloured, rgb times
# ``LIGHT_AMBIENT + LIGHT_DIFFUSE + emission`` (rendering.py's rasteriser relies on this).
LIGHT_AMBIENT = 0.3
LIGHT_DIFFUSE = 0.5
EMISSION = 0.3  # objects and pusher; the floor has none
