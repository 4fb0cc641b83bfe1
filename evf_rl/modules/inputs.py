"""How :class:`~evf_rl.modules.EVFWorldModel` reads its inputs: each key checked for presence, shape
and dtype (the error names the key and the expected layout), pixels turned to float once, and the
oracle's true properties turned into the image frame."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from evf_rl.utils.pixels import to_float_pixels

__all__ = ["WorldModelInputs", "check_options"]


def check_options(*, context_mode: str, context_source: str, oracle_frame: str, oracle_properties: str,
                  context_dim: int, context_frames: int, property_dim: int) -> None:
    """:class:`~evf_rl.modules.EVFWorldModel`'s option checks: each choice, and the sizes they need."""
    choices = {"context_mode": (context_mode, ("sample", "mean")),
               "context_source": (context_source, ("encoder", "oracle")),
               "oracle_frame": (oracle_frame, ("image", "object")),
               "oracle_properties": (oracle_properties, ("true", "constant", "pose", "look-alike"))}
    for name, (value, allowed) in choices.items():
        if value not in allowed:
            raise ValueError(f"{name}: expected {' or '.join(map(repr, allowed))}, got {value!r}")
    if context_source == "oracle" and context_dim < (2 if oracle_frame == "image" or oracle_properties == "pose" else 1):
        raise ValueError(f"context_dim: the oracle needs the number of hidden properties "
                         f"(>= 2 with oracle_frame='image' or oracle_properties='pose'), got {context_dim}")
    if context_frames < 1:
        raise ValueError(f"context_frames must be >= 1, got {context_frames}")
    for name, value in (("context_dim", context_dim), ("property_dim", property_dim)):
        if value < 0:
            raise ValueError(f"{name} must be >= 0, got {value}")


class WorldModelInputs:
    """Mixin of :class:`~evf_rl.modules.EVFWorldModel`: the checked readers of its input keys."""

    def _get(self, td: TensorDictBase, key: NestedKey, shape: tuple, what: str, *, pixels: bool) -> torch.Tensor:
        """Read ``key`` and check it against ``shape`` (``None`` = any size, ``-1`` = at least one)."""
        legend = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        expected = f"shape {legend} ({what}) and dtype {'uint8 or float' if pixels else 'float'}"
        if key not in td.keys(include_nested=True):
            raise ValueError(f"{key!r}: missing from the input tensordict; expected {expected}")
        x = td.get(key)
        ok_dtype = x.dtype == torch.uint8 if pixels else False
        ok_dtype = ok_dtype or x.dtype.is_floating_point
        ok_shape = x.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, x.shape))
        if not (ok_dtype and ok_shape):
            raise ValueError(f"{key!r}: expected {expected}, got shape {list(x.shape)} dtype {x.dtype}")
        return to_float_pixels(x) if pixels else x

    def _query(self, td: TensorDictBase, *, same_length: bool) -> tuple[torch.Tensor, torch.Tensor]:
        C, S, A = self.channels, self.image_size, self.action_dim
        action = self._get(td, self.action_key, (None, None, A), "B, T, A", pixels=False)
        B, T, _ = action.shape
        pixels = self._get(td, self.pixels_key, (B, T if same_length else None, C, S, S), "B, T, C, H, W", pixels=True)
        if T < 2:
            raise ValueError(f"{self.action_key!r}: expected at least 2 time steps, got shape {list(action.shape)}")
        need = T if same_length else min(self.context_frames, T)
        if pixels.shape[1] < need:
            raise ValueError(
                f"{self.pixels_key!r}: expected at least {need} frames (context_frames={self.context_frames}), "
                f"got shape {list(pixels.shape)}"
            )
        return pixels, action

    def _support(self, td: TensorDictBase, B: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        C, S = self.channels, self.image_size
        pixels = self._get(td, self.support_pixels_key, (B, None, None, C, S, S), "B, M, T_s, C, H, W", pixels=True)
        action = None
        if self.support_action:
            M, T_s = pixels.shape[1:3]
            shape = (B, M, T_s, self.action_dim)
            action = self._get(td, self.support_action_key, shape, "B, M, T_s, A", pixels=False)
        return pixels, action

    def oracle_context(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The oracle's c ``[B, Dc]``: ``properties_key``, its first two entries turned into the image frame.

        With ``oracle_frame="image"`` the offset ``(p_0, p_1)`` (object frame) becomes
        ``R(yaw_0) (p_0, p_1)`` with ``yaw_0`` the object's yaw in the query's first frame
        (``object_pose_key[:, 0, 2]``), i.e. where the centre of mass lies in the picture. With
        ``oracle_properties="constant"`` (a control) c is 0 for every object, whatever the batch holds.
        With ``"pose"`` (the other control) c is ``(cos yaw_0, sin yaw_0, 0, ...)``: the exact pose the true
        image-frame c also conveys, and none of the properties. With ``"look-alike"`` c is the mean of the
        properties of the object's look-alike group (``look_alike_key``), turned alike: it tells the object's
        group from the others but not the object from its twins.
        """
        if self.context_source != "oracle":
            raise ValueError(f"oracle_context: this is a {self.kind} model, its c does not come from the batch")
        context = self.true_properties(tensordict, self.context_dim, self.oracle_input_key)
        if self.oracle_properties == "constant":
            return torch.zeros_like(context)
        if self.oracle_properties == "pose":
            yaw = self._first_yaw(tensordict, context.shape[0]).to(context.dtype)[:, None]
            return torch.cat([torch.cos(yaw), torch.sin(yaw), torch.zeros_like(context[:, 2:])], dim=-1)
        return context

    @property
    def oracle_input_key(self) -> NestedKey:
        """The key the oracle's c is read from: ``look_alike_key`` for its look-alike control, else ``properties_key``."""
        return self.look_alike_key if self.oracle_properties == "look-alike" else self.properties_key

    def _first_yaw(self, tensordict: TensorDictBase, B: int) -> torch.Tensor:
        """``[B]``: the object's yaw in the query's first frame (``object_pose_key[:, 0, 2]``)."""
        return self._get(tensordict, self.object_pose_key, (B, None, 3), "B, T, 3", pixels=False)[:, 0, 2]

    def true_properties(self, tensordict: TensorDictBase, dim: int, key: NestedKey | None = None) -> torch.Tensor:
        """The batch's ``key`` (default ``properties_key``) ``[B, dim]``, turned into the image frame when
        ``oracle_frame="image"``."""
        props = self._get(tensordict, self.properties_key if key is None else key, (None, dim), "B, P", pixels=False)
        if self.oracle_frame == "object":
            return props
        yaw = self._first_yaw(tensordict, props.shape[0])
        cos, sin = torch.cos(yaw), torch.sin(yaw)
        x, y = props[:, 0], props[:, 1]
        turned = torch.stack([cos * x - sin * y, sin * x + cos * y], dim=-1)
        return torch.cat([turned, props[:, 2:]], dim=-1)
