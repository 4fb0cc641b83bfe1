"""Optional terms of the set-ELBO, plugged into :class:`~evf_rl.objectives.SetELBOLoss`.

Dimension legend: ``B`` batch, ``T`` query time (``T-1`` predicted frames), ``C, H, W`` image,
``Dc`` context dim, ``P`` hidden properties.

Two kinds of plug-in, each a ``nn.Module`` with declared ``in_keys`` and ``out_keys``:

- a **pixel weight** (``SetELBOLoss(pixel_weight=...)``) multiplies the per-pixel reconstruction
  error: :class:`MotionWeight`;
- a **loss term** (``SetELBOLoss(terms=[...])``) adds entries to the loss TensorDict: its
  ``loss_*`` entries are summed by training, the others are diagnostics: :class:`TwinDifference`,
  :class:`PropertyRegression`.

A term sees the batch after the world model ran (so it can read the model's outputs, e.g. c's loc),
the predicted frames and the true ones. Training builds them from the ``loss`` section of the
configuration (``motion_weight``, ``twin_weight``, ``property_weight``); each is off by default.

Reference: EVF paper §Variational Auto-encoders Over Sets (the objective these terms are added to);
Rapid Motor Adaptation (Kumar et al., 2021) for the teacher-student regression of the properties.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from evf_rl.modules.context import properties_in_image_frame
from evf_rl.modules.inputs import as_key, read_tensor

__all__ = ["MOTION_THRESHOLD", "LossTerm", "MotionWeight", "PropertyRegression", "TwinDifference"]

MOTION_THRESHOLD = 0.02
"""A pixel "moves" from frame t to t+1 when max over channels of ``|I_{t+1} - I_t|`` exceeds this (in [0, 1])."""


class LossTerm(nn.Module):
    """Base class of the loss terms: ``forward(td, pred, target) -> {name: scalar}``.

    ``pred`` and ``target`` are the predicted and true frames 1..T-1 ``[B, T-1, C, H, W]`` in [0, 1];
    entries named ``loss_*`` are optimised, the others are logged.
    """

    in_keys: list[NestedKey]
    out_keys: list[str]

    def forward(self, td: TensorDictBase, pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        raise NotImplementedError


class MotionWeight(nn.Module):
    """Motion-weighted reconstruction: the error of a moving pixel counts ``1 + weight`` times.

    ``moving`` marks the pixels whose ground truth changes between frames t and t+1 (max over
    channels of ``|I_{t+1} - I_t| > 0.02``) and, when the batch holds a pusher mask, that the pusher
    does not cover at frame t+1 (the robot's own motion stays unweighted). The reconstruction stays a
    mean over all pixels (the weights are not renormalised), so ``weight = 0`` is the plain loss.

    Args:
        weight: ``w`` (>= 0).
        pusher_mask_key: ``[B, T, 1, H, W]`` bool, read when present.
    """

    def __init__(self, weight: float, *, pusher_mask_key: NestedKey = ("query", "pusher_mask")) -> None:
        super().__init__()
        if weight < 0:
            raise ValueError(f"MotionWeight: weight must be >= 0, got {weight}")
        self.weight, self.pusher_mask_key = float(weight), as_key(pusher_mask_key)
        self.in_keys, self.out_keys = [self.pusher_mask_key], []

    def moving(self, td: TensorDictBase, frames: torch.Tensor) -> torch.Tensor:
        """``moving`` of the predicted frames 1..T-1, ``[B, T-1, 1, H, W]`` bool (class docstring).

        Args:
            td: the batch; its ``pusher_mask_key``, when present, removes the pusher's pixels.
            frames: true frames 0..T-1 in [0, 1], ``[B, T, C, H, W]``.
        """
        moving = (frames[:, 1:] - frames[:, :-1]).abs().amax(dim=2, keepdim=True) > MOTION_THRESHOLD
        mask = td.get(self.pusher_mask_key, None)
        if mask is not None:
            B, T, _, H, W = frames.shape
            if mask.dim() != 5 or mask.shape[0] != B or mask.shape[1] < T or tuple(mask.shape[2:]) != (1, H, W):
                raise ValueError(f"MotionWeight: {self.pusher_mask_key!r}: expected shape [{B}, {T}, 1, {H}, {W}] "
                                 f"bool, got {list(mask.shape)}")
            moving = moving & ~mask[:, 1:T].bool()
        return moving

    def forward(self, td: TensorDictBase, frames: torch.Tensor) -> torch.Tensor:
        """The per-pixel weights ``1 + w · moving``, ``[B, T-1, 1, H, W]``."""
        return 1.0 + self.weight * self.moving(td, frames).to(frames.dtype)


class TwinDifference(LossTerm):
    """``weight · mean |(x̂_i - x̂_j) - (x_i - x_j)|`` over the batch's twin pairs ``(i, j)``.

    For batches of look-alike twins pushed alike (``EpisodicDataset(pair_twins=True)``): the twins'
    clips start alike, so their true difference is what the hidden properties do; the term pays the
    generator for drawing that difference, which a model can only do through its context.

    Args:
        weight: the term's weight (> 0).
        twin_index_key: ``[B]`` int64, each item's twin's batch index (-1: none in the batch).
    """

    def __init__(self, weight: float, *, twin_index_key: NestedKey = "twin_index") -> None:
        super().__init__()
        if weight <= 0:
            raise ValueError(f"TwinDifference: weight must be > 0, got {weight}")
        self.weight, self.twin_index_key = float(weight), as_key(twin_index_key)
        self.in_keys, self.out_keys = [self.twin_index_key], ["loss_twin"]

    def difference(self, td: TensorDictBase, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """The unweighted mean absolute error of the twins' predicted difference.

        Raises:
            ValueError: ``twin_index_key`` is missing, not ``[B]``, or does not pair the items (out of
                range, or i's twin's twin is not i: e.g. a paired batch split into micro-batches).
        """
        key = self.twin_index_key
        if key not in td.keys(include_nested=True):
            raise ValueError(f"TwinDifference needs the batch's {key!r}, written by EpisodicDataset(pair_twins=True)")
        twin = td.get(key).to(torch.int64)
        b = pred.shape[0]
        items = torch.arange(b, device=twin.device)
        paired = twin >= 0
        if twin.shape != (b,) or bool((twin >= b).any()) or not torch.equal(twin[twin[paired]], items[paired]):
            raise ValueError(f"TwinDifference: {key!r} must pair the {b} items of the batch (i's twin's twin is i), "
                             f"got {twin.tolist()}; a paired batch cannot be split into micro-batches")
        first = items[paired & (items < twin)]
        if len(first) == 0:
            raise ValueError(f"TwinDifference: {key!r} pairs no items of the batch: it needs batches of twins "
                             f"pushed alike")
        partner = twin[first].to(pred.device)
        first = first.to(pred.device)
        return ((pred[first] - pred[partner]) - (target[first] - target[partner])).abs().mean()

    def forward(self, td, pred, target):
        return {"loss_twin": self.weight * self.difference(td, pred, target)}


class PropertyRegression(LossTerm):
    """Teacher-student: a linear head regresses the true hidden properties from c's loc.

    ``loss_property = weight · mean (head(loc) - target)²`` with ``target`` the batch's properties in
    ``frame`` (the image frame turns the centre-of-mass offset by the query's first yaw, as the
    oracle's c). The head is trained with the model and used in training only, never at test; it
    pushes c to carry the properties.

    Args:
        context_dim: ``Dc`` (the head's input).
        property_dim: ``P`` (>= 2 for ``frame="image"``).
        weight: the term's weight (> 0).
        frame: ``"image"`` or ``"object"``.
        context_loc_key, properties_key, object_pose_key: inputs ``[B, Dc]``, ``[B, P]``, ``[B, T, 3]``.
    """

    def __init__(self, context_dim: int, property_dim: int, *, weight: float = 1.0,
                 frame: Literal["image", "object"] = "image", context_loc_key: NestedKey = ("context", "loc"),
                 properties_key: NestedKey = "object_properties",
                 object_pose_key: NestedKey = ("query", "object_pose")) -> None:
        super().__init__()
        if weight <= 0:
            raise ValueError(f"PropertyRegression: weight must be > 0, got {weight}")
        if frame not in ("image", "object") or (frame == "image" and property_dim < 2):
            raise ValueError(f"PropertyRegression: frame must be 'image' (with property_dim >= 2) or 'object', "
                             f"got {frame!r} with property_dim {property_dim}")
        self.head = nn.Linear(context_dim, property_dim)
        self.weight, self.frame, self.property_dim = float(weight), frame, int(property_dim)
        self.context_loc_key, self.properties_key = as_key(context_loc_key), as_key(properties_key)
        self.object_pose_key = as_key(object_pose_key)
        self.in_keys = [self.context_loc_key, self.properties_key] + (
            [self.object_pose_key] if frame == "image" else [])
        self.out_keys = ["loss_property", "property_mse"]

    def target(self, td: TensorDictBase) -> torch.Tensor:
        """The batch's properties ``[B, P]`` in the term's frame."""
        props = read_tensor(td, self.properties_key, (None, self.property_dim), "B, P", pixels=False)
        if self.frame == "object":
            return props
        pose = read_tensor(td, self.object_pose_key, (props.shape[0], None, 3), "B, T, 3", pixels=False)
        return properties_in_image_frame(props, pose[:, 0, 2])

    def forward(self, td, pred, target):
        loc = read_tensor(td, self.context_loc_key, (None, self.head.in_features), "B, Dc", pixels=False)
        mse = (self.head(loc) - self.target(td).to(loc.dtype)).pow(2).mean()
        return {"loss_property": self.weight * mse, "property_mse": mse.detach()}
