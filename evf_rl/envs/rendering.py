"""The renderers of the pushing scene: the rasteriser everything uses, and its GL reference.

:class:`RasterRenderer` draws the frames of the dataset generator, :class:`~evf_rl.envs.pushing_env.PushingEnv`
and :class:`~evf_rl.envs.simulator_model_env.SimulatorModelEnv`. The camera looks straight down
through an orthographic projection and the only light is directional and vertical (no headlight,
no specular, :mod:`evf_rl.envs.pushing`), so every visible face is a flat-coloured top face: a frame
is the object's footprint polygons and the pusher disc filled over the floor colour, each colour
being ``rgb * (ambient + diffuse + emission)``. The rasteriser fills exactly those polygons (the
24-gon prisms of round parts, the pusher as MuJoCo's 28-slice cylinder) by the pixel-centre rule,
without anti-aliasing like the GL path (MSAA off), in NumPy, for many frames at once and without a
GL context.

:class:`evf_rl.testing.TiledRenderer` renders the same scene with MuJoCo's OpenGL renderer (many arenas per GL
frame, cropped; MSAA off, flat floor, no shadows / reflections / skybox, one GL context per
renderer). It is the reference the rasteriser is tested against: over the 84,000 frames of the
default dataset the two differ on 1.4e-5 of the pixels, all on polygon edges where GL's snapping of
vertices to 1/256 pixel decides a pixel centre lying on the edge (``tests/envs/test_pushing.py``).
Per frame, the rasteriser costs 0.03-0.07 ms, tiled GL ~0.23 ms and ``physics.render`` ~2.8 ms.

Both take poses ``(x, y, yaw)`` (the object flat on the table, as the GL renderer's mocap bodies
are: the slight tilt physics allows, <= 1.5 degrees, shifts a top face by well under a pixel) and
pusher positions, and return uint8
``[K, 3, S, S]`` frames, row 0 = +y, column 0 = -x.

Dimension legend: K arenas (frames), S image size.

"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from evf_rl.envs.objects import ObjectSpec
from evf_rl.envs.pushing import (
    EMISSION,
    FLOOR_RGBA,
    LIGHT_AMBIENT,
    LIGHT_DIFFUSE,
    PUSHER_RADIUS,
    PUSHER_RGBA,
    VIEW_SIZE,
)

__all__ = ["RasterRenderer", "shaded_rgb"]

_PUSHER_SLICES = 28  # MuJoCo's default visual/quality numslices: the GL pusher is this polygon
_WIDTHS = (4, 8, 24, _PUSHER_SLICES)  # vertex-count classes of the rasteriser's vectorised passes


def _padded(polygon: np.ndarray, width: int) -> np.ndarray:
    """``polygon`` [n, 2] with its last vertex repeated up to ``width`` (zero-length edges cross no row)."""
    return np.concatenate([polygon, np.repeat(polygon[-1:], width - len(polygon), 0)])


def shaded_rgb(rgba: Sequence[float], emission: float) -> np.ndarray:
    """The uint8 colour of a face lit from straight above (the GL renderer's fixed-function result).

    Examples:
        >>> shaded_rgb((0.85, 0.25, 0.2, 1.0), 0.3).tolist()
        [238, 70, 56]
    """
    gain = np.float32(LIGHT_AMBIENT + LIGHT_DIFFUSE + emission)
    return np.clip(np.round(np.asarray(rgba[:3], np.float32) * gain * 255), 0, 255).astype(np.uint8)


class RasterRenderer:
    """Top-down frames of pushing scenes, filled as 2-D polygons (no GL context).

    A pixel takes a polygon's colour when its centre lies inside the polygon (the rule GL applies
    without MSAA); the pusher is drawn over the object. All frames of a call are filled at once:
    for every polygon and pixel row NumPy finds the span between the polygon's two edge crossings,
    in chunks of ``chunk`` frames to bound memory.

    Args:
        image_size: S, pixels of one view (square, ``VIEW_SIZE`` metres).
        chunk: frames filled per vectorised pass.

    Examples:
        >>> from evf_rl.envs.objects import catalogue
        >>> renderer = RasterRenderer(image_size=32)
        >>> renderer.set_objects([catalogue().objects[0], None, catalogue().objects[1]])
        >>> frames = renderer.render(np.zeros((3, 3)), np.full((3, 2), 0.1))
        >>> frames.shape, frames.dtype
        ((3, 3, 32, 32), dtype('uint8'))
    """

    def __init__(self, *, image_size: int = 64, chunk: int = 64) -> None:
        if image_size < 8 or not 1 <= chunk <= 4096:
            raise ValueError(f"RasterRenderer: need image_size >= 8 and 1 <= chunk <= 4096, got {image_size}, {chunk}")
        self.image_size = image_size
        self.chunk = chunk
        self._floor = shaded_rgb(FLOOR_RGBA, 0.0)
        self._pusher_colour = shaded_rgb(PUSHER_RGBA, EMISSION)
        angles = 2 * np.pi * np.arange(_PUSHER_SLICES) / _PUSHER_SLICES
        self._disc = PUSHER_RADIUS * np.c_[np.cos(angles), np.sin(angles)]  # [E, 2]
        self._specs: list[ObjectSpec | None] = []
        self._parts: dict[int, list[np.ndarray]] = {}

    @property
    def specs(self) -> list[ObjectSpec | None]:
        return list(self._specs)

    def set_objects(self, specs: Sequence[ObjectSpec | None]) -> None:
        """Sets the object of each arena (None leaves an arena empty: floor and pusher only)."""
        if len(specs) < 1:
            raise ValueError("RasterRenderer.set_objects: need at least one arena (None for an empty one)")
        self._specs = list(specs)
        # per vertex-count class, per arena: that arena's parts padded to the class width [n, E, 2]
        # (object frame); classes keep the work of a box from being padded to a 24-gon's
        classes: dict[int, list[list[np.ndarray]]] = {}
        for i, spec in enumerate(self._specs):
            for part in spec.parts if spec is not None else []:
                width = next(w for w in (*_WIDTHS, len(part)) if w >= len(part))
                classes.setdefault(width, [[] for _ in self._specs])[i].append(_padded(part, width))
        self._parts = {w: [np.stack(p) if p else np.empty((0, w, 2)) for p in per_arena]
                       for w, per_arena in sorted(classes.items())}
        self._colours = np.stack([shaded_rgb(spec.rgba, EMISSION) if spec is not None else self._floor
                                  for spec in self._specs])

    def render(self, object_poses, pusher_xy=None) -> np.ndarray:
        """Draws every arena set by :meth:`set_objects`.

        Args:
            object_poses: ``[K, 3]`` ``(x, y, yaw)`` per arena (ignored for empty arenas). With a
                single arena set, any K draws that object K times.
            pusher_xy: ``[K, 2]`` pusher positions; None (or NaN rows) hides the pusher.

        Returns:
            uint8 ``[K, 3, S, S]`` (channels first, row 0 = +y).
        """
        if not self._specs:
            raise RuntimeError("RasterRenderer.render: call set_objects(specs) first")
        poses = np.asarray(object_poses, dtype=float).reshape(-1, 3)
        k = len(poses)
        if len(self._specs) not in (1, k):
            raise ValueError(f"RasterRenderer.render: {k} poses for {len(self._specs)} arenas")
        pusher = np.full((k, 2), np.nan) if pusher_xy is None else np.asarray(pusher_xy, dtype=float).reshape(k, 2)
        frames = np.empty((k, 3, self.image_size, self.image_size), np.uint8)
        for i in range(0, k, self.chunk):
            self._render(poses[i:i + self.chunk], pusher[i:i + self.chunk], i, frames[i:i + self.chunk])
        return frames

    def _render(self, poses: np.ndarray, pusher: np.ndarray, first: int, frames: np.ndarray) -> None:
        """Fills ``frames`` [k, 3, S, S] with the frames of arenas ``first..first + k`` (or of the one arena)."""
        k, s = len(poses), self.image_size
        arena = np.zeros(k, int) if len(self._specs) == 1 else np.arange(first, first + k)
        label = np.zeros((k, s, s), np.uint8)  # 0 floor, 1 object, 2 pusher
        for per_arena in self._parts.values():
            parts = np.concatenate([per_arena[a] for a in arena])  # [P, E, 2], object frame
            if not len(parts):
                continue
            owner = np.repeat(np.arange(k), [len(per_arena[a]) for a in arena])
            c, sn = np.cos(poses[owner, 2])[:, None], np.sin(poses[owner, 2])[:, None]
            x = c * parts[..., 0] - sn * parts[..., 1] + poses[owner, 0, None]
            y = sn * parts[..., 0] + c * parts[..., 1] + poses[owner, 1, None]
            self._paint(label, x, y, owner, 1)
        shown = np.flatnonzero(np.isfinite(pusher).all(1))
        if len(shown):
            self._paint(label, self._disc[None, :, 0] + pusher[shown, 0, None],
                        self._disc[None, :, 1] + pusher[shown, 1, None], shown, 2)
        # colours: floor + (label == 1) * (object - floor) + (label == 2) * (pusher - floor), in
        # uint8 arithmetic (wrapping differences are exact: exactly one term is non-zero; whole-frame
        # arithmetic is several times faster than a palette lookup by fancy indexing)
        is_object, is_pusher = (label == 1).view(np.uint8), (label == 2).view(np.uint8)
        floor = self._floor.astype(np.int16)
        to_object = (self._colours[arena].astype(np.int16) - floor).astype(np.uint8)  # [k, 3], mod 256
        to_pusher = (self._pusher_colour.astype(np.int16) - floor).astype(np.uint8)
        for ch in range(3):
            np.multiply(is_object, to_object[:, ch, None, None], out=frames[:, ch])
            frames[:, ch] += is_pusher * to_pusher[ch] + self._floor[ch]

    def _paint(self, label: np.ndarray, x: np.ndarray, y: np.ndarray, owner: np.ndarray, value: int) -> None:
        """Writes ``value`` where pixel centres lie inside convex polygons (world ``x``, ``y`` [P, E]).

        Each polygon of frame ``owner[p]`` fills, row by row, the span between its two edge
        crossings; polygons are written one rank per frame at a time, so that no frame appears twice
        in one fancy-indexed assignment.
        """
        s = self.image_size
        scale = s / VIEW_SIZE
        u, v = (x + VIEW_SIZE / 2) * scale, (VIEW_SIZE / 2 - y) * scale  # pixels, right / down
        following = (np.arange(u.shape[1]) + 1) % u.shape[1]
        u1, v1 = u[:, following], v[:, following]  # each edge's end vertex
        # the rows a polygon can touch: a window from its top row, as tall as the tallest polygon
        top = np.clip(np.floor(v.min(1)), 0, s - 1).astype(np.int64)  # [P]
        height = int(np.clip((np.ceil(v.max(1)) - top).max(), 1, s))
        rows = np.minimum(top[:, None] + np.arange(height), s - 1)  # [P, H] (clipped rows repeat)
        centre = (rows + 0.5)[..., None]  # [P, H, 1]
        crosses = (np.minimum(v, v1)[:, None] <= centre) & (centre < np.maximum(v, v1)[:, None])  # half-open
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = (u1 - u) / (v1 - v)
        cross_u = u[:, None] + (centre - v[:, None]) * slope[:, None]  # [P, H, E]
        left = np.where(crosses, cross_u, np.inf).min(-1)  # [P, H]: the span between the two crossings
        right = np.where(crosses, cross_u, -np.inf).max(-1)
        # pixel c is inside when c + 0.5 lies in the span: ceil(left - 0.5) <= c < ceil(right - 0.5); the
        # bounds clipped to [0, S] (no crossing: +-inf) give the same answer for every c in [0, S) in int16
        first = np.clip(np.ceil(left - 0.5), 0, s).astype(np.int16)[..., None]
        stop = np.clip(np.ceil(right - 0.5), 0, s).astype(np.int16)[..., None]
        cols = np.arange(s, dtype=np.int16)
        inside = ((cols >= first) & (cols < stop)).view(np.uint8)  # [P, H, S]
        if value != 1:
            inside *= np.uint8(value)
        label_rows = label.reshape(-1, s)  # row r of frame f is row f * S + r
        index = owner[:, None] * s + rows  # [P, H]
        rank = np.arange(len(owner)) - np.searchsorted(owner, owner)  # owner is non-decreasing
        if not rank.any():  # one polygon per frame: one assignment
            label_rows[index] = np.maximum(label_rows[index], inside)
            return
        for j in range(int(rank.max()) + 1):
            sel = np.flatnonzero(rank == j)
            label_rows[index[sel]] = np.maximum(label_rows[index[sel]], inside[sel])

    def close(self) -> None:
        """Nothing to free (kept so both renderers can be used alike)."""
