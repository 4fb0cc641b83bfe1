"""The planner's objectives: how near a (predicted) frame is to the goal image.

Each reward has the signature ``reward(pred, goal, pusher_mask, goal_mask=None) -> [..., 1]`` (0 at
best, higher is better) and is what :class:`~evf_rl.envs.video_model_env.VideoModelEnv` and
:class:`~evf_rl.envs.simulator_model_env.SimulatorModelEnv` score the last frame of a push with:

* ``"pixel"`` (:func:`masked_l2_reward`, the default): the paper's pixel-wise L2 to the goal with
  the robot's pusher masked out.
* ``"moments"`` (:func:`object_moments_reward`): the distance between the object's position and
  orientation in the frame and in the goal, both read from the image moments of each frame's
  deviation from the table colour. Fading or blurring the object evenly does not change it, so a
  planner cannot lower it by choosing pushes that the model draws fainter, which lowers the pixel
  L2 while the object and the goal do not overlap. It departs from the paper's objective.

:func:`resolve_reward` turns a name (or any callable with the signature above) into the function.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from evf_rl.envs.scene import VIEW_SIZE
from evf_rl.utils.pixels import grow_mask, table_deviation

__all__ = ["REWARDS", "RewardFn", "masked_l2_reward", "object_moments_reward", "resolve_reward"]

RewardFn = Callable[..., torch.Tensor]


def masked_l2_reward(
    pred: torch.Tensor, goal: torch.Tensor, pusher_mask: torch.Tensor, goal_mask: torch.Tensor | None = None
) -> torch.Tensor:
    """``-sum((pred - goal)² over pixels outside the pusher) / (C H W)``, shape ``[..., 1]``.

    Args:
        pred: predicted frame ``[..., C, H, W]`` in [0, 1].
        goal: goal image ``[..., C, H, W]`` in [0, 1].
        pusher_mask: ``[..., 1, H, W]`` bool, True on the pusher (excluded).
        goal_mask: ``[..., 1, H, W]`` bool, True where the goal counts (e.g. not on the pusher in the
            goal image); ``None``: everywhere.

    Returns:
        The reward ``[..., 1]`` (0 at best). The denominator is fixed, so a masked pixel adds 0.

    Examples:
        >>> pred, goal = torch.zeros(3, 4, 4), torch.zeros(3, 4, 4)
        >>> goal[:, 0, 0] = 1.0
        >>> mask = torch.zeros(1, 4, 4, dtype=torch.bool)
        >>> masked_l2_reward(pred, goal, mask).item(), masked_l2_reward(pred, goal, ~mask).item()
        (-0.0625, -0.0)

    Reference: EVF §Real World Pushing ("pixel-wise l2 loss, with the robot arm masked").
    """
    valid = ~pusher_mask
    if goal_mask is not None:
        valid = valid & goal_mask
    C, H, W = pred.shape[-3:]
    err = ((pred - goal) ** 2 * valid).flatten(-3).sum(-1, keepdim=True)
    return -err / (C * H * W)


def _moments(weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Total weight ``[...]``, centroid ``[..., 2]`` (x, y in metres) and the anisotropic part of the
    second central moments ``[..., 2]`` (``[(Sxx - Syy) / 2, Sxy]``, m²) and their trace ``[...]``."""
    H, W = weight.shape[-2:]
    w = weight.reshape(*weight.shape[:-3], H, W)
    px = VIEW_SIZE / W
    xs = (torch.arange(W, device=w.device, dtype=w.dtype) + 0.5) * px - VIEW_SIZE / 2
    ys = VIEW_SIZE / 2 - (torch.arange(H, device=w.device, dtype=w.dtype) + 0.5) * px
    cols, rows = w.sum(-2), w.sum(-1)  # [..., W], [..., H]
    total = cols.sum(-1)
    norm = total.clamp_min(1e-12)
    mx = (cols * xs).sum(-1) / norm
    my = (rows * ys).sum(-1) / norm
    dx = xs - mx[..., None]  # [..., W]
    dy = ys - my[..., None]  # [..., H]
    sxx = (cols * dx**2).sum(-1) / norm
    syy = (rows * dy**2).sum(-1) / norm
    sxy = (w * dy[..., :, None] * dx[..., None, :]).sum((-2, -1)) / norm
    return total, torch.stack([mx, my], -1), torch.stack([(sxx - syy) / 2, sxy], -1), sxx + syy


def object_moments_reward(
    pred: torch.Tensor,
    goal: torch.Tensor,
    pusher_mask: torch.Tensor,
    goal_mask: torch.Tensor | None = None,
    *,
    floor: float = 0.04,
    pusher_margin: int = 1,
) -> torch.Tensor:
    """``-(|m_pred - m_goal|² + |a_pred - a_goal|² / tr(Σ_goal))`` in m², shape ``[..., 1]``.

    Each frame's object weight is its per-pixel deviation from the table colour
    (:func:`~evf_rl.utils.pixels.table_deviation`) above ``floor``, outside the pusher (grown by
    ``pusher_margin`` pixels) and, with ``goal_mask``, where the goal counts; the same pixels count in
    both frames. ``m`` is the weight's centroid (metres), ``Σ`` its covariance and ``a = [(Σxx - Σyy) /
    2, Σxy]`` the part of ``Σ`` that turns with the object (an isotropic blur leaves it unchanged): a
    rotation by θ turns ``a`` by 2θ. Divided by the goal's ``tr(Σ)``, the orientation term is in m²
    too: for an 8 × 4 cm box a quarter turn counts as a 1.5 cm offset of the centroid.

    Scaling the object's deviation evenly (a fainter or a brighter object) changes neither term, so
    the reward does not favour an object drawn faint. A frame without object weight (the object
    vanished or left the view) gets ``-VIEW_SIZE²``, worse than any object in view.

    Args:
        pred: predicted frame ``[..., 3, H, W]`` in [0, 1].
        goal: goal image ``[..., 3, H, W]`` in [0, 1].
        pusher_mask: ``[..., 1, H, W]`` bool, True on the pusher of ``pred`` (excluded).
        goal_mask: ``[..., 1, H, W]`` bool, True where the goal counts; ``None``: everywhere.
        floor: deviation from the table colour below which a pixel is table (model noise).
        pusher_margin: pixels by which the pusher mask grows (the drawn pusher's blurred rim).

    Examples:
        >>> goal = torch.full((3, 16, 16), 0.5)
        >>> goal[:, 4:8, 4:8] = 0.9
        >>> pred = torch.full((3, 16, 16), 0.5)
        >>> pred[:, 4:8, 6:10] = 0.6  # two pixels to the right, and faint
        >>> no_pusher = torch.zeros(1, 16, 16, dtype=torch.bool)
        >>> round((-object_moments_reward(pred, goal, no_pusher).item()) ** 0.5 / (0.30 / 16), 3)  # pixels
        2.0
    """
    if pred.shape[-3] != 3 or goal.shape[-3:] != pred.shape[-3:]:
        raise ValueError(f"object_moments_reward: pred and goal must be [..., 3, H, W] of one size, "
                         f"got {list(pred.shape)} and {list(goal.shape)}")
    valid = ~grow_mask(pusher_mask, pusher_margin)
    if goal_mask is not None:
        valid = valid & goal_mask.bool()
    wp = (table_deviation(pred) - floor).clamp_min(0) * valid
    wg = (table_deviation(goal) - floor).clamp_min(0) * valid
    tp, mp, ap, _ = _moments(wp)
    tg, mg, ag, trace = _moments(wg)
    px2 = (VIEW_SIZE / pred.shape[-1]) ** 2
    cost = ((mp - mg) ** 2).sum(-1) + ((ap - ag) ** 2).sum(-1) / trace.clamp_min(px2)
    missing = (tp <= 0) | (tg <= 0)
    cost = torch.where(missing, torch.full_like(cost, VIEW_SIZE**2), cost)
    return -cost[..., None]


REWARDS: dict[str, RewardFn] = {"pixel": masked_l2_reward, "moments": object_moments_reward}
"""The planner objectives by name (``evf-rl plan --cost``)."""


def resolve_reward(reward: str | RewardFn) -> RewardFn:
    """The reward function of a name in :data:`REWARDS`, or ``reward`` itself when it is callable."""
    if callable(reward):
        return reward
    if reward not in REWARDS:
        raise ValueError(f"unknown planner cost {reward!r}; expected one of {sorted(REWARDS)} or a callable "
                         f"reward(pred, goal, pusher_mask, goal_mask) -> [..., 1]")
    return REWARDS[reward]
