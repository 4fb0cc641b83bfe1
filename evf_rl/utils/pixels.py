"""Pixel conventions shared by every layer: uint8 frames, float frames in [0, 1], integer downsampling,
and the deviation from the table colour that finds the object in a frame.

Frames are stored and passed around as uint8 ``[..., 3, S, S]``; models and metrics take float
frames in [0, 1]. Smaller views of a frame are area averages (masks: max-pools), the same
operation wherever a frame is made smaller (the dataset serving 32 px from 64 px shards, the envs,
evaluation and the planner), so every model sees frames made the same way.
"""

from __future__ import annotations

import torch

__all__ = ["downsample_mask", "downsample_pixels", "grow_mask", "table_deviation", "to_float_pixels"]


def to_float_pixels(x: torch.Tensor) -> torch.Tensor:
    """uint8 ``[0, 255]`` -> float32 ``[0, 1]``; a floating-point tensor is returned unchanged.

    Examples:
        >>> to_float_pixels(torch.tensor([0, 255], dtype=torch.uint8)).tolist()
        [0.0, 1.0]
    """
    return x.float().div(255.0) if x.dtype == torch.uint8 else x


def downsample_pixels(pixels: torch.Tensor, factor: int) -> torch.Tensor:
    """Area-average frames ``[..., 3, S, S]`` by an integer ``factor`` (1: unchanged): uint8 frames are
    rounded back to uint8, floating-point ones (e.g. predictions in [0, 1]) keep their values.

    Examples:
        >>> x = torch.tensor([[0, 255], [255, 255]], dtype=torch.uint8).expand(3, 2, 2)
        >>> downsample_pixels(x, 2)[:, 0, 0].tolist()
        [191, 191, 191]
    """
    if factor == 1 or pixels.numel() == 0:
        return pixels
    lead = pixels.shape[:-3]
    x = torch.nn.functional.avg_pool2d(pixels.reshape(-1, *pixels.shape[-3:]).float(), factor)
    if pixels.is_floating_point():
        return x.to(pixels.dtype).reshape(*lead, *x.shape[-3:])
    return x.round_().clamp_(0, 255).to(torch.uint8).reshape(*lead, *x.shape[-3:])


def downsample_mask(mask: torch.Tensor, factor: int) -> torch.Tensor:
    """Max-pool bool masks ``[..., 1, S, S]``: a coarse pixel is covered when any source pixel is."""
    if factor == 1 or mask.numel() == 0:
        return mask
    lead = mask.shape[:-3]
    x = torch.nn.functional.max_pool2d(mask.reshape(-1, *mask.shape[-3:]).float(), factor)
    return x.bool().reshape(*lead, *x.shape[-3:])


def grow_mask(mask: torch.Tensor, pixels: int) -> torch.Tensor:
    """Bool masks ``[..., 1, H, W]`` grown by ``pixels`` in every direction (a square dilation).

    Examples:
        >>> m = torch.zeros(1, 5, 5, dtype=torch.bool)
        >>> m[0, 2, 2] = True
        >>> int(grow_mask(m, 1).sum())
        9
    """
    if pixels <= 0:
        return mask.bool()
    lead, k = mask.shape[:-3], 2 * pixels + 1
    x = torch.nn.functional.max_pool2d(mask.bool().float().reshape(-1, 1, *mask.shape[-2:]), k, 1, pixels)
    return x.bool().reshape(*lead, 1, *mask.shape[-2:])


def table_deviation(pixels: torch.Tensor) -> torch.Tensor:
    """Per pixel, the largest per-channel difference to the table colour, ``[..., 1, H, W]`` float.

    The table colour is the per-channel median of the frame's border (the object is kept inside
    the view), so no scene constant is needed.

    Args:
        pixels: ``[..., 3, H, W]`` uint8, or float in [0, 1].

    Examples:
        >>> frame = torch.full((3, 4, 4), 0.5)
        >>> frame[:, 1, 1] = 0.9
        >>> round(float(table_deviation(frame).sum()), 3)
        0.4
    """
    x = to_float_pixels(pixels).float()
    if x.ndim < 3 or x.shape[-3] != 3:
        raise ValueError(f"pixels must be [..., 3, H, W], got {list(x.shape)}")
    border = torch.cat([x[..., 0, :], x[..., -1, :], x[..., :, 0], x[..., :, -1]], dim=-1)  # [..., 3, 4W]
    table = border.median(dim=-1).values[..., None, None]  # [..., 3, 1, 1]
    return (x - table).abs().amax(dim=-3, keepdim=True)
