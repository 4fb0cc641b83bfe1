"""A push action in the model's frames: where the pusher starts (:func:`circle_push_start`, or the
simulator's ray cast through :func:`physics_push_start_fn`) and the per-frame actions that carry it
through one push (:func:`push_frame_actions`), as the dataset records them."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from evf_rl.envs.pushing import FRAME_DT, FRAMES_PER_PUSH, PUSH_SPEED, VIEW_SIZE

__all__ = ["PUSH_TRAVEL", "StartFn", "circle_push_start", "physics_push_start_fn", "push_frame_actions"]

# pusher travel of one push in the data: PUSH_DISTANCE + CONTACT_GAP over FRAMES_PER_PUSH - 1 intervals
PUSH_TRAVEL = PUSH_SPEED * FRAME_DT * (FRAMES_PER_PUSH - 1)

StartFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def push_frame_actions(
    start_xy: torch.Tensor,
    direction: torch.Tensor,
    *,
    frames: int = FRAMES_PER_PUSH,
    push_distance: float = PUSH_TRAVEL,
    view_size: float = VIEW_SIZE,
) -> torch.Tensor:
    """Per-frame 4-d actions of one push (batched torch version of the data's push actions).

    The first action teleports the pusher to ``start_xy`` (velocity 0); the next ``frames - 1``
    move it by ``push_distance / (frames - 1)`` along ``direction`` with unit velocity.

    Args:
        start_xy: push start ``[n, 2]`` in metres.
        direction: push direction ``[n]`` in radians (0 is +x, counter-clockwise).
        frames: per-frame actions per push (``FRAMES_PER_PUSH``).
        push_distance: pusher travel in metres (the data's ``PUSH_DISTANCE + CONTACT_GAP``).
        view_size: metres covered by the view (positions are normalised by ``view_size / 2``).

    Returns:
        ``[n, frames, 4]`` actions ``[px/(V/2), py/(V/2), vx/v, vy/v]``, clamped to ``[-1, 1]``.

    Examples:
        >>> a = push_frame_actions(torch.zeros(1, 2), torch.zeros(1), frames=12, push_distance=0.055)
        >>> a.shape, a[0, 0].tolist(), a[0, -1, 2:].tolist()
        (torch.Size([1, 12, 4]), [0.0, 0.0, 0.0, 0.0], [1.0, 0.0])

    """
    half = view_size / 2.0
    u = torch.stack([torch.cos(direction), torch.sin(direction)], dim=-1)  # [n, 2]
    steps = torch.arange(1, frames, device=start_xy.device, dtype=start_xy.dtype)  # [K-1]
    pos = start_xy[:, None] + (push_distance / max(frames - 1, 1)) * steps[None, :, None] * u[:, None]
    push = torch.cat([pos / half, u[:, None].expand_as(pos)], dim=-1)  # [n, K-1, 4]
    teleport = torch.cat([start_xy / half, torch.zeros_like(start_xy)], dim=-1)[:, None]  # [n, 1, 4]
    return torch.cat([teleport, push], dim=1).clamp(-1.0, 1.0)


def circle_push_start(
    direction: torch.Tensor, offset: torch.Tensor, centre: torch.Tensor, *, radius: float = 0.07
) -> torch.Tensor:
    """Push start on a circle around ``centre``: ``centre - radius * u + offset * u_perp``.

    Args:
        direction: ``[n]`` radians (the push moves along ``u = (cos, sin)``).
        offset: ``[n]`` metres, sideways along ``u_perp = (-sin, cos)``.
        centre: ``[n, 2]`` metres (e.g. the object position).
        radius: metres from the centre (beyond the object's reach).

    Returns:
        ``[n, 2]`` start positions in metres.
    """
    u = torch.stack([torch.cos(direction), torch.sin(direction)], dim=-1)
    u_perp = torch.stack([-u[..., 1], u[..., 0]], dim=-1)
    return centre - radius * u + offset[..., None] * u_perp


def physics_push_start_fn(physics: Any, *, fallback_radius: float = 0.07) -> StartFn:
    """A ``start_fn`` that ray-casts push starts in a simulator (``physics.push_start``).

    The ray cast sees the object where the simulator has it now, so the starts are exact for the
    first push of a plan; where a ray misses, :func:`circle_push_start` is used instead.

    Args:
        physics: a :class:`~evf_rl.envs.pushing.PushingPhysics` (``push_start(direction, offset)``).
        fallback_radius: radius of the fallback circle start.

    Returns:
        ``start_fn(direction [n], offset [n], centre [n, 2]) -> [n, 2]``.
    """

    def start_fn(direction: torch.Tensor, offset: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
        out = circle_push_start(direction, offset, centre, radius=fallback_radius)
        for i, (d, o) in enumerate(zip(direction.tolist(), offset.tolist())):
            start = physics.push_start(d, o)
            if start is not None:
                out[i] = torch.as_tensor(start[:2], dtype=out.dtype, device=out.device)
        return out

    return start_fn
