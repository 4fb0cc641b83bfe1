"""The pusher's footprint in a top-down frame: :func:`pusher_mask_from_xy` (torch) and its NumPy twin
:func:`pusher_mask_np` (the generator's workers, which never import torch); both give the same bits."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from evf_rl.envs.scene import PUSHER_RADIUS, VIEW_SIZE

if TYPE_CHECKING:
    import torch

__all__ = ["pusher_mask_from_xy", "pusher_mask_np"]


def pusher_mask_from_xy(xy: torch.Tensor, image_size: int) -> torch.Tensor:
    """Boolean image of the pusher disc (dilated by half a pixel diagonal) at positions ``xy``.

    Args:
        xy: ``[..., 2]`` pusher positions (metres, world frame).
        image_size: S.

    Returns:
        bool tensor ``[..., 1, S, S]`` (on ``xy``'s device).

    Examples:
        >>> import torch
        >>> m = pusher_mask_from_xy(torch.zeros(2, 2), 64)
        >>> m.shape, bool(m[0, 0, 32, 32]), bool(m[0, 0, 0, 0])
        (torch.Size([2, 1, 64, 64]), True, False)
    """
    import torch  # lazily: the generator's workers use the numpy twin and never import torch

    xy = torch.as_tensor(xy)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"pusher_mask_from_xy: xy must have shape [..., 2], got {list(xy.shape)}")
    px = VIEW_SIZE / image_size
    centres = (torch.arange(image_size, device=xy.device, dtype=torch.float32) + 0.5) * px - VIEW_SIZE / 2
    x = xy[..., 0, None, None].float()
    y = xy[..., 1, None, None].float()
    r2 = (centres[None, :] - x) ** 2 + (-centres[:, None] - y) ** 2  # row r is at y = -centres[r]
    radius = PUSHER_RADIUS + px * math.sqrt(0.5)
    return (r2 <= radius**2).unsqueeze(-3)


def pusher_mask_np(xy: np.ndarray, image_size: int) -> np.ndarray:
    """NumPy twin of :func:`pusher_mask_from_xy` (same float32 arithmetic, same result)."""
    xy = np.asarray(xy)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"pusher_mask_np: xy must have shape [..., 2], got {list(xy.shape)}")
    px = VIEW_SIZE / image_size
    centres = (np.arange(image_size, dtype=np.float32) + np.float32(0.5)) * np.float32(px) - np.float32(VIEW_SIZE / 2)
    x = xy[..., 0, None, None].astype(np.float32)
    y = xy[..., 1, None, None].astype(np.float32)
    r2 = (centres[None, :] - x) ** 2 + (-centres[:, None] - y) ** 2
    radius = np.float32(PUSHER_RADIUS + px * math.sqrt(0.5))
    return (r2 <= radius**2)[..., None, :, :]
