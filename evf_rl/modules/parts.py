"""A world model's two halves as TensorDict modules with declared keys, to compose with
``tensordict.nn.TensorDictSequential`` or to swap by key.

* :class:`ContextEncoder`: E_φ(c | S) — the support set (and, with ``context_query``, the query's
  context frames) to ``context_loc_key`` / ``context_scale_key``, and the mean c to
  ``context_sample_key``.
* :class:`ContextualPredictor`: the generator with prior z's given a c — the query's context
  frames, its actions and ``context_sample_key`` to ``pred_pixels_key`` (``[B, N, T-1, ...]``).

``TensorDictSequential(ContextEncoder(wm), ContextualPredictor(wm, num_samples=N))`` is
``wm.imagine(td, num_samples=N)`` with c at its mean; any module that writes ``context_sample_key``
(a user's encoder, a stored c, the oracle's properties) can stand in front of the predictor.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["ContextEncoder", "ContextualPredictor"]


class ContextEncoder(TensorDictModuleBase):
    """E_φ(c | S) of an EVF world model as a TensorDict module (module docstring).

    Args:
        world_model: an EVF :class:`~evf_rl.modules.EVFWorldModel` (one with an experience encoder).

    Raises:
        ValueError: the model has no experience encoder (SAVP, the oracle).
    """

    def __init__(self, world_model: torch.nn.Module) -> None:
        super().__init__()
        if getattr(world_model, "experience_encoder", None) is None:
            raise ValueError(f"ContextEncoder: a {getattr(world_model, 'kind', '?')} model has no experience encoder")
        self.world_model = world_model
        wm = world_model
        self.in_keys = [wm.support_pixels_key] + ([wm.support_action_key] if wm.support_action else []) + (
            [wm.pixels_key] if wm.context_query else [])
        self.out_keys = [wm.context_loc_key, wm.context_scale_key, wm.context_sample_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        wm = self.world_model
        support = tensordict.get(wm.support_pixels_key)
        action = tensordict.get(wm.support_action_key) if wm.support_action else None
        query = tensordict.get(wm.pixels_key)[:, : wm.context_frames] if wm.context_query else None
        loc, scale = wm.encode_context(support, action, query)
        tensordict.set(wm.context_loc_key, loc)
        tensordict.set(wm.context_scale_key, scale)
        tensordict.set(wm.context_sample_key, loc)
        return tensordict


class ContextualPredictor(TensorDictModuleBase):
    """The generator of a world model given c, with prior z's (module docstring).

    Args:
        world_model: an :class:`~evf_rl.modules.EVFWorldModel` with ``context_dim > 0``.
        num_samples: ``N`` samples per batch item (None: one, without the sample dim).
        generator: random generator of the z draws.
    """

    def __init__(self, world_model: torch.nn.Module, *, num_samples: int | None = None,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        if world_model.context_dim == 0:
            raise ValueError("ContextualPredictor: a SAVP model (context_dim=0) takes no c; call imagine() on it")
        self.world_model, self.num_samples, self.generator = world_model, num_samples, generator
        wm = world_model
        self.in_keys = [wm.pixels_key, wm.action_key, wm.context_sample_key]
        self.out_keys = [wm.pred_pixels_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        wm = self.world_model
        context = tensordict.get(wm.context_sample_key)
        return wm.imagine(tensordict, num_samples=self.num_samples, context=context, generator=self.generator)
