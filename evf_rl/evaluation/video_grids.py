"""Pictures of videos, without matplotlib: labelled grids of frames as animated GIFs
(:func:`video_grid_gif`, :func:`preview_gif`) and contact sheets (:func:`contact_sheet_png`).
Small frames are upscaled by nearest neighbour to at least 128 px, so that 32 px predictions are
readable beside their legible labels."""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from evf_rl.utils.io import atomic_write

__all__ = ["contact_sheet_png", "preview_gif", "to_numpy", "video_grid_gif"]


def to_numpy(x: Any) -> np.ndarray:
    """``x`` as a numpy array: a tensor is detached and moved to the CPU, anything else goes through
    ``np.asarray``. Duck-typed, so that this module does not import torch (plots stay cheap to import).

    Examples:
        >>> to_numpy([[1, 2], [3, 4]]).shape
        (2, 2)
    """
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _frames_uint8(x: Any, *, name: str) -> np.ndarray:
    # Any [..., 3, H, W] (uint8, or float in [0, 1]) -> uint8 [..., H, W, 3].
    a = to_numpy(x)
    if a.ndim < 3 or a.shape[-3] != 3:
        raise ValueError(f"{name}: expected frames [..., 3, H, W], got shape {a.shape}")
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.floating):
            raise TypeError(f"{name}: expected uint8 or float frames, got dtype {a.dtype}")
        a = np.round(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.moveaxis(a, -3, -1)


_LABEL_FONT_PX = 15  # label / header text height, legible next to >= 128 px cells


@functools.lru_cache(maxsize=None)
def _font(size: int = _LABEL_FONT_PX) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    """A ``size``-pixel font: Pillow's scalable default font (Pillow >= 10.1 with FreeType), else
    matplotlib's bundled DejaVu Sans, else Pillow's fixed bitmap font (~11 px) as a last resort."""
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, ImportError, OSError, AttributeError):  # Pillow < 10.1 or no FreeType
        pass
    try:
        from matplotlib import font_manager

        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
    except (ImportError, OSError, ValueError):
        return ImageFont.load_default()


def _text_box(text: str) -> tuple[int, int, int, int]:
    # (left, top, right, bottom) of ``text`` drawn at (0, 0) in the label font.
    return ImageDraw.Draw(Image.new("RGB", (1, 1))).textbbox((0, 0), text, font=_font())


def _text_width(text: str) -> int:
    box = _text_box(text)
    return box[2] - box[0]


def _upscale_factor(h: int, w: int, min_frame_px: int) -> int:
    """Integer nearest-neighbour factor so that both frame sides reach ``min_frame_px``:
    ``ceil(min_frame_px / min(h, w))``, at least 1 (frames are never shrunk)."""
    if min_frame_px < 0:
        raise ValueError(f"min_frame_px must be >= 0, got {min_frame_px}")
    return max(1, -(-int(min_frame_px) // max(1, min(h, w))))


def _upscale(cells: np.ndarray, factor: int) -> np.ndarray:
    # uint8 [..., H, W, 3] -> [..., factor * H, factor * W, 3], nearest neighbour (pixel blocks).
    if factor == 1:
        return cells
    return np.repeat(np.repeat(cells, factor, axis=-3), factor, axis=-2)


def _compose_rows(
    rows: Sequence[tuple[str | None, np.ndarray]],
    *,
    pad: int,
    header: str | None,
    min_frame_px: int = 128,
) -> np.ndarray:
    # rows: (label, uint8 [C, H, W, 3] cells) -> one uint8 [H_total, W_total, 3] image. Cells are
    # upscaled by _upscale_factor; labels sit in their own column left of the cells (vertically
    # centred on the row), the header in its own band above them, so text never covers a frame.
    h0, w0 = rows[0][1].shape[1:3]
    factor = _upscale_factor(h0, w0, min_frame_px)
    h, w = h0 * factor, w0 * factor
    font = _font()
    boxes = {lbl: _text_box(lbl) for lbl, _ in rows if lbl}
    label_w = max((b[2] - b[0] for b in boxes.values()), default=0)
    label_w = label_w + 2 * pad if label_w else 0
    text_pad = max(pad, 2)
    if header:
        hb = _text_box(header)
        header_h = (hb[3] - hb[1]) + 2 * text_pad
    else:
        header_h = 0
    ncols = max(r.shape[0] for _, r in rows)
    width = label_w + pad + ncols * (w + pad)
    height = header_h + pad + len(rows) * (h + pad)
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    if header:
        draw.text((pad - hb[0], text_pad - hb[1]), header, fill=(0, 0, 0), font=font)
    for i, (label, cells) in enumerate(rows):
        y = header_h + pad + i * (h + pad)
        if label:
            b = boxes[label]
            ty = y + max(0, (h - (b[3] - b[1])) // 2) - b[1]
            draw.text((pad - b[0], ty), label, fill=(0, 0, 0), font=font)
        for j, cell in enumerate(_upscale(cells, factor)):
            canvas.paste(Image.fromarray(cell), (label_w + pad + j * (w + pad), y))
    return np.asarray(canvas)


def preview_gif(videos: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """The training preview: :func:`video_grid_gif` at 4 frames per second (``train(preview_writer=...)``)."""
    return video_grid_gif(videos, path, fps=4)


def video_grid_gif(
    videos: Mapping[str, Any],
    path: str | os.PathLike,
    *,
    fps: float = 8.0,
    pad: int = 2,
    show_time: bool = True,
    min_frame_px: int = 128,
) -> Path:
    """Writes a looping GIF: one labelled row per video source, one column per clip.

    Args:
        videos: name -> frames ``[T, 3, H, W]`` or ``[K, T, 3, H, W]`` (``K`` clips side by side),
            uint8 or float in [0, 1]; put the ground truth first. All entries must share ``T``,
            ``H``, ``W`` (align predictions with the ground truth before calling, e.g. drop the
            context frames of the ground truth or prepend them to the predictions).
        path: output ``.gif``.
        fps: frames per second.
        pad: white padding between cells (pixels).
        show_time: write ``t = i`` above each frame (also keeps consecutive GIF frames distinct,
            which the GIF encoder would otherwise merge).
        min_frame_px: frames smaller than this are upscaled (nearest neighbour, integer factor
            ``ceil(min_frame_px / min(H, W))``) so that each cell is at least this many pixels
            wide and high, e.g. 32 px frames are drawn 4x as 128 px cells; larger frames are
            drawn 1:1. ``0`` or ``1`` disables upscaling.

    Returns:
        The written path. The GIF has ``T`` frames.
    """
    if not videos:
        raise ValueError("videos is empty: expected name -> frames [T, 3, H, W] or [K, T, 3, H, W]")
    arrays: dict[str, np.ndarray] = {}
    for name, v in videos.items():
        a = _frames_uint8(v, name=f"videos[{name!r}]")
        if a.ndim == 4:
            a = a[None]
        if a.ndim != 5:
            raise ValueError(
                f"videos[{name!r}]: expected [T, 3, H, W] or [K, T, 3, H, W], got {a.ndim}-d"
            )
        arrays[name] = a
    shapes = {name: a.shape[1:] for name, a in arrays.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"all videos must share [T, H, W, 3] (after conversion), got {shapes}")
    num_frames = next(iter(arrays.values())).shape[1]
    frames = [
        _compose_rows(
            [(name, a[:, t]) for name, a in arrays.items()],
            pad=pad,
            header=f"t = {t}" if show_time else None,
            min_frame_px=min_frame_px,
        )
        for t in range(num_frames)
    ]
    import imageio.v3 as iio

    return atomic_write(
        path, lambda f: f.write(iio.imwrite("<bytes>", np.stack(frames), extension=".gif",
                                            duration=1000.0 / fps, loop=0)), binary=True)


def contact_sheet_png(
    clips: Mapping[str, Any] | Any,
    path: str | os.PathLike,
    *,
    pad: int = 2,
    min_frame_px: int = 128,
) -> Path:
    """Writes a PNG with one row of frames per clip (frames left to right in time).

    Args:
        clips: name -> frames ``[T, 3, H, W]`` (rows labelled with the names), or an array /
            tensor / sequence of clips ``[R, T, 3, H, W]`` (unlabelled rows); uint8 or float in
            [0, 1]. Rows may have different ``T`` but must share ``H, W``.
        path: output ``.png``.
        pad: white padding between frames (pixels).
        min_frame_px: frames smaller than this are upscaled (nearest neighbour, integer factor
            ``ceil(min_frame_px / min(H, W))``); larger frames are drawn 1:1. ``0`` or ``1``
            disables upscaling.

    Returns:
        The written path.
    """
    if isinstance(clips, Mapping):
        items = [(str(k), _frames_uint8(v, name=f"clips[{k!r}]")) for k, v in clips.items()]
    else:
        items = [(None, _frames_uint8(v, name=f"clips[{i}]")) for i, v in enumerate(clips)]
    if not items:
        raise ValueError("clips is empty: expected rows of frames [T, 3, H, W]")
    for label, a in items:
        if a.ndim != 4:
            raise ValueError(f"clip {label!r}: expected frames [T, 3, H, W], got {a.ndim}-d")
    sizes = {a.shape[1:3] for _, a in items}
    if len(sizes) != 1:
        raise ValueError(f"all clips must share the frame size (H, W), got {sorted(sizes)}")
    image = _compose_rows(items, pad=pad, header=None, min_frame_px=min_frame_px)
    return atomic_write(path, lambda f: Image.fromarray(image).save(f, format="PNG"), binary=True)
