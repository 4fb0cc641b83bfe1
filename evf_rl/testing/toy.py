"""Small model-based envs and a toy video world model, for tests and docs (like TorchRL's mocking envs).

* :class:`QuadraticToyEnv`: ``state += scale * action``, ``reward = -||state - target||²``: a
  planner's known optimum (first action ``target - state`` when reachable, clamped otherwise).
* :class:`ToyVideoWorldModel`: a tiny convolutional recurrent video predictor that implements the
  world model's step-wise planning API (``state_shapes``, ``initial_state``, ``imagine_step``,
  ``encode_context`` and the ``action_dim/image_size/z_dim/context_dim``
  attributes), so :class:`~evf_rl.envs.video_model_env.VideoModelEnv` and the planners can be
  tested and benchmarked without a trained model.

Dimension legend: ``N`` batch (all leading dims flattened), ``D`` toy state dims, ``A`` action dims,
``F`` hidden channels, ``H, W`` image size, ``Dz`` latent dims, ``Dc`` context dims.

Reference: EVF paper §Real World Pushing (visual MPC).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

__all__ = ["QuadraticToyEnv", "ToyVideoPredictor", "ToyVideoWorldModel"]


class _QuadraticDynamics(nn.Module):
    def __init__(self, target: torch.Tensor, action_scale: float):
        super().__init__()
        self.register_buffer("target", target)
        self.action_scale = action_scale

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        next_state = state + self.action_scale * action
        reward = -((next_state - self.target) ** 2).sum(-1, keepdim=True)
        return next_state, reward


class QuadraticToyEnv(ModelBasedEnvBase):
    """A model-based env with a known optimum: ``s' = s + scale * a``, ``r = -||s' - target||²``.

    ``batch_size=()`` and not batch-locked, so it accepts any leading batch (what planners feed).

    Args:
        target: the goal state ``[D]`` (its length sets ``D``).
        action_scale: step size per unit action.
        low: lower action bound.
        high: upper action bound.
        observation_key: key of the state.
        action_key: key of the action.
        reward_key: key of the reward.
        device: the env device.

    Examples:
        >>> env = QuadraticToyEnv(target=[0.5, -0.25])
        >>> td = env.reset()
        >>> td["action"] = torch.tensor([0.5, -0.25])
        >>> env.step(td)["next", "reward"]
        tensor([-0.])

    Used by the tests and docs to check that CEM finds the optimum of a known quadratic.
    """

    def __init__(
        self,
        *,
        target: Sequence[float] | torch.Tensor = (0.5, -0.25),
        action_scale: float = 1.0,
        low: float = -1.0,
        high: float = 1.0,
        observation_key: NestedKey = "state",
        action_key: NestedKey = "action",
        reward_key: NestedKey = "reward",
        device: torch.device | str = "cpu",
    ):
        target = torch.as_tensor(target, dtype=torch.float32).reshape(-1)
        module = TensorDictModule(
            _QuadraticDynamics(target, action_scale),
            in_keys=[observation_key, action_key],
            out_keys=[observation_key, reward_key],
        )
        super().__init__(module, device=device)
        dim = target.numel()
        self.observation_key = observation_key
        self.observation_spec = Composite({observation_key: Unbounded((dim,), device=device)})
        self.full_action_spec = Composite({action_key: Bounded(low, high, (dim,), device=device)})
        self.full_reward_spec = Composite({reward_key: Unbounded((1,), device=device)})

    @property
    def target(self) -> torch.Tensor:
        """The goal state ``[D]``."""
        return self.world_model.module.target

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and self.observation_key in tensordict.keys(True, True):
            return tensordict.select(self.observation_key).copy()
        batch_size = tensordict.batch_size if tensordict is not None else self.batch_size
        return self.observation_spec.zero(batch_size)


class ToyVideoPredictor(nn.Module):
    """A tiny recurrent conv predictor with the step API of the world model's predictor.

    ``h' = tanh(conv([x, x_0]) + W [a, z, c] + conv(h))`` at half resolution, ``c' = c + h'``
    (a second recurrent tensor, so that state handling is exercised), and
    ``x' = clamp(x + residual_scale * tanh(deconv(h')), 0, 1)``. With ``residual_scale=0`` the
    prediction is exactly the input frame (useful for reward checks).

    Args:
        image_size: ``H = W`` (even).
        action_dim: ``A``.
        z_dim: ``Dz``.
        context_dim: ``Dc`` (0: no context, SAVP-style).
        hidden: ``F``.
        residual_scale: scale of the predicted frame change.

    Examples:
        >>> p = ToyVideoPredictor(image_size=16, action_dim=4, z_dim=2, context_dim=3, hidden=4)
        >>> state = p.initial_state(2, device="cpu", dtype=torch.float32)
        >>> x = torch.rand(2, 3, 16, 16)
        >>> y, state = p.step(x, x, torch.zeros(2, 4), torch.zeros(2, 2), torch.zeros(2, 3), state)
        >>> y.shape, sorted(state)
        (torch.Size([2, 3, 16, 16]), ['c', 'h'])

    """

    def __init__(
        self,
        *,
        image_size: int,
        action_dim: int,
        z_dim: int,
        context_dim: int,
        hidden: int = 8,
        residual_scale: float = 0.2,
    ):
        super().__init__()
        if image_size % 2:
            raise ValueError(f"image_size must be even, got {image_size}.")
        self.image_size = image_size
        self.hidden = hidden
        self.context_dim = context_dim
        self.residual_scale = residual_scale
        self.enc = nn.Conv2d(6, hidden, 3, stride=2, padding=1)
        self.rec = nn.Conv2d(hidden, hidden, 3, padding=1)
        self.cond = nn.Linear(action_dim + z_dim + context_dim, hidden)
        self.dec = nn.ConvTranspose2d(hidden, 3, 4, stride=2, padding=1)

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shapes of the recurrent tensors."""
        s = self.image_size // 2
        return {"h": (self.hidden, s, s), "c": (self.hidden, s, s)}

    def initial_state(self, batch_size: int, *, device, dtype) -> dict[str, torch.Tensor]:
        """Zero recurrent state for ``batch_size`` samples."""
        return {k: torch.zeros(batch_size, *v, device=device, dtype=dtype) for k, v in self.state_shapes().items()}

    def step(
        self,
        frame: torch.Tensor,
        first_frame: torch.Tensor,
        action: torch.Tensor,
        z: torch.Tensor,
        context: torch.Tensor | None,
        state: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One frame: ``frame [N,3,H,W]`` and ``action [N,A]`` -> ``(next frame [N,3,H,W], state)``."""
        cond = [action, z] if context is None else [action, z, context]
        emb = self.cond(torch.cat(cond, dim=-1))[..., None, None]
        h = torch.tanh(self.enc(torch.cat([frame, first_frame], dim=1)) + emb + self.rec(state["h"]))
        c = state["c"] + h
        pred = (frame + self.residual_scale * torch.tanh(self.dec(h))).clamp(0.0, 1.0)
        return pred, {"h": h, "c": c}


class ToyVideoWorldModel(nn.Module):
    """A toy world model exposing the planning API of the EVF/SAVP world model.

    Args:
        image_size: ``H = W``.
        action_dim: ``A`` (4 for the per-frame pushing action).
        z_dim: ``Dz``.
        context_dim: ``Dc`` (0 mimics SAVP: no context).
        hidden: hidden channels of the predictor.
        residual_scale: see :class:`ToyVideoPredictor`.
        context_frames: conditioning frames used at reset.

    Examples:
        >>> wm = ToyVideoWorldModel(image_size=16, context_dim=3, hidden=4)
        >>> loc, scale = wm.encode_context(torch.rand(2, 3, 4, 3, 16, 16))
        >>> loc.shape
        torch.Size([2, 3])

    """

    def __init__(
        self,
        *,
        image_size: int = 16,
        action_dim: int = 4,
        z_dim: int = 2,
        context_dim: int = 3,
        hidden: int = 8,
        residual_scale: float = 0.2,
        context_frames: int = 2,
    ):
        super().__init__()
        self.image_size = image_size
        self.action_dim = action_dim
        self.z_dim = z_dim
        self.context_dim = context_dim
        self.context_frames = context_frames
        self.predictor = ToyVideoPredictor(
            image_size=image_size,
            action_dim=action_dim,
            z_dim=z_dim,
            context_dim=context_dim,
            hidden=hidden,
            residual_scale=residual_scale,
        )
        self.post = nn.Linear(3 + context_dim, z_dim)
        self.ctx = nn.Linear(3, max(context_dim, 1))

    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shapes of the recurrent state."""
        return self.predictor.state_shapes()

    def posterior_z(
        self, prev_frame: torch.Tensor, frame: torch.Tensor, context: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``q(z | x_{t-1}, x_t, c)``: ``(loc, scale)``, each ``[N, Dz]``."""
        feat = (frame - prev_frame).mean(dim=(-2, -1))
        if context is not None:
            feat = torch.cat([feat, context], dim=-1)
        loc = self.post(feat)
        return loc, torch.ones_like(loc)

    def initial_state(self, context_pixels: torch.Tensor, context_action: torch.Tensor,
                      context: torch.Tensor | None = None, *,
                      generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Teacher forcing over the context frames ``[n, Tc, 3, H, W]`` with the posterior's mean z."""
        n, Tc = context_pixels.shape[:2]
        state = self.predictor.initial_state(n, device=context_pixels.device, dtype=context_pixels.dtype)
        for t in range(Tc - 1):
            z, _ = self.posterior_z(context_pixels[:, t], context_pixels[:, t + 1], context)
            _, state = self.predictor.step(context_pixels[:, t], context_pixels[:, 0], context_action[:, t], z,
                                           context, state)
        return state

    def imagine_step(self, frame: torch.Tensor, first_frame: torch.Tensor, action: torch.Tensor,
                     context: torch.Tensor | None, state: dict[str, torch.Tensor], *,
                     generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One imagined frame with z = 0 (the prior's mean)."""
        z = frame.new_zeros(frame.shape[0], self.z_dim)
        return self.predictor.step(frame, first_frame, action, z, context, state)

    def encode_context(
        self, support_pixels: torch.Tensor, support_action: torch.Tensor | None = None,
        query_pixels: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Support videos ``[B,M,T_s,3,H,W]`` -> context ``(loc, scale)``, each ``[B, Dc]``."""
        if self.context_dim == 0:
            raise RuntimeError("this world model has no context (context_dim=0).")
        x = support_pixels.float()
        if support_pixels.dtype == torch.uint8:
            x = x / 255.0
        loc = self.ctx(x.mean(dim=(1, 2, -2, -1)))
        return loc, torch.ones_like(loc)
