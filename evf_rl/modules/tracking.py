"""An experience encoder that reads the support videos through an explicit object track.

Dimension legend: ``N`` videos, ``T`` time, ``C`` channels, ``H, W`` frame size, ``K`` track features.

The paper's E_φ(c | S) learns its perception from raw pixels through the ELBO. On the pushing
benchmark that perception is what fails: a per-frame conv net trained to regress the hidden
properties from the support set memorises the training objects and scores R² < 0 on unseen ones,
while the same LSTM over the objects' true poses reads them. This encoder replaces the learned
per-frame net by a fixed, parameter-free segmentation of the top-down view into table, pusher and
object, and describes each frame by where the object went and turned and where the pusher is; the
LSTM, the mean over the support videos and the heads are those of :class:`ExperienceEncoder`.

Per frame, with image coordinates ``u, v`` in [-1, 1] (columns, rows):

* the table colour is the per-channel median of the frame's border;
* a pixel is *pusher-like* when its colour lies on the segment from the table colour to the known
  pusher colour (the pusher, or its anti-aliased edge over the table), and *object-like* by how far
  it is from the table colour, outside pusher-like pixels; both are soft weights in [0, 1], so edge
  pixels give sub-pixel centroids;
* the object's rotation since the video's first frame, by registering the first frame's mask onto
  each frame's (:func:`track_rotation`; the hidden properties show in how an object turns);
* each support video's first frame is registered onto a reference frame, the query's first frame
  (:func:`register_orientation`), and the object's displacement and the pusher's position relative
  to the object are turned into that orientation (see :class:`TrackingExperienceEncoder`);
* the LSTM reads these 7 numbers per frame beside their change from the previous frame (and the
  support actions, when the encoder is built with ``action_dim > 0``).

:func:`object_track_features` gives the per-frame image moments of the object and the pusher
(area, centroid, second moments) on their own, for analysis. The features need no training and
carry no identity of the object beyond its area, so they cannot memorise the training objects the
way a conv net on pixels does.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from evf_rl.modules.encoders import ExperienceEncoder, normal_params

__all__ = [
    "TRACK_FEATURES",
    "TrackingExperienceEncoder",
    "benchmark_pusher_rgb",
    "object_track_features",
    "register_orientation",
    "segment_frames",
    "track_rotation",
    "turn_picture_vectors",
]

TRACK_FEATURES = 11
"""Numbers per frame from :func:`object_track_features`."""



@functools.cache
def benchmark_pusher_rgb() -> tuple[float, float, float]:
    """The pusher's colour as the pushing benchmark renders it (float RGB in [0, 1])."""
    # lazy: evf_rl.envs.pushing loads MuJoCo and dm_control, which the modules need only for this
    from evf_rl.envs.pushing import EMISSION, PUSHER_RGBA
    from evf_rl.envs.rendering import shaded_rgb

    return tuple(float(c) / 255.0 for c in shaded_rgb(PUSHER_RGBA, EMISSION))


def _centroid(w: torch.Tensor, u: torch.Tensor, v: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Centroids ``[..., 2]`` ``(u, v)`` of soft masks ``w`` ``[..., H, W]``."""
    mass = w.sum(dim=(-2, -1)).clamp_min(eps)
    return torch.stack([(w * u).sum(dim=(-2, -1)) / mass, (w * v).sum(dim=(-2, -1)) / mass], dim=-1)


def _weighted_moments(w: torch.Tensor, u: torch.Tensor, v: torch.Tensor, eps: float = 1e-6):
    """Area, centroid and central second moments of soft masks ``w`` ``[N, H, W]``."""
    mass = w.sum(dim=(-2, -1)).clamp_min(eps)
    cu, cv = _centroid(w, u, v, eps).unbind(-1)
    du, dv = u - cu[:, None, None], v - cv[:, None, None]
    suu = (w * du * du).sum(dim=(-2, -1)) / mass
    svv = (w * dv * dv).sum(dim=(-2, -1)) / mass
    suv = (w * du * dv).sum(dim=(-2, -1)) / mass
    return w.mean(dim=(-2, -1)), cu, cv, suu, svv, suv


def segment_frames(
    pixels: torch.Tensor,
    *,
    pusher_rgb: Sequence[float] | None = None,
    object_threshold: float = 0.06,
    object_ramp: float = 0.12,
    pusher_tolerance: float = 0.1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Soft object and pusher masks of top-down frames (see the module docstring).

    Args:
        pixels: ``[..., 3, H, W]`` float in [0, 1].
        pusher_rgb: the pusher's colour (float RGB; None: :func:`benchmark_pusher_rgb`).
        object_threshold: colour distance to the table (max over channels) below which a pixel is table.
        object_ramp: distance over which a pixel's object weight rises from 0 to 1 above the threshold.
        pusher_tolerance: distance from the table–pusher colour segment within which a pixel is pusher-like.

    Returns:
        ``(object, pusher)`` weights in [0, 1], each ``[..., H, W]``.
    """
    if pixels.ndim < 3 or pixels.shape[-3] != 3:
        raise ValueError(f"segment_frames: pixels must be [..., 3, H, W], got {list(pixels.shape)}")
    lead, (H, W) = pixels.shape[:-3], pixels.shape[-2:]
    x = pixels.reshape(-1, 3, H, W).float()
    border = torch.cat([x[..., 0, :], x[..., -1, :], x[..., :, 0], x[..., :, -1]], dim=-1)  # [N, 3, 2H+2W]
    table = border.median(dim=-1).values[..., None, None]  # [N, 3, 1, 1]
    d = x - table
    pusher_rgb = benchmark_pusher_rgb() if pusher_rgb is None else pusher_rgb
    p = torch.as_tensor(pusher_rgb, dtype=x.dtype, device=x.device).view(1, 3, 1, 1) - table  # [N, 3, 1, 1]
    t = (d * p).sum(1) / (p * p).sum(1).clamp_min(1e-6)  # position along table -> pusher, [N, H, W]
    near = (1.0 - (d - t[:, None] * p).norm(dim=1) / pusher_tolerance).clamp(0, 1)  # [N, H, W]
    pusher = near * t.clamp(0, 1)
    obj = ((d.abs().amax(1) - object_threshold) / object_ramp).clamp(0, 1) * (1.0 - near * (t > 0.05))
    return obj.reshape(*lead, H, W), pusher.reshape(*lead, H, W)


def _grid(H: int, W: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    v, u = torch.meshgrid(torch.linspace(-1, 1, H, device=like.device, dtype=like.dtype),
                          torch.linspace(-1, 1, W, device=like.device, dtype=like.dtype), indexing="ij")
    return u, v


def _moment_features(obj: torch.Tensor, pusher: torch.Tensor) -> torch.Tensor:
    """``[N, H, W]`` soft masks -> ``[N, 11]`` moments (see :func:`object_track_features`)."""
    u, v = _grid(*obj.shape[-2:], obj)
    oa, ou, ov, suu, svv, suv = _weighted_moments(obj, u, v)
    pa, pu, pv, *_ = _weighted_moments(pusher, u, v)
    present_o, present_p = (oa > 1e-4).to(obj.dtype), (pa > 1e-4).to(obj.dtype)
    ou, ov, pu, pv = ou * present_o, ov * present_o, pu * present_p, pv * present_p
    return torch.stack([10 * oa, ou, ov, 10 * suu, 10 * svv, 10 * suv, 10 * pa, pu, pv,
                        (pu - ou) * present_p, (pv - ov) * present_p], dim=-1)


def object_track_features(pixels: torch.Tensor, **segment_kwargs) -> torch.Tensor:
    """Object and pusher moments of top-down frames (see the module docstring).

    Args:
        pixels: ``[..., 3, H, W]`` float in [0, 1].
        **segment_kwargs: options of :func:`segment_frames`.

    Returns:
        ``[..., 11]``: object area ×10, centroid ``(u, v)``, ``(σ_uu, σ_vv, σ_uv)`` ×10, pusher
        area ×10, centroid, and pusher − object centroid. An absent object or pusher gives area 0
        and centroid 0.

    Examples:
        >>> frame = torch.full((3, 16, 16), 112 / 255)
        >>> frame[:, 4:8, 10:14] = torch.tensor([0.9, 0.3, 0.2])[:, None, None]
        >>> f = object_track_features(frame)
        >>> [round(x, 2) for x in f[1:3].tolist()]  # the object's centroid: right of centre, above it
        [0.53, -0.27]
    """
    obj, pusher = segment_frames(pixels, **segment_kwargs)
    lead, (H, W) = obj.shape[:-2], obj.shape[-2:]
    return _moment_features(obj.reshape(-1, H, W), pusher.reshape(-1, H, W)).reshape(*lead, TRACK_FEATURES)


def _registration_score(first: torch.Tensor, obj: torch.Tensor, c0: torch.Tensor, ct: torch.Tensor,
                        angles: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Squared difference between ``first`` turned by each angle onto ``ct`` and ``obj``: ``[N, K]``.

    ``first``/``obj`` ``[N, H, W]``; ``c0``/``ct`` ``[N, 2]`` centroids; ``angles`` ``[N, K]``.
    """
    N, K = angles.shape
    H, W = obj.shape[-2:]
    cos, sin = torch.cos(angles)[..., None, None], torch.sin(angles)[..., None, None]  # [N, K, 1, 1]
    pu, pv = (u - ct[:, 0, None, None])[:, None], (v - ct[:, 1, None, None])[:, None]  # [N, 1, H, W]
    # sample the first frame at R(-θ) p + c_0 (rows run down the picture: a counter-clockwise turn is -θ in (u, v))
    qu = cos * pu - sin * pv + c0[:, 0, None, None, None]
    qv = sin * pu + cos * pv + c0[:, 1, None, None, None]
    grid = torch.stack([qu, qv], dim=-1).reshape(N, K * H, W, 2)
    turned = F.grid_sample(first[:, None], grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return ((turned.view(N, K, H, W) - obj[:, None]) ** 2).sum(dim=(-2, -1))


def track_rotation(obj: torch.Tensor, *, search_degrees: float = 9.0, step_degrees: float = 1.5) -> torch.Tensor:
    """The object's rotation in each frame relative to the video's first frame, by mask registration.

    Frame by frame, the first frame's soft mask is turned about its centroid by candidate angles
    within ``±search_degrees`` of the previous frame's estimate and moved onto frame ``t``'s
    centroid; the angle with the least squared difference to frame ``t``'s mask wins, refined by a
    parabola through its neighbours. Comparing with the first frame (not the previous one) keeps
    errors from accumulating; searching near the previous estimate keeps the cost at a few angles
    per frame (pushes turn objects a few degrees per frame). Shapes that look the same when turned
    (a disc) give a flat score and an estimate near 0.

    Args:
        obj: object masks ``[N, T, H, W]`` (:func:`segment_frames`), ``H == W``.
        search_degrees: the search range around the previous frame's estimate.
        step_degrees: the search step.

    Returns:
        ``[N, T]`` radians (counter-clockwise in the picture; 0 at ``t = 0``).

    Examples:
        >>> import math
        >>> m = torch.zeros(1, 4, 32, 32)
        >>> m[0, :, 14:18, 6:26] = 1.0  # a bar that stays put
        >>> abs(math.degrees(track_rotation(m)[0, -1].item())) < 0.5
        True
    """
    N, T, H, W = obj.shape
    u, v = _grid(H, W, obj)
    centre = _centroid(obj, u, v)  # [N, T, 2]
    step = step_degrees * torch.pi / 180.0
    n = int(round(search_degrees / step_degrees))
    offsets = torch.arange(-n, n + 1, device=obj.device, dtype=obj.dtype) * step  # [K]
    theta = [obj.new_zeros(N)]
    for t in range(1, T):
        angles = theta[-1][:, None] + offsets  # [N, K]
        score = _registration_score(obj[:, 0], obj[:, t], centre[:, 0], centre[:, t], angles, u, v)
        k = score.argmin(dim=-1).clamp(1, offsets.numel() - 2)
        s_m, s_0, s_p = (score.gather(-1, (k + o)[:, None])[:, 0] for o in (-1, 0, 1))
        shift = (0.5 * (s_m - s_p) / (s_m - 2 * s_0 + s_p).clamp_min(1e-9)).clamp(-1, 1)
        theta.append(angles.gather(-1, k[:, None])[:, 0] + shift * step)
    return torch.stack(theta, dim=1)


def register_orientation(reference: torch.Tensor, obj: torch.Tensor, *, coarse_degrees: float = 5.0,
                         fine_degrees: float = 1.0) -> torch.Tensor:
    """The turn that carries a reference mask onto another view of the same object, over the full circle.

    A coarse search over 360° (``coarse_degrees`` apart), then a fine one (``fine_degrees`` apart)
    within one coarse step of the best, refined by a parabola. A shape with rotational symmetry
    (a box, an ellipse) has as many equally good answers; one of them is returned.

    Args:
        reference: ``[N, H, W]`` soft object masks.
        obj: ``[N, H, W]`` masks of the same objects in other frames.

    Returns:
        ``[N]`` radians, counter-clockwise in the picture, in ``(-π, π]``.
    """
    N, H, W = obj.shape
    u, v = _grid(H, W, obj)
    c0, ct = _centroid(reference, u, v), _centroid(obj, u, v)
    coarse = torch.arange(-180.0, 180.0, coarse_degrees, device=obj.device, dtype=obj.dtype) * (torch.pi / 180)
    score = _registration_score(reference, obj, c0, ct, coarse.expand(N, -1), u, v)
    best = coarse[score.argmin(dim=-1)]  # [N]
    n = int(round(coarse_degrees / fine_degrees))
    step = fine_degrees * torch.pi / 180
    angles = best[:, None] + torch.arange(-n, n + 1, device=obj.device, dtype=obj.dtype) * step  # [N, K]
    score = _registration_score(reference, obj, c0, ct, angles, u, v)
    k = score.argmin(dim=-1).clamp(1, angles.shape[1] - 2)
    s_m, s_0, s_p = (score.gather(-1, (k + o)[:, None])[:, 0] for o in (-1, 0, 1))
    shift = (0.5 * (s_m - s_p) / (s_m - 2 * s_0 + s_p).clamp_min(1e-9)).clamp(-1, 1)
    theta = angles.gather(-1, k[:, None])[:, 0] + shift * step
    return torch.remainder(theta + torch.pi, 2 * torch.pi) - torch.pi


def turn_picture_vectors(vec: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Turns image-plane vectors ``[..., 2]`` ``(u, v)`` (v runs down) counter-clockwise in the picture.

    Examples:
        >>> up = turn_picture_vectors(torch.tensor([1.0, 0.0]), torch.tensor(torch.pi / 2))  # right -> up
        >>> torch.allclose(up, torch.tensor([0.0, -1.0]), atol=1e-6)
        True
    """
    cos, sin = torch.cos(angle), torch.sin(angle)
    u, v = vec[..., 0], vec[..., 1]
    return torch.stack([cos * u + sin * v, -sin * u + cos * v], dim=-1)


class TrackingExperienceEncoder(ExperienceEncoder):
    """E_φ(c | S) over object tracks in one reference orientation: fixed features → LSTM → mean.

    A drop-in replacement for :class:`ExperienceEncoder` (same arguments, inputs and outputs) whose
    per-frame net is fixed. Each support video is described, frame by frame, by

    * the object's area and its rotation since the video's first frame (:func:`track_rotation`),
    * its displacement since the first frame and the pusher's position relative to it, both turned
      into the *reference orientation* (below), and whether the pusher is in view,

    with their change from the previous frame (×``delta_scale``), through one learned linear layer
    to ``feature_dim``; the LSTM, the mean over the videos and the heads are the parent's.

    The reference orientation is the object's in the query's first context frame when the encoder
    is built with ``query_frames > 0`` (``context_query=True`` in the world model), else in the first
    support video's first frame. Each support video's first frame is registered onto it
    (:func:`register_orientation`), so that what the videos show (which way the object turns when
    pushed where) is expressed as it would look in the query: the centre of mass's place in the
    picture, the form in which the generator can use it. The query head of the parent is not used.
    Support actions, when read (``action_dim > 0``), are given as stored (world frame).

    Args:
        context_dim, image_size, channels, action_dim, feature_dim, hidden_dim, query_frames: as
            for :class:`ExperienceEncoder`.
        pusher_rgb: the pusher's colour (float RGB; None: the benchmark's, :func:`benchmark_pusher_rgb`).
        delta_scale: factor on the frame-to-frame change of the features.
        rotation_step_degrees: :func:`track_rotation`'s step.

    Examples:
        >>> enc = TrackingExperienceEncoder(context_dim=3, image_size=16, feature_dim=8, hidden_dim=8)
        >>> loc, scale = enc(torch.rand(2, 3, 5, 3, 16, 16))
        >>> loc.shape, sum(p.numel() for p in enc.parameters()) < 2000
        (torch.Size([2, 3]), True)
    """

    FEATURES = 7

    def __init__(
        self,
        *,
        context_dim: int = 5,
        image_size: int = 64,
        channels: int = 3,
        action_dim: int = 0,
        feature_dim: int = 128,
        hidden_dim: int = 128,
        query_frames: int = 0,
        pusher_rgb: Sequence[float] | None = None,
        delta_scale: float = 10.0,
        rotation_step_degrees: float = 1.5,
    ) -> None:
        if channels != 3:
            raise ValueError(f"TrackingExperienceEncoder: segmentation needs RGB frames (channels=3), got {channels}")
        super().__init__(context_dim=context_dim, image_size=image_size, channels=channels, action_dim=action_dim,
                         conv_channels=(1, 1, 1, 1), feature_dim=feature_dim, hidden_dim=hidden_dim,
                         query_frames=query_frames)
        del self.convs  # the per-frame net is the fixed segmentation below
        self.query_head = None  # the query sets the reference orientation instead
        self.features = nn.Linear(2 * self.FEATURES, feature_dim)
        self.pusher_rgb = None if pusher_rgb is None else tuple(float(c) for c in pusher_rgb)
        self.delta_scale, self.rotation_step_degrees = float(delta_scale), float(rotation_step_degrees)

    def track_features(self, support_pixels: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """The fixed per-frame features ``[B, M, T_s, 7]`` of a support set.

        Args:
            support_pixels: ``[B, M, T_s, 3, H, W]`` float in [0, 1].
            reference: ``[B, 3, H, W]``, the frame whose object orientation the features are expressed in.
        """
        B, M, T, _, H, W = support_pixels.shape
        obj, pusher = segment_frames(support_pixels, pusher_rgb=self.pusher_rgb)  # [B, M, T, H, W]
        ref_obj, _ = segment_frames(reference, pusher_rgb=self.pusher_rgb)  # [B, H, W]
        u, v = _grid(H, W, obj)
        area_o, cu, cv, *_ = _weighted_moments(obj.reshape(-1, H, W), u, v)
        area_p, pu, pv, *_ = _weighted_moments(pusher.reshape(-1, H, W), u, v)
        present = (area_p > 1e-4).to(obj.dtype).view(B, M, T)
        centre = torch.stack([cu, cv], -1).view(B, M, T, 2)
        rel_pusher = (torch.stack([pu, pv], -1).view(B, M, T, 2) - centre) * present[..., None]
        phi = register_orientation(ref_obj[:, None].expand(B, M, H, W).reshape(B * M, H, W),
                                   obj[:, :, 0].reshape(B * M, H, W)).view(B, M, 1)  # ref -> video m
        theta = track_rotation(obj.reshape(B * M, T, H, W), step_degrees=self.rotation_step_degrees).view(B, M, T)
        moved = turn_picture_vectors(centre - centre[:, :, :1], -phi)  # back into the reference orientation
        rel_pusher = turn_picture_vectors(rel_pusher, -phi)
        return torch.cat([10 * area_o.view(B, M, T, 1), 3 * theta[..., None], 5 * moved, rel_pusher,
                          present[..., None]], dim=-1)

    def forward(
        self,
        support_pixels: torch.Tensor,
        support_action: torch.Tensor | None = None,
        query_pixels: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode a support set (the arguments and returns of :meth:`ExperienceEncoder.forward`)."""
        B, M, T, C, H, W = self._check_inputs(support_pixels, support_action, query_pixels)
        reference = query_pixels[:, 0] if self.query_frames > 0 else support_pixels[:, 0, 0]
        f = self.track_features(support_pixels, reference).reshape(B * M, T, -1)
        delta = torch.diff(f, dim=1, prepend=f[:, :1]) * self.delta_scale
        x = F.relu(self.features(torch.cat([f, delta], dim=-1)))  # [BM, T, F]
        h = self._pool_videos(x, support_action, B, M)  # [B, hidden]
        return normal_params(self.loc(h), self.logvar(h))
