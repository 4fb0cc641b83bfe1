"""A world model's parts as TensorDict modules with declared keys, to compose with
``tensordict.nn.TensorDictSequential``, to swap by key, or to drive one step at a time.

Dimension legend: ``*b`` any batch dims, ``C, H, W`` image, ``A`` action dim, ``Dz`` latent dim,
``Dc`` context dim.

* :class:`Posterior`: q_ψ(z_t | I_{t-1}, I_t, c) of one transition (training, and the context
  transitions before imagination);
* :class:`Prior`: p(z_t) = N(0, I) (imagination);
* :class:`GeneratorStep`: one step of g_θ, the current frame and recurrent state to the next frame;
* the context sources of :mod:`evf_rl.modules.context` (E_φ(c | S), the oracle);
* :class:`ContextualPredictor`: the whole imagination of a world model given a c already in the
  tensordict (e.g. written by a context source in front of it).

Sampling follows TorchRL's exploration type (:func:`~evf_rl.modules.sampling.explores`): ``RANDOM`` (or
none set) draws reparameterised samples, ``MODE`` / ``MEAN`` / ``DETERMINISTIC`` take the mean.
:class:`~evf_rl.modules.EVFWorldModel` is built from these parts and calls their cores directly in its
time loops, so that no TensorDict is built per step.

Reference: EVF paper §Method (Overview) and §Model Architectures.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from evf_rl.modules.inputs import as_key
from evf_rl.modules.sampling import gaussian_draw
from evf_rl.modules.video_predictor import VideoPredictor
from evf_rl.utils.pixels import to_float_pixels

__all__ = ["ContextualPredictor", "GeneratorStep", "Posterior", "Prior"]


class Posterior(TensorDictModuleBase):
    """q_ψ(z_t | I_{t-1}, I_t, a_{t-1}?, c) of one transition as a TensorDict module.

    Args:
        frame_encoder: the core, :class:`~evf_rl.modules.FrameEncoder` (or a module with its call).
        action: whether the posterior reads the action (SAVP's does; the paper's q_ψ does not).
        prev_pixels_key, pixels_key, action_key, context_key: inputs ``[*b, C, H, W]`` (uint8 or
            float), ``[*b, A]``, ``[*b, Dc]`` (read only when the encoder takes a context).
        loc_key, scale_key, sample_key: outputs ``[*b, Dz]``.
    """

    def __init__(
        self,
        frame_encoder: nn.Module,
        *,
        action: bool = False,
        prev_pixels_key: NestedKey = "prev_pixels",
        pixels_key: NestedKey = "pixels",
        action_key: NestedKey = "action",
        context_key: NestedKey = ("context", "sample"),
        loc_key: NestedKey = "z_loc",
        scale_key: NestedKey = "z_scale",
        sample_key: NestedKey = "z",
    ) -> None:
        super().__init__()
        self.frame_encoder, self.action = frame_encoder, bool(action)
        self.keys = {name: as_key(k) for name, k in dict(
            prev_pixels=prev_pixels_key, pixels=pixels_key, action=action_key, context=context_key, loc=loc_key,
            scale=scale_key, sample=sample_key).items()}
        k = self.keys
        self.in_keys = [k["prev_pixels"], k["pixels"]] + ([k["action"]] if self.action else []) + (
            [k["context"]] if getattr(frame_encoder, "context_dim", 0) > 0 else [])
        self.out_keys = [k["loc"], k["scale"], k["sample"]]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.keys
        context = tensordict.get(k["context"]) if k["context"] in self.in_keys else None
        action = tensordict.get(k["action"]) if self.action else None
        loc, scale = self.frame_encoder(to_float_pixels(tensordict.get(k["prev_pixels"])),
                                        to_float_pixels(tensordict.get(k["pixels"])), action, context)
        tensordict.set(k["loc"], loc)
        tensordict.set(k["scale"], scale)
        tensordict.set(k["sample"], gaussian_draw(loc, scale))
        return tensordict


class Prior(TensorDictModuleBase):
    """p(z_t) = N(0, I) as a TensorDict module: writes its loc, scale and a draw ``[*b, Dz]``.

    Args:
        z_dim: ``Dz``.
        reference_key: an input whose leading dims (the tensordict's batch dims) and device the
            output takes (e.g. the current frame).
        loc_key, scale_key, sample_key: outputs.

    Examples:
        >>> td = Prior(2)(TensorDict({"pixels": torch.zeros(4, 3, 8, 8)}, batch_size=[4]))
        >>> td["z"].shape, bool((td["z_scale"] == 1).all())
        (torch.Size([4, 2]), True)
    """

    def __init__(self, z_dim: int, *, reference_key: NestedKey = "pixels", loc_key: NestedKey = "z_loc",
                 scale_key: NestedKey = "z_scale", sample_key: NestedKey = "z") -> None:
        super().__init__()
        self.z_dim = int(z_dim)
        self.reference_key = as_key(reference_key)
        self.loc_key, self.scale_key, self.sample_key = as_key(loc_key), as_key(scale_key), as_key(sample_key)
        self.in_keys = [self.reference_key]
        self.out_keys = [self.loc_key, self.scale_key, self.sample_key]

    def draw(self, batch_shape: tuple[int, ...], *, like: torch.Tensor,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """A prior z ``[*batch_shape, Dz]`` (zeros, the prior mean, when not exploring)."""
        loc = torch.zeros(*batch_shape, self.z_dim, device=like.device, dtype=like.dtype)
        return gaussian_draw(loc, torch.ones_like(loc), generator=generator)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        ref = tensordict.get(self.reference_key)
        bs = tuple(tensordict.batch_size)
        dtype = ref.dtype if ref.dtype.is_floating_point else torch.get_default_dtype()
        loc = torch.zeros(*bs, self.z_dim, device=ref.device, dtype=dtype)
        tensordict.set(self.loc_key, loc)
        tensordict.set(self.scale_key, torch.ones_like(loc))
        tensordict.set(self.sample_key, gaussian_draw(loc, torch.ones_like(loc)))
        return tensordict


class GeneratorStep(TensorDictModuleBase):
    """One step of the generator g_θ as a TensorDict module: ``I_t`` and the state to ``I_{t+1}``.

    Args:
        predictor: the core, :class:`~evf_rl.modules.VideoPredictor`.
        pixels_key, first_pixels_key, action_key, z_key, context_key: inputs ``[*b, C, H, W]`` (uint8
            or float), ``[*b, C, H, W]``, ``[*b, A]``, ``[*b, Dz]``, ``[*b, Dc]`` (only with ``Dc > 0``).
        state_key: the recurrent state, a sub-tensordict with one entry per
            ``predictor.state_shapes()`` name (zeros when absent: the first step), updated in place.
        next_pixels_key: output ``[*b, C, H, W]`` float in [0, 1].
    """

    def __init__(
        self,
        predictor: VideoPredictor,
        *,
        pixels_key: NestedKey = "pixels",
        first_pixels_key: NestedKey = "first_pixels",
        action_key: NestedKey = "action",
        z_key: NestedKey = "z",
        context_key: NestedKey = ("context", "sample"),
        state_key: NestedKey = "predictor_state",
        next_pixels_key: NestedKey = "next_pixels",
    ) -> None:
        super().__init__()
        self.predictor = predictor
        self.keys = {name: as_key(k) for name, k in dict(
            pixels=pixels_key, first_pixels=first_pixels_key, action=action_key, z=z_key, context=context_key,
            state=state_key, next_pixels=next_pixels_key).items()}
        k = self.keys
        names = list(predictor.state_shapes())
        state = [(k["state"], n) if isinstance(k["state"], str) else (*k["state"], n) for n in names]
        self.in_keys = [k["pixels"], k["first_pixels"], k["action"], k["z"]] + (
            [k["context"]] if predictor.context_dim > 0 else [])
        self.out_keys = [k["next_pixels"], *state]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.keys
        frame = to_float_pixels(tensordict.get(k["pixels"]))
        state_td = tensordict.get(k["state"], None)
        bs = tuple(tensordict.batch_size)
        state = (self.predictor.initial_state(bs, device=frame.device, dtype=frame.dtype) if state_td is None
                 else {n: state_td.get(n) for n in self.predictor.state_shapes()})
        context = tensordict.get(k["context"]) if self.predictor.context_dim > 0 else None
        pred, state = self.predictor.step(frame, to_float_pixels(tensordict.get(k["first_pixels"])),
                                          tensordict.get(k["action"]), tensordict.get(k["z"]), context, state)
        tensordict.set(k["next_pixels"], pred)
        tensordict.set(k["state"], TensorDict(state, batch_size=bs, device=frame.device))
        return tensordict


class ContextualPredictor(TensorDictModuleBase):
    """A world model's imagination given a c already in the tensordict (module docstring).

    ``TensorDictSequential(wm.context_source, ContextualPredictor(wm, num_samples=N))`` is
    ``wm.imagine(td, num_samples=N)`` with one c per item; any module that writes the world model's
    ``context_sample_key`` ``[B, Dc]`` (a user's encoder, a stored c) can stand in front of it.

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
