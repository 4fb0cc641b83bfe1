"""Context sources: where a world model's c comes from.

Dimension legend: ``B`` batch, ``N`` samples per item, ``M`` support videos, ``T_s`` support time,
``T_q`` query context frames, ``C, H, W`` image, ``A`` action dim, ``Dc`` context dim, ``P`` hidden properties.

A world model takes one context source (or none, which is SAVP):

- :class:`ExperienceContext`: EVF's E_φ(c | S), an encoder of the object's support set (the paper's
  per-frame conv net, :class:`~evf_rl.modules.ExperienceEncoder`; the object-track one,
  :class:`~evf_rl.modules.TrackingExperienceEncoder`; or any module with their call). c has a
  posterior, so the set-ELBO pays KL(c). ``mode="sample"`` draws c from it under TorchRL's
  ``ExplorationType.RANDOM`` (what training and best-of-N use) and takes its loc otherwise;
  ``mode="mean"`` always takes the loc (c without sampling noise, in training too). A two-stage EVF
  is an :class:`ExperienceContext` in mean mode whose encoder was regressed onto an oracle's c.
- :class:`OracleContext`: the upper bound of any context, c = the object's true hidden properties read
  from the batch (never inferred, no KL(c)), with its controls (c = 0, c = the first yaw, c = the
  look-alike pair's mean properties).

Each source is a TensorDict module with declared keys (``forward`` writes ``("context", "sample")``
and, for the encoder, its loc and scale) and a tensor method :meth:`ContextSource.context` that the
world model's time loops call.

Reference: EVF paper §Method (Overview; Variational Auto-encoders Over Sets) and §Experiments (the oracle
is this project's bound, not the paper's).
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from evf_rl.modules.inputs import as_key, read_tensor
from evf_rl.modules.sampling import explores, standard_normal
from evf_rl.utils.pixels import to_float_pixels

__all__ = [
    "ContextSource",
    "ExperienceContext",
    "OracleContext",
    "properties_in_image_frame",
]


def properties_in_image_frame(properties: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Turn the first two entries (the centre-of-mass offset, object frame) by ``yaw`` into the image frame.

    Args:
        properties: ``[B, P]`` with ``P >= 2``.
        yaw: ``[B]``, the object's yaw in the query's first frame.

    Returns:
        ``[B, P]``: ``R(yaw) (p_0, p_1)`` followed by the other entries unchanged.

    Examples:
        >>> properties_in_image_frame(torch.tensor([[1.0, 0.0, 0.5]]), torch.tensor([torch.pi / 2])).round(decimals=4)
        tensor([[0.0000, 1.0000, 0.5000]])
    """
    cos, sin = torch.cos(yaw).to(properties.dtype), torch.sin(yaw).to(properties.dtype)
    x, y = properties[:, 0], properties[:, 1]
    turned = torch.stack([cos * x - sin * y, sin * x + cos * y], dim=-1)
    return torch.cat([turned, properties[:, 2:]], dim=-1)


class ContextSource(TensorDictModuleBase):
    """Base class of the context sources (module docstring).

    Subclasses set ``context_dim``, ``inferred`` (whether c has a posterior whose KL the set-ELBO
    pays), ``in_keys`` / ``out_keys`` and implement :meth:`context`.
    """

    context_dim: int
    inferred: bool
    sample_key: NestedKey

    def declare_keys(self) -> None:
        """Set ``in_keys`` / ``out_keys`` from the key attributes (called again after a remap)."""
        raise NotImplementedError

    def context(
        self,
        tensordict: TensorDictBase,
        *,
        batch_size: int,
        query_pixels: torch.Tensor | None = None,
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """c for a batch: ``(sample, loc, scale)``; ``sample`` is ``[B, Dc]`` (``[B, N, Dc]`` with
        ``num_samples``), ``loc``/``scale`` ``[B, Dc]`` or ``None`` for a source without a posterior."""
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write c (and its posterior's loc/scale, if any) for the batch ``tensordict`` ``[B]``."""
        sample, loc, scale = self.context(tensordict, batch_size=tensordict.batch_size[0])
        tensordict.set(self.sample_key, sample)
        if loc is not None:
            tensordict.set(self.loc_key, loc)
            tensordict.set(self.scale_key, scale)
        return tensordict


class ExperienceContext(ContextSource):
    """E_φ(c | S): c from the object's support set (module docstring).

    Args:
        encoder: ``(support_pixels [B, M, T_s, C, H, W] float, support_action [B, M, T_s, A] | None,
            query_pixels [B, T_q, C, H, W] | None) -> (loc, scale)``, each ``[B, Dc]``; a
            ``query_frames > 0`` attribute makes it read the query's first context frames (c in the
            query's frame).
        context_dim: ``Dc`` (default: the encoder's ``context_dim`` attribute).
        mode: ``"sample"`` (a reparameterised draw under exploration, else the loc) or ``"mean"``
            (always the loc: the generator never sees c's sampling noise).
        support_action: whether the encoder reads ``support_action_key`` (default no: learning from
            observations, as the paper).
        image_size, channels: the frames' size, checked at the boundary.
        support_pixels_key, support_action_key, query_pixels_key: input keys.
        loc_key, scale_key, sample_key: output keys.

    Examples:
        >>> from tensordict import TensorDict
        >>> from evf_rl.modules import ExperienceEncoder
        >>> enc = ExperienceEncoder(context_dim=3, image_size=16, conv_channels=(4, 4, 4, 4), feature_dim=8,
        ...                         hidden_dim=8)
        >>> source = ExperienceContext(enc, mode="mean", image_size=16)
        >>> td = TensorDict({"support": {"pixels": torch.rand(2, 2, 4, 3, 16, 16)}}, batch_size=[2])
        >>> out = source(td)
        >>> bool((out["context", "sample"] == out["context", "loc"]).all())
        True
    """

    inferred = True

    def __init__(
        self,
        encoder: nn.Module,
        *,
        context_dim: int | None = None,
        mode: Literal["sample", "mean"] = "sample",
        support_action: bool = False,
        image_size: int = 64,
        channels: int = 3,
        support_pixels_key: NestedKey = ("support", "pixels"),
        support_action_key: NestedKey = ("support", "action"),
        query_pixels_key: NestedKey = ("query", "pixels"),
        loc_key: NestedKey = ("context", "loc"),
        scale_key: NestedKey = ("context", "scale"),
        sample_key: NestedKey = ("context", "sample"),
    ) -> None:
        super().__init__()
        if mode not in ("sample", "mean"):
            raise ValueError(f"mode: expected 'sample' or 'mean', got {mode!r}")
        context_dim = getattr(encoder, "context_dim", None) if context_dim is None else context_dim
        if not isinstance(context_dim, int) or context_dim < 1:
            raise ValueError(f"context_dim: expected an int >= 1 (or an encoder with a context_dim attribute), "
                             f"got {context_dim!r}")
        self.encoder, self.mode, self.support_action = encoder, mode, bool(support_action)
        self.context_dim, self.image_size, self.channels = context_dim, image_size, channels
        self.query_frames = int(getattr(encoder, "query_frames", 0))
        self.support_pixels_key, self.support_action_key = as_key(support_pixels_key), as_key(support_action_key)
        self.query_pixels_key = as_key(query_pixels_key)
        self.loc_key, self.scale_key, self.sample_key = as_key(loc_key), as_key(scale_key), as_key(sample_key)
        self.declare_keys()

    def declare_keys(self) -> None:
        """``in_keys`` / ``out_keys`` from the key attributes (after a remap)."""
        self.in_keys = [self.support_pixels_key] + ([self.support_action_key] if self.support_action else []) + (
            [self.query_pixels_key] if self.query_frames > 0 else [])
        self.out_keys = [self.loc_key, self.scale_key, self.sample_key]

    def encode(
        self,
        support_pixels: torch.Tensor,
        support_action: torch.Tensor | None = None,
        query_pixels: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """E_φ(c | S) for a support set: ``(loc, scale)``, each ``[B, Dc]``.

        Args:
            support_pixels: ``[B, M, T_s, C, H, W]`` uint8, or float in [0, 1].
            support_action: ``[B, M, T_s, A]``; required iff built with ``support_action=True``.
            query_pixels: ``[B, T_q, C, H, W]``, the query's context frames, read by an encoder with
                ``query_frames > 0``; ``None`` there uses the first support video's first frames (an
                embedding of the object in that video's frame, e.g. for a t-SNE of support sets).
        """
        x = support_pixels
        C, S = self.channels, self.image_size
        if x.ndim != 6 or tuple(x.shape[-3:]) != (C, S, S) or not (x.dtype == torch.uint8 or x.is_floating_point()):
            raise ValueError(f"support_pixels: expected shape [B, M, T_s, {C}, {S}, {S}] and dtype uint8 or float, "
                             f"got shape {list(x.shape)} dtype {x.dtype}")
        if self.support_action and support_action is None:
            raise ValueError(f"support_action: this encoder reads the support actions ({self.support_action_key!r})")
        query = None
        if self.query_frames > 0:
            query = x[:, 0, : self.query_frames] if query_pixels is None else query_pixels
            query = to_float_pixels(query[:, : self.query_frames])
        return self.encoder(to_float_pixels(x), support_action if self.support_action else None, query)

    def draw(
        self,
        loc: torch.Tensor,
        scale: torch.Tensor,
        *,
        num_samples: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """c from ``(loc, scale)`` ``[B, Dc]``: a reparameterised draw in ``"sample"`` mode under
        exploration, else the loc; ``[B, N, Dc]`` with ``num_samples`` (one draw per sample)."""
        if num_samples is not None:
            loc, scale = loc[:, None].expand(-1, num_samples, -1), scale[:, None].expand(-1, num_samples, -1)
        if self.mode == "mean" or not explores():
            return loc
        return loc + scale * standard_normal(loc, generator=generator)

    def context(self, tensordict, *, batch_size, query_pixels=None, num_samples=None, generator=None):
        """``(c, loc, scale)`` from the batch's support set (:meth:`ContextSource.context`)."""
        C, S = self.channels, self.image_size
        pixels = read_tensor(tensordict, self.support_pixels_key, (batch_size, None, None, C, S, S),
                             "B, M, T_s, C, H, W", pixels=True)
        action = None
        if self.support_action:
            M, T_s = pixels.shape[1:3]
            action = read_tensor(tensordict, self.support_action_key, (batch_size, M, T_s, None), "B, M, T_s, A",
                                 pixels=False)
        if query_pixels is None and self.query_frames > 0:
            query_pixels = read_tensor(tensordict, self.query_pixels_key, (batch_size, None, C, S, S),
                                       "B, T, C, H, W", pixels=True)
        loc, scale = self.encode(pixels, action, query_pixels)
        return self.draw(loc, scale, num_samples=num_samples, generator=generator), loc, scale


class OracleContext(ContextSource):
    """The oracle: c = the batch's true hidden properties (module docstring).

    With ``frame="image"`` (default) the first two entries, the centre-of-mass offset in the object
    frame, are turned by the object's yaw in the query's first frame into the image frame
    (:func:`properties_in_image_frame`): where the centre of mass lies in the picture, the form in
    which the generator can use it. The controls (``properties``): ``"constant"`` gives c = 0 for
    every object; ``"pose"`` gives ``(cos yaw_0, sin yaw_0, 0, ...)``, the exact pose the image-frame
    c also conveys and none of the properties; ``"look-alike"`` reads ``look_alike_key``, the mean
    properties of the object's look-alike group (what it shares with its twins, not what tells them apart).

    Args:
        context_dim: ``P``, the number of hidden properties (>= 2 for ``frame="image"`` or ``"pose"``).
        frame: ``"image"`` or ``"object"`` (as stored).
        properties: ``"true"`` or a control, ``"constant"``, ``"pose"``, ``"look-alike"``.
        properties_key, look_alike_key, object_pose_key: inputs (``[B, P]``, ``[B, P]``, ``[B, T, 3]``).
        sample_key: output key.
    """

    inferred = False

    def __init__(
        self,
        context_dim: int,
        *,
        frame: Literal["image", "object"] = "image",
        properties: Literal["true", "constant", "pose", "look-alike"] = "true",
        properties_key: NestedKey = "object_properties",
        look_alike_key: NestedKey = "look_alike_properties",
        object_pose_key: NestedKey = ("query", "object_pose"),
        sample_key: NestedKey = ("context", "sample"),
    ) -> None:
        super().__init__()
        for name, value, allowed in (("frame", frame, ("image", "object")),
                                     ("properties", properties, ("true", "constant", "pose", "look-alike"))):
            if value not in allowed:
                raise ValueError(f"{name}: expected {' or '.join(map(repr, allowed))}, got {value!r}")
        if context_dim < (2 if frame == "image" or properties == "pose" else 1):
            raise ValueError(f"context_dim: the oracle needs the number of hidden properties "
                             f"(>= 2 with frame='image' or properties='pose'), got {context_dim}")
        self.context_dim, self.frame, self.properties = int(context_dim), frame, properties
        self.properties_key, self.look_alike_key = as_key(properties_key), as_key(look_alike_key)
        self.object_pose_key, self.sample_key = as_key(object_pose_key), as_key(sample_key)
        self.declare_keys()

    def declare_keys(self) -> None:
        """``in_keys`` / ``out_keys`` from the key attributes (after a remap)."""
        pose = self.frame == "image" or self.properties == "pose"
        self.in_keys = [self.input_key] + ([self.object_pose_key] if pose else [])
        self.out_keys = [self.sample_key]

    @property
    def input_key(self) -> NestedKey:
        """The key c is read from: ``look_alike_key`` for the look-alike control, else ``properties_key``."""
        return self.look_alike_key if self.properties == "look-alike" else self.properties_key

    def first_yaw(self, tensordict: TensorDictBase, batch_size: int) -> torch.Tensor:
        """``[B]``: the object's yaw in the query's first frame (``object_pose_key[:, 0, 2]``)."""
        pose = read_tensor(tensordict, self.object_pose_key, (batch_size, None, 3), "B, T, 3", pixels=False)
        return pose[:, 0, 2]

    def true_properties(self, tensordict: TensorDictBase, key: NestedKey | None = None) -> torch.Tensor:
        """The batch's ``key`` (default ``properties_key``) ``[B, P]``, in the oracle's frame."""
        props = read_tensor(tensordict, self.properties_key if key is None else key, (None, self.context_dim),
                            "B, P", pixels=False)
        if self.frame == "object":
            return props
        return properties_in_image_frame(props, self.first_yaw(tensordict, props.shape[0]))

    def context(self, tensordict, *, batch_size, query_pixels=None, num_samples=None, generator=None):
        """``(c, None, None)``: the properties (or a control), ``[B, Dc]`` (``[B, N, Dc]`` with ``num_samples``)."""
        c = self.true_properties(tensordict, self.input_key)
        if self.properties == "constant":
            c = torch.zeros_like(c)
        elif self.properties == "pose":
            yaw = self.first_yaw(tensordict, c.shape[0]).to(c.dtype)[:, None]
            c = torch.cat([torch.cos(yaw), torch.sin(yaw), torch.zeros_like(c[:, 2:])], dim=-1)
        if num_samples is not None:
            c = c[:, None].expand(-1, num_samples, -1)
        return c, None, None
