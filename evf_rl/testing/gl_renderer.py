"""The GL reference renderer of the pushing scene (:class:`TiledRenderer`): MuJoCo's OpenGL renderer,
many arenas per GL frame. The library draws with :class:`~evf_rl.envs.rendering.RasterRenderer`;
this is what the tests check the rasteriser against.

``MUJOCO_GL`` is set to ``egl`` here, if the user has not set it, before MuJoCo is imported: MuJoCo
picks its GL backend when it is first imported.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from evf_rl.envs.objects import ObjectSpec  # noqa: E402
from evf_rl.envs.push_model import (  # noqa: E402
    FLOOR_MATERIAL_XML,
    LIGHT_XML,
    PUSHER_MATERIAL_XML,
    VISUAL_XML,
    object_mjcf,
)
from evf_rl.envs.scene import PUSHER_HALF_HEIGHT, PUSHER_RADIUS, VIEW_SIZE  # noqa: E402

__all__ = ["TiledRenderer"]

_HIDDEN_Z = -1.0  # below the floor: invisible from the top
_OFF_FLAGS = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
              mujoco.mjtRndFlag.mjRND_SKYBOX, mujoco.mjtRndFlag.mjRND_FOG, mujoco.mjtRndFlag.mjRND_HAZE)


class TiledRenderer:
    """Renders many pushing arenas with one GL call and crops one top-down view per arena.

    A render-only MuJoCo model holds ``grid x grid`` arenas (one object and one pusher each, as mocap
    bodies with visual-only geoms); one orthographic camera over all arenas renders a single frame
    per call, cropped into one ``image_size`` view per arena. Arenas are ``image_size + pad`` pixels
    apart, the gap being floor no crop uses, so a crop depends only on its own arena. The look is the
    physics model's, so crops match ``physics.render(camera_id="top")`` of the task.

    Args:
        image_size: S, pixels of one view (square, ``VIEW_SIZE`` metres).
        grid: arenas per side (``grid**2`` arenas); 1 renders a single view without padding.

    Examples:
        >>> from evf_rl.envs.objects import catalogue
        >>> renderer = TiledRenderer(image_size=32, grid=2)
        >>> renderer.set_objects([catalogue().objects[0], None, catalogue().objects[1]])
        >>> frames = renderer.render(np.zeros((3, 3)), np.full((3, 2), 0.1))
        >>> frames.shape, frames.dtype
        ((3, 3, 32, 32), dtype('uint8'))
        >>> renderer.close()
    """

    def __init__(self, *, image_size: int = 64, grid: int = 4) -> None:
        if image_size < 8 or grid < 1:
            raise ValueError(f"TiledRenderer: need image_size >= 8 and grid >= 1, got {image_size}, {grid}")
        self.image_size = image_size
        self.grid = grid
        self.pad = 0 if grid == 1 else 2 * math.ceil(image_size / 16)
        self.tile = image_size + self.pad  # pixels between arena centres
        self.spacing = VIEW_SIZE * self.tile / image_size  # metres between arena centres
        self.size = grid * self.tile  # framebuffer side
        self._gl = mujoco.GLContext(self.size, self.size)
        self._gl.make_current()
        self._ctx: mujoco.MjrContext | None = None
        self._specs: list[ObjectSpec | None] = []
        self._buffer = np.empty((self.size, self.size, 3), dtype=np.uint8)

    @property
    def capacity(self) -> int:
        return self.grid * self.grid

    @property
    def specs(self) -> list[ObjectSpec | None]:
        return list(self._specs)

    def arena_centre(self, slot: int) -> tuple[float, float]:
        """World position of arena ``slot``'s view centre (row-major, row 0 at the top)."""
        r, c = divmod(slot, self.grid)
        mid = (self.grid - 1) / 2
        return ((c - mid) * self.spacing, (mid - r) * self.spacing)

    def set_objects(self, specs: Sequence[ObjectSpec | None]) -> None:
        """Builds the render model: ``specs[i]`` goes to arena ``i`` (None leaves it empty)."""
        if len(specs) > self.capacity:
            raise ValueError(f"TiledRenderer: at most {self.capacity} arenas (grid {self.grid}), got {len(specs)}")
        self._specs = list(specs)
        assets, bodies = [], []
        for i, spec in enumerate(self._specs):
            cx, cy = self.arena_centre(i)
            if spec is not None:
                a, g = object_mjcf(spec, prefix=f"a{i}_", physics=False)
                assets.append(a)
                bodies.append(f'<body name="a{i}_object" mocap="true" pos="{cx:.6g} {cy:.6g} {_HIDDEN_Z}">{g}</body>')
            bodies.append(
                f'<body name="a{i}_pusher" mocap="true" pos="{cx:.6g} {cy:.6g} {_HIDDEN_Z}">'
                f'<geom type="cylinder" size="{PUSHER_RADIUS} {PUSHER_HALF_HEIGHT}" material="pusher" '
                f'contype="0" conaffinity="0"/></body>')
        extent = self.grid * self.spacing
        xml = f"""<mujoco model="pushing-render">
  {VISUAL_XML.format(offsize=self.size)}
  <statistic extent="{extent:.6g}" center="0 0 0"/>
  <asset>{FLOOR_MATERIAL_XML}{PUSHER_MATERIAL_XML}{''.join(assets)}</asset>
  <worldbody>
    {LIGHT_XML}
    <geom name="floor" type="plane" size="{extent:.6g} {extent:.6g} 0.1" material="floor" contype="0" conaffinity="0"/>
    <camera name="grid_top" pos="0 0 1" projection="orthographic" fovy="{extent:.9g}"/>
    {''.join(bodies)}
  </worldbody>
</mujoco>"""
        self._model = mujoco.MjModel.from_xml_string(xml)
        self._data = mujoco.MjData(self._model)
        self._gl.make_current()
        if self._ctx is not None:
            self._ctx.free()
        self._ctx = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._scene = mujoco.MjvScene(self._model, maxgeom=max(100, 4 * self._model.ngeom))
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = self._model.camera("grid_top").id
        self._rect = mujoco.MjrRect(0, 0, self.size, self.size)
        self._object_mocap = {i: int(self._model.body_mocapid[self._model.body(f"a{i}_object").id])
                              for i, s in enumerate(self._specs) if s is not None}
        self._pusher_mocap = [int(self._model.body_mocapid[self._model.body(f"a{i}_pusher").id])
                              for i in range(len(self._specs))]

    def render(self, object_poses, pusher_xy=None) -> np.ndarray:
        """Renders every arena set by :meth:`set_objects`.

        Args:
            object_poses: ``[K, 3]`` ``(x, y, yaw)`` per arena, relative to its view centre
                (ignored for empty arenas).
            pusher_xy: ``[K, 2]`` pusher positions; None (or NaN rows) hides the pusher.

        Returns:
            uint8 ``[K, 3, S, S]`` (channels first, row 0 = +y).
        """
        if self._ctx is None:
            raise RuntimeError("TiledRenderer.render: call set_objects(specs) first")
        k = len(self._specs)
        poses = np.asarray(object_poses, dtype=float).reshape(k, 3)
        pusher = np.full((k, 2), np.nan) if pusher_xy is None else np.asarray(pusher_xy, dtype=float).reshape(k, 2)
        d = self._data
        for i in range(k):
            cx, cy = self.arena_centre(i)
            if i in self._object_mocap:
                x, y, yaw = poses[i]
                m = self._object_mocap[i]
                d.mocap_pos[m] = (cx + x, cy + y, self._specs[i].half_height)
                d.mocap_quat[m] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            hidden = not np.all(np.isfinite(pusher[i]))
            d.mocap_pos[self._pusher_mocap[i]] = (
                (cx, cy, _HIDDEN_Z) if hidden else (cx + pusher[i, 0], cy + pusher[i, 1], PUSHER_HALF_HEIGHT + 0.001))
        mujoco.mj_kinematics(self._model, d)
        mujoco.mj_camlight(self._model, d)  # camera and light frames (not part of mj_kinematics)
        mujoco.mjv_updateScene(self._model, d, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        for flag in _OFF_FLAGS:
            self._scene.flags[flag] = 0
        self._gl.make_current()
        mujoco.mjr_render(self._rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._buffer, None, self._rect, self._ctx)
        img = self._buffer[::-1]  # GL rows start at the bottom
        s, h = self.image_size, self.pad // 2
        tiles = img.reshape(self.grid, self.tile, self.grid, self.tile, 3)[:, h:h + s, :, h:h + s]
        tiles = tiles.transpose(0, 2, 4, 1, 3).reshape(self.capacity, 3, s, s)
        return np.ascontiguousarray(tiles[:k])

    def close(self) -> None:
        """Frees the GL resources (idempotent)."""
        if self._ctx is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown: GL may already be gone
            pass
