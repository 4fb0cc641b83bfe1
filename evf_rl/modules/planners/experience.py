"""EVF's support set during visual MPC: the videos given to the policy, then the episode's own pushes.

:class:`SupportSet` holds the rules :class:`~evf_rl.modules.planners.mpc.VisualMPCPolicy` applies to
the experience it encodes into c: frames area-downsampled to the model's size and stored as uint8,
the support actions kept only for a model that reads them, the executed pushes appended after the
given videos and, with ``max_support``, only the most recent videos kept. The policy keeps one list of
recorded pushes per episode (and per batch element); this class is stateless about episodes.
"""

from __future__ import annotations

import torch

from evf_rl.utils.pixels import downsample_pixels

__all__ = ["SupportSet", "resize_frames"]

Support = tuple[torch.Tensor, torch.Tensor | None]


def resize_frames(pixels: torch.Tensor, image_size: int) -> torch.Tensor:
    """``pixels [..., 3, S', S']`` (uint8, or float in [0, 1]) as uint8 at ``image_size`` (``S'`` a multiple)."""
    size = pixels.shape[-1]
    if size % image_size != 0:
        raise ValueError(f"frames of {size} px cannot be area-downsampled to the model's {image_size} px")
    if pixels.dtype != torch.uint8:
        pixels = (pixels.float().clamp(0, 1) * 255).round().to(torch.uint8)
    return downsample_pixels(pixels, size // image_size)


class SupportSet:
    """How a policy's support videos are checked, recorded and joined.

    Args:
        image_size: the model's frame size (videos are downsampled to it).
        reads_actions: the model reads support actions (``support_action``): a given set must bring them.
        max_support: keep at most this many videos, the most recent (``None``: all).
        length: frames per recorded push video.
    """

    def __init__(self, image_size: int, *, reads_actions: bool, max_support: int | None = None,
                 length: int = 10) -> None:
        if max_support is not None and max_support < 1:
            raise ValueError(f"max_support must be None or >= 1, got {max_support}")
        if length < 2:
            raise ValueError(f"support_length must be >= 2, got {length}")
        self.image_size, self.reads_actions = image_size, reads_actions
        self.max_support, self.length = max_support, length

    def prepare(self, support: torch.Tensor | Support | None) -> Support | None:
        """A given set, ``pixels [M, T_s, 3, S, S]`` or ``(pixels, actions [M, T_s, 4])``, checked and resized."""
        if support is None:
            return None
        pixels, action = support if isinstance(support, (tuple, list)) else (support, None)
        if pixels.ndim != 5 or pixels.shape[-3] != 3:
            raise ValueError(f"support pixels: expected [M, T_s, 3, S, S], got {list(pixels.shape)}")
        if self.reads_actions and action is None:
            raise ValueError("support: this model reads support actions; pass (pixels, actions [M, T_s, 4])")
        return resize_frames(pixels, self.image_size), None if action is None else action.float()

    def record(self, frames: torch.Tensor, actions: torch.Tensor) -> Support | None:
        """One executed push's last ``length`` frames and actions (on the CPU), or None if it is shorter."""
        if frames.shape[0] < self.length:
            return None
        return resize_frames(frames[-self.length:], self.image_size).cpu(), actions[-self.length:].float().cpu()

    def join(self, given: Support | None, recorded: list[Support]) -> Support | None:
        """The given videos, then the recorded ones, the most recent ``max_support`` of them."""
        if not recorded:
            return given
        pixels = torch.stack([p for p, _ in recorded])
        action: torch.Tensor | None = torch.stack([a for _, a in recorded])
        if given is not None:
            pixels = torch.cat([given[0], pixels])
            action = None if given[1] is None else torch.cat([given[1], action])
        elif not self.reads_actions:
            action = None
        if self.max_support is not None:
            pixels = pixels[-self.max_support:]
            action = None if action is None else action[-self.max_support:]
        return pixels, action
