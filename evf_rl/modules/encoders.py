"""The two inference networks of EVF: the frame encoder q_ψ(z_t | ·) and the experience encoder E_φ(c | S).

Dimension legend: ``B`` batch, ``M`` support videos, ``T`` time, ``C`` channels, ``H, W`` image size
``S``, ``A`` action dim, ``Dz`` latent dim, ``Dc`` context dim.

Both heads return ``(loc, scale)`` of a diagonal Normal with ``scale = exp(0.5 · clip(log σ², -10, 10))``
(the SAVP parameterisation, used for both for consistency). The priors are fixed N(0, I).

Reference: EVF paper §Method (Overview, Variational Auto-encoders Over Sets) and §Model Architectures.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["FrameEncoder", "ExperienceEncoder", "LOGVAR_CLIP", "normal_params"]

LOGVAR_CLIP = 10.0


def _tile(x: torch.Tensor, v: torch.Tensor | None) -> torch.Tensor:
    """Concatenate ``v`` ``[N, D]`` tiled over the spatial dims of ``x`` ``[N, C, H, W]``."""
    if v is None:
        return x
    N, _, H, W = x.shape
    return torch.cat([x, v[:, :, None, None].expand(N, v.shape[1], H, W)], dim=1)


def normal_params(loc: torch.Tensor, logvar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loc, scale)`` of a head's ``(loc, log σ²)``: ``scale = exp(0.5 · clip(log σ², -10, 10))`` (SAVP).

    Examples:
        >>> normal_params(torch.zeros(1), torch.zeros(1))[1].tolist()
        [1.0]
    """
    return loc, torch.exp(0.5 * logvar.clamp(-LOGVAR_CLIP, LOGVAR_CLIP))


class FrameEncoder(nn.Module):
    """Posterior q_ψ(z_t | I_{t-1}, I_t, a_{t-1}?, c) over the per-step latent, used in training only.

    The input is ``[I_{t-1}, I_t]`` with the optional action and the context tiled over space;
    three stride-2 4×4 convs (nef, 2nef, 4nef; LeakyReLU 0.2, instance norm on layers 2-3), a global
    average pool and two linear heads (``loc`` and ``log σ²`` clipped to [-10, 10]), as in SAVP.
    Transitions are independent: any leading dims are batch.

    Args:
        z_dim: ``Dz``.
        context_dim: ``Dc`` (0: no context input, SAVP). The paper's q_ψ sees c.
        action_dim: ``A`` if the posterior should see the action (SAVP does), 0 (default, the paper's
            q_ψ(z_t | I_{1:t}, c)) otherwise.
        channels: image channels.
        nef: base width (SAVP: 64).

    Examples:
        >>> q = FrameEncoder(z_dim=2, context_dim=3, nef=4)
        >>> loc, scale = q(torch.rand(2, 5, 3, 16, 16), torch.rand(2, 5, 3, 16, 16), context=torch.randn(2, 5, 3))
        >>> loc.shape, bool((scale > 0).all())
        (torch.Size([2, 5, 2]), True)

    Reference: EVF §Model Architectures ("encodes I_t and I_{t-1}"), §Overview (q_ψ(z_t | I_{1:t}, c)).
    """

    def __init__(
        self, *, z_dim: int = 8, context_dim: int = 0, action_dim: int = 0, channels: int = 3, nef: int = 64
    ) -> None:
        super().__init__()
        self.z_dim, self.context_dim, self.action_dim, self.channels = z_dim, context_dim, action_dim, channels
        c_in = 2 * channels + action_dim + context_dim
        self.conv0 = nn.Conv2d(c_in, nef, 4, stride=2, padding=1)
        self.conv1 = nn.Conv2d(nef, 2 * nef, 4, stride=2, padding=1)
        self.norm1 = nn.InstanceNorm2d(2 * nef, affine=True)
        self.conv2 = nn.Conv2d(2 * nef, 4 * nef, 4, stride=2, padding=1)
        self.norm2 = nn.InstanceNorm2d(4 * nef, affine=True)
        self.loc = nn.Linear(4 * nef, z_dim)
        self.logvar = nn.Linear(4 * nef, z_dim)
        for m in self.modules():  # SAVP init
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                nn.init.trunc_normal_(m.weight, std=0.02, a=-0.04, b=0.04)
                nn.init.zeros_(m.bias)

    def forward(
        self,
        prev_frame: torch.Tensor,
        frame: torch.Tensor,
        action: torch.Tensor | None = None,
        context: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior parameters for each transition.

        Args:
            prev_frame: ``I_{t-1}`` ``[..., C, H, W]`` float in [0, 1].
            frame: ``I_t`` ``[..., C, H, W]``.
            action: ``[..., A]`` (required iff ``action_dim > 0``).
            context: ``[..., Dc]`` (required iff ``context_dim > 0``).

        Returns:
            ``(loc, scale)``, each ``[..., Dz]``.
        """
        lead = frame.shape[:-3]
        N = math.prod(lead)
        C, H, W = frame.shape[-3:]
        for name, v, d in (("action", action, self.action_dim), ("context", context, self.context_dim)):
            if (v is None) != (d == 0) or (v is not None and v.shape[-1] != d):
                raise ValueError(
                    f"FrameEncoder {name}: expected {'None' if d == 0 else f'[..., {d}]'}, "
                    f"got {None if v is None else tuple(v.shape)}"
                )
        x = torch.cat([prev_frame.reshape(N, C, H, W), frame.reshape(N, C, H, W)], dim=1)
        x = _tile(x, None if action is None else action.reshape(N, -1))
        x = _tile(x, None if context is None else context.reshape(N, -1))
        x = F.leaky_relu(self.conv0(x), 0.2)  # [N, nef, H/2, W/2]
        x = F.leaky_relu(self.norm1(self.conv1(x)), 0.2)  # [N, 2nef, H/4, W/4]
        x = F.leaky_relu(self.norm2(self.conv2(x)), 0.2)  # [N, 4nef, H/8, W/8]
        x = x.mean(dim=(-2, -1))  # [N, 4nef]
        loc, scale = normal_params(self.loc(x), self.logvar(x))
        return loc.reshape(*lead, -1), scale.reshape(*lead, -1)


class ExperienceEncoder(nn.Module):
    """Experience encoder E_φ(c | S): per-frame conv net → LSTM over time → mean over the M videos.

    Per frame: convs 5×5/2 (32), 3×3/2 (64), 3×3/2 (64), 3×3/2 (64) with GroupNorm(1, ·) and ReLU (the
    released EVF stack), flattened (64·(S/16)²) → Linear → ``feature_dim``; the optional support action
    is appended here. An LSTM (``hidden_dim``) reads the frames in order; the final hidden states of the
    ``M`` support videos are averaged (the paper's sample-mean pooling) and two linear heads give
    ``loc`` and ``log σ²`` (clipped to [-10, 10]; ``scale = exp(0.5 log σ²)``). ``M`` and ``T_s`` may
    change between calls and need not match the query length.

    With ``query_frames > 0`` (an option beyond the paper) the encoder also reads the query's first
    ``query_frames`` context frames through the same per-frame net and feeds their features beside
    the pooled support state into the heads (through one hidden layer). A per-object c from the
    support videos alone cannot know how the query's object is turned; with the query's frames the
    encoder can express the hidden properties in the query's image frame (e.g. where the centre of
    mass lies in the picture), the form in which the generator uses them. The context frames are
    given at test time too, so nothing leaks.

    Args:
        context_dim: ``Dc`` (EVF code: 5).
        image_size: ``S``, a multiple of 16.
        channels: image channels.
        action_dim: 0 (default: learning from observations) or ``A`` to also read support actions.
        conv_channels: widths of the four per-frame convs.
        feature_dim: per-frame feature size fed to the LSTM.
        hidden_dim: LSTM size.
        query_frames: query context frames read beside the support set (0: the paper's encoder).
        motion_input: the per-frame net also reads the frame difference ``I_t − I_{t−1}`` (zero at a
            video's first frame) beside ``I_t`` (an option beyond the paper: the hidden properties
            show only in motion, which a single-frame net must otherwise recover through the LSTM).

    Examples:
        >>> enc = ExperienceEncoder(context_dim=3, image_size=16, conv_channels=(4, 4, 4, 4), feature_dim=8, hidden_dim=8)
        >>> loc, scale = enc(torch.rand(2, 3, 5, 3, 16, 16))
        >>> loc.shape, scale.shape
        (torch.Size([2, 3]), torch.Size([2, 3]))

    Reference: EVF §Model Architectures (experience encoder), §Variational Auto-encoders Over Sets.
    """

    def __init__(
        self,
        *,
        context_dim: int = 5,
        image_size: int = 64,
        channels: int = 3,
        action_dim: int = 0,
        conv_channels: tuple[int, int, int, int] = (32, 64, 64, 64),
        feature_dim: int = 128,
        hidden_dim: int = 128,
        query_frames: int = 0,
        motion_input: bool = False,
    ) -> None:
        super().__init__()
        if query_frames < 0:
            raise ValueError(f"query_frames must be >= 0, got {query_frames}")
        if image_size % 16 != 0:
            raise ValueError(f"image_size must be a multiple of 16, got {image_size}")
        if len(conv_channels) != 4:
            raise ValueError(f"conv_channels must have 4 entries, got {conv_channels}")
        self.context_dim, self.image_size, self.channels, self.action_dim = context_dim, image_size, channels, action_dim
        self.motion_input = bool(motion_input)
        layers, c_in = [], channels * (2 if motion_input else 1)
        for i, c in enumerate(conv_channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, c, k, stride=2, padding=k // 2, bias=False), nn.GroupNorm(1, c), nn.ReLU()]
            c_in = c
        self.convs = nn.Sequential(*layers)
        self.features = nn.Linear(c_in * (image_size // 16) ** 2, feature_dim)
        self.lstm = nn.LSTM(feature_dim + action_dim, hidden_dim, batch_first=True)
        self.query_frames = query_frames
        self.query_head = (
            nn.Linear(hidden_dim + query_frames * feature_dim, hidden_dim) if query_frames > 0 else None
        )
        self.loc = nn.Linear(hidden_dim, context_dim)
        self.logvar = nn.Linear(hidden_dim, context_dim)

    def _frame_features(self, videos: torch.Tensor) -> torch.Tensor:
        """``[N, T, C, H, W]`` -> ``[N, T, feature_dim]``."""
        N, T = videos.shape[:2]
        x = videos
        if self.motion_input:
            prev = torch.cat([videos[:, :1], videos[:, :-1]], dim=1)
            x = torch.cat([videos, videos - prev], dim=2)  # [N, T, 2C, H, W]
        return F.relu(self.features(self.convs(x.flatten(0, 1)).flatten(1))).view(N, T, -1)

    def _pool_videos(self, x: torch.Tensor, support_action: torch.Tensor | None, B: int, M: int) -> torch.Tensor:
        """Per-frame features ``[B*M, T, F]`` (and the support actions) -> LSTM -> mean over videos ``[B, hidden]``."""
        if support_action is not None:
            x = torch.cat([x, support_action.reshape(B * M, x.shape[1], -1)], dim=-1)
        _, (h, _) = self.lstm(x)  # h: [1, BM, hidden]
        return h[-1].view(B, M, -1).mean(dim=1)  # the sample mean over the M videos

    def _check_inputs(self, support_pixels, support_action, query_pixels) -> tuple[int, ...]:
        """Validates :meth:`forward`'s inputs and returns ``(B, M, T_s, C, H, W)``."""
        if support_pixels.ndim != 6:
            raise ValueError(f"support_pixels: expected [B, M, T_s, C, H, W], got {tuple(support_pixels.shape)}")
        B, M, T, C, H, W = support_pixels.shape
        if M < 1 or T < 1:
            raise ValueError(f"support_pixels: the support set is empty (M={M} videos of T_s={T} frames); "
                             "E(c|S) needs at least one frame of one video")
        Q = self.query_frames
        if Q > 0 and (query_pixels is None or query_pixels.ndim != 5 or query_pixels.shape[0] != B
                      or query_pixels.shape[1] < Q or tuple(query_pixels.shape[2:]) != (C, H, W)):
            raise ValueError(
                f"query_pixels: expected [{B}, >= {Q}, {C}, {H}, {W}] (the query's context frames), "
                f"got {None if query_pixels is None else tuple(query_pixels.shape)}"
            )
        if (support_action is None) != (self.action_dim == 0):
            raise ValueError(
                f"support_action: expected {'None' if self.action_dim == 0 else f'[B, M, T_s, {self.action_dim}]'}, "
                f"got {None if support_action is None else tuple(support_action.shape)}"
            )
        return B, M, T, C, H, W

    def forward(
        self,
        support_pixels: torch.Tensor,
        support_action: torch.Tensor | None = None,
        query_pixels: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode a support set.

        Args:
            support_pixels: ``[B, M, T_s, C, H, W]`` float in [0, 1].
            support_action: ``[B, M, T_s, A]``, required iff ``action_dim > 0``.
            query_pixels: ``[B, T_q >= query_frames, C, H, W]``, the query's context frames; required
                iff ``query_frames > 0``.

        Returns:
            ``(loc, scale)``, each ``[B, Dc]``.
        """
        B, M, T, C, H, W = self._check_inputs(support_pixels, support_action, query_pixels)
        Q = self.query_frames
        h = self._pool_videos(self._frame_features(support_pixels.reshape(B * M, T, C, H, W)), support_action, B, M)
        if self.query_head is not None:
            q = self._frame_features(query_pixels[:, :Q]).reshape(B, -1)  # [B, Q*F]
            h = F.relu(self.query_head(torch.cat([h, q], dim=-1)))  # [B, hidden]
        return normal_params(self.loc(h), self.logvar(h))
