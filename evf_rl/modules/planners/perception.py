"""What visual MPC reads from a camera frame alone: the object's pixel mask (:func:`object_mask`), its
centroid (:func:`mask_centroid`), and push starts ray-cast on the mask (:class:`MaskPushStart`), in
place of the simulator's pose and ray cast."""

from __future__ import annotations

import math

import torch

from evf_rl.envs.pushing import CONTACT_GAP, PUSHER_RADIUS, VIEW_SIZE
from evf_rl.utils.pixels import grow_mask, table_deviation

__all__ = ["MaskPushStart", "mask_centroid", "object_mask", "table_deviation"]


def object_mask(pixels: torch.Tensor, pusher_mask: torch.Tensor | None = None, *, threshold: float = 0.08,
                pusher_margin: int = 1) -> torch.Tensor:
    """Pixels that show the object: where the frame differs from the table (:func:`table_deviation`),
    outside the pusher.

    Args:
        pixels: ``[..., 3, H, W]`` uint8, or float in [0, 1].
        pusher_mask: ``[..., 1, H, W]`` bool, True on the robot's pusher (its own, known position).
        threshold: largest per-channel difference to the table colour that still counts as table.
        pusher_margin: pixels by which the pusher mask is grown before it is removed.

    Returns:
        bool ``[..., 1, H, W]``.

    Examples:
        >>> frame = torch.full((3, 8, 8), 0.5)
        >>> frame[:, 3:5, 2:4] = 0.9
        >>> int(object_mask(frame).sum())
        4
    """
    try:
        mask = table_deviation(pixels) > threshold
    except ValueError as err:
        raise ValueError(f"object_mask: {err}") from None
    if pusher_mask is not None:
        mask = mask & ~grow_mask(pusher_mask, pusher_margin)
    return mask


def _pixel_centres(size: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """World ``x`` of each column and ``y`` of each row (metres; rows run from +y down)."""
    px = VIEW_SIZE / size
    centres = (torch.arange(size, device=device, dtype=torch.float32) + 0.5) * px - VIEW_SIZE / 2
    return centres, -centres


def mask_centroid(mask: torch.Tensor) -> torch.Tensor:
    """Centroid ``(x, y)`` in metres of a bool mask ``[1, H, W]`` of the top-down view.

    Raises:
        ValueError: the mask is empty (no object in view).
    """
    m = mask.reshape(mask.shape[-2], mask.shape[-1]).float()
    total = m.sum()
    if float(total) == 0:
        raise ValueError("mask_centroid: the object mask is empty (is the object in view?)")
    xs, ys = _pixel_centres(m.shape[-1], m.device)
    return torch.stack([(m.sum(0) * xs).sum() / total, (m.sum(1) * ys).sum() / total])


class MaskPushStart:
    """A ``start_fn`` for :class:`VideoModelEnv` that ray-casts push starts on object masks.

    For a push along ``u`` with lateral offset ``o`` (metres, + left), rays parallel to ``u`` across
    the pusher disc's width, shifted ``o`` from the line through the mask's centroid, march in from
    beyond the object; the disc's centre starts ``CONTACT_GAP`` before its first contact with a mask
    pixel. As in the simulator's push primitive, the offset is clipped to the object's radius (from
    the mask) and shrunk toward 0 until the centre ray hits. Call :meth:`observe` with each new mask.

    A batch of ``B`` masks (one per env) plans ``B`` envs at once: the ``n`` pushes of a call are then
    ``B`` equal groups in env order (a ``[B, N]`` batch flattened, as
    :class:`~evf_rl.envs.VideoModelEnv` flattens it), group ``b`` cast on mask ``b``.

    Args:
        rays: rays across the pusher width.
        shrink_steps: offsets tried from ``o`` down to 0.
        step_px: march step in pixels.
    """

    def __init__(self, *, rays: int = 5, shrink_steps: int = 11, step_px: float = 0.25) -> None:
        self.rays, self.shrink_steps, self.step_px = rays, shrink_steps, step_px
        self.mask: torch.Tensor | None = None  # [B, H, W]
        self.centre: torch.Tensor | None = None  # [B, 2] (or [2] for one mask)
        self.radius: torch.Tensor | float = 0.0  # [B] (or a float for one mask)

    def observe(self, mask: torch.Tensor) -> torch.Tensor:
        """Sets the object mask(s), ``[1, H, W]`` or ``[B, 1, H, W]``, and returns the centroid(s) ``(x, y)``
        in metres, ``[2]`` or ``[B, 2]``.

        Raises:
            ValueError: an empty mask (no object in view).
        """
        single = mask.ndim == 3
        masks = mask.reshape(-1, mask.shape[-2], mask.shape[-1]).bool()
        centres = torch.stack([mask_centroid(m[None]) for m in masks])  # [B, 2]
        xs, ys = _pixel_centres(masks.shape[-1], masks.device)
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        d = torch.hypot(xx - centres[:, 0, None, None], yy - centres[:, 1, None, None])
        radius = torch.where(masks, d, torch.zeros_like(d)).flatten(1).amax(-1) + 0.5 * VIEW_SIZE / masks.shape[-1]
        self.mask = masks
        self.centre = centres[0] if single else centres
        self.radius = float(radius[0]) if single else radius
        return self.centre

    def __call__(self, direction: torch.Tensor, offset: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
        if self.mask is None:
            raise RuntimeError("MaskPushStart: call observe(mask) before planning")
        dev, n, B = direction.device, direction.shape[0], self.mask.shape[0]
        if n % B:
            raise ValueError(f"MaskPushStart: {n} pushes cannot be split into the {B} observed masks' groups")
        env = torch.arange(n, device=dev) // (n // B)  # [n]: the mask of each push
        mask, S = self.mask.to(dev), self.mask.shape[-1]
        c = self.centre.to(dev).reshape(B, 2)[env]  # [n, 2]
        radius = torch.as_tensor(self.radius, device=dev, dtype=direction.dtype).reshape(-1).expand(B)[env]  # [n]
        px = VIEW_SIZE / S
        u = torch.stack([torch.cos(direction), torch.sin(direction)], -1)  # [n, 2]
        perp = torch.stack([-u[:, 1], u[:, 0]], -1)
        reach = radius + PUSHER_RADIUS + 0.02  # [n]
        offset = torch.maximum(torch.minimum(offset, radius), -radius)
        scales = torch.linspace(1.0, 0.0, self.shrink_steps, device=dev)  # [K]
        lateral = torch.linspace(-PUSHER_RADIUS, PUSHER_RADIUS, self.rays, device=dev)  # [R]
        s = torch.arange(0.0, 2 * float(reach.max()), self.step_px * px, device=dev)  # [L] distance marched
        # ray origins [n, K, R, 2]: beyond the object, shifted by the (shrunk) offset and the ray's lateral
        shift = offset[:, None, None] * scales[None, :, None] + lateral[None, None, :]
        origin = (c - reach[:, None] * u)[:, None, None] + shift[..., None] * perp[:, None, None]
        points = origin[..., None, :] + s[:, None] * u[:, None, None, None]  # [n, K, R, L, 2]
        col = ((points[..., 0] + VIEW_SIZE / 2) / px).floor().long()
        row = ((VIEW_SIZE / 2 - points[..., 1]) / px).floor().long()
        inside = (col >= 0) & (col < S) & (row >= 0) & (row < S) & (s < 2 * reach[:, None, None, None])
        hit = mask[env[:, None, None, None], row.clamp(0, S - 1), col.clamp(0, S - 1)] & inside  # [n, K, R, L]
        any_hit = hit.any(-1)  # [n, K, R]
        first = torch.where(any_hit, hit.float().argmax(-1), torch.full_like(any_hit, len(s) - 1, dtype=torch.long))
        dist = s[first]  # [n, K, R] distance of the first mask pixel along each ray
        # a disc of radius r touches a point at lateral l when its centre is sqrt(r^2 - l^2) before it
        contact = dist - torch.sqrt((PUSHER_RADIUS**2 - lateral**2).clamp_min(0.0))
        contact = torch.where(any_hit, contact, torch.full_like(contact, math.inf)).amin(-1)  # [n, K]
        centre_hit = any_hit[..., self.rays // 2]  # [n, K] (rays is odd: the middle one is the centre ray)
        k = torch.where(centre_hit.any(-1), centre_hit.float().argmax(-1), torch.full((n,), self.shrink_steps - 1,
                                                                                        device=dev, dtype=torch.long))
        along = contact.gather(1, k[:, None])[:, 0] - CONTACT_GAP
        along = torch.where(torch.isfinite(along), along, reach - radius)
        o = offset * scales[k]
        return c - reach[:, None] * u + o[:, None] * perp + along[:, None] * u
