"""EVF's support set during visual MPC: the videos given to the policy, then each episode's own pushes.

:class:`SupportSet` holds the experience :class:`~evf_rl.modules.planners.mpc.VisualMPCPolicy` encodes
into c, for every env of a batch (index ``i`` of a ``SerialEnv`` / ``ParallelEnv``, 0 for a single env):
the videos given (to every env, or to one), frames area-downsampled to the model's size and stored as
uint8, the support actions kept only for a model that reads them, and, with ``online=True``, the
pushes each env executes, appended after the given videos and cleared at each of its episode starts;
with ``max_support`` only the most recent videos are kept. Each env's set carries a version number
that changes whenever its videos do, so that an encoding of it can be reused until then.

Dimension legend: ``M`` videos, ``T_s`` frames per video, ``S`` the model's frame size, ``S'`` a
multiple of it.
"""

from __future__ import annotations

import itertools

import torch

from evf_rl.utils.pixels import downsample_pixels

__all__ = ["Support", "SupportSet", "resize_frames"]

Support = tuple[torch.Tensor, torch.Tensor | None]
"""A support set: ``(pixels [M, T_s, 3, S, S] uint8, actions [M, T_s, A] or None)``."""

_VERSIONS = itertools.count(1)


def resize_frames(pixels: torch.Tensor, image_size: int) -> torch.Tensor:
    """``pixels [..., 3, S', S']`` (uint8, or float in [0, 1]) as uint8 at ``image_size`` (``S'`` a multiple)."""
    size = pixels.shape[-1]
    if size % image_size != 0:
        raise ValueError(f"frames of {size} px cannot be area-downsampled to the model's {image_size} px")
    if pixels.dtype != torch.uint8:
        pixels = (pixels.float().clamp(0, 1) * 255).round().to(torch.uint8)
    return downsample_pixels(pixels, size // image_size)


class SupportSet:
    """The support videos of every env a policy plans for (module docstring).

    Args:
        videos: the given set for every env: ``pixels [M, T_s, 3, S', S']`` (uint8 or float), or
            ``(pixels, actions [M, T_s, A])`` for a model that reads support actions; ``None``: none
            (c is the prior's mean until :meth:`set_given` or online experience gives one).
        online: grow each env's set with its executed pushes (the last ``length`` frames of each),
            restarting at each of its episode starts.
        max_support: keep at most this many videos, the most recent (``None``: all).
        length: frames per recorded push video.
        image_size: the model's frame size (``None``: set by :meth:`bind`, which the policy calls).
        reads_actions: the model reads support actions, so a given set must bring them.

    Examples:
        >>> videos = torch.zeros(2, 5, 3, 16, 16, dtype=torch.uint8)
        >>> support = SupportSet(videos, online=True, max_support=2, length=3).bind(image_size=8)
        >>> support.size(0), support.size(1)
        (2, 2)
        >>> support.start_episode(1)
        >>> support.observe(1, torch.zeros(12, 3, 16, 16), torch.zeros(12, 4))
        >>> support.size(1), support.get(1)[0].shape
        (2, torch.Size([2, 3, 3, 8, 8]))
    """

    def __init__(self, videos: torch.Tensor | Support | None = None, *, online: bool = False,
                 max_support: int | None = None, length: int = 10, image_size: int | None = None,
                 reads_actions: bool = False) -> None:
        if max_support is not None and max_support < 1:
            raise ValueError(f"max_support must be None or >= 1, got {max_support}")
        if length < 2:
            raise ValueError(f"support_length must be >= 2, got {length}")
        self.online, self.max_support, self.length = bool(online), max_support, int(length)
        self.image_size, self.reads_actions = image_size, bool(reads_actions)
        self._raw: dict[int | None, torch.Tensor | Support | None] = {None: videos}
        self._given: dict[int | None, Support | None] = {}
        self._recorded: dict[int, list[Support]] = {}
        self._version: dict[int, int] = {}
        if image_size is not None:
            self.bind(image_size=image_size, reads_actions=reads_actions)

    # ------------------------------------------------------------------ the rules
    def bind(self, *, image_size: int, reads_actions: bool | None = None) -> SupportSet:
        """Sets the model's frame size (and whether it reads actions) and checks the given videos; returns self.

        Raises:
            ValueError: a size other than the one given at construction, or a given set that does not fit.
        """
        if self.image_size is not None and self.image_size != image_size:
            raise ValueError(f"SupportSet: bound to {self.image_size} px, the model is {image_size} px")
        self.image_size = int(image_size)
        self.reads_actions = self.reads_actions if reads_actions is None else bool(reads_actions)
        self._given = {index: self.prepare(videos) for index, videos in self._raw.items()}
        self._touch()
        return self

    def prepare(self, support: torch.Tensor | Support | None) -> Support | None:
        """A given set, ``pixels [M, T_s, 3, S', S']`` or ``(pixels, actions [M, T_s, A])``, checked and resized."""
        if support is None:
            return None
        if self.image_size is None:
            raise RuntimeError("SupportSet: call bind(image_size=...) first (the policy does)")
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

    @property
    def has_videos(self) -> bool:
        """Whether videos were given (to every env or to one)."""
        return any(videos is not None for videos in self._raw.values())

    # ------------------------------------------------------------------ per-env state
    def set_given(self, videos: torch.Tensor | Support | None, index: int | None = None) -> None:
        """Replaces the given videos of every env (``index=None``: also forgetting any env's own), or of env ``index``."""
        prepared = self.prepare(videos) if self.image_size is not None else None
        if index is None:
            self._raw, self._given = {None: videos}, {None: prepared}
        else:
            self._raw[index], self._given[index] = videos, prepared
        self._touch(index)

    def start_episode(self, index: int) -> None:
        """Env ``index`` starts an episode: its recorded pushes are forgotten."""
        self._recorded[index] = []
        self._touch(index)

    def observe(self, index: int, frames: torch.Tensor, actions: torch.Tensor) -> None:
        """Env ``index`` executed a push (its frames ``[T, 3, S', S']`` and actions ``[T, A]``): recorded when online."""
        if not self.online:
            return
        video = self.record(frames, actions)
        if video is not None:
            self._recorded.setdefault(index, []).append(video)
            self._touch(index)

    def get(self, index: int = 0) -> Support | None:
        """Env ``index``'s support set now: its given videos (or every env's), then its recorded pushes."""
        given = self._given[index] if index in self._given else self._given.get(None)
        return self.join(given, self._recorded.get(index, []))

    def size(self, index: int = 0) -> int:
        """Videos in env ``index``'s support set now."""
        support = self.get(index)
        return 0 if support is None else int(support[0].shape[0])

    def version(self, index: int = 0) -> int:
        """A number that changes whenever env ``index``'s videos change (for caching their encoding)."""
        return self._version.get(index, self._version.get(-1, 0))

    def clear(self) -> None:
        """Forgets every env's recorded pushes (the given videos stay)."""
        self._recorded.clear()
        self._touch()

    def _touch(self, index: int | None = None) -> None:
        if index is None:
            self._version = {-1: next(_VERSIONS)}  # every env: a fresh version
        else:
            self._version[index] = next(_VERSIONS)
