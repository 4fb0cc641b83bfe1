"""The set-level ELBO of EVF as a TorchRL ``LossModule``.

Dimension legend: ``B`` batch, ``T`` query time, ``C, H, W`` image, ``Dz`` latent dim, ``Dc`` context dim.

Per batch item (one query video τ of an object's dataset D, support set S ⊂ D), the negative ELBO of
the clip is a sum over its ``T-1`` predicted frames plus one context term per clip. Every term is
normalised **per predicted frame**, i.e. the clip objective is divided by ``T-1``:

``loss = rec(τ) + β(step) · Σ_t KL(q_ψ(z_t) ‖ N(0, I)) / (T-1) + γ / (|D|·(T-1)) · KL(E_φ(c|S) ‖ N(0, I))``

with the SAVP normalisation of the per-frame terms: the reconstruction is a per-pixel mean (L1 by
default) over the T-1 predicted frames, the z-KL is summed over latent dims and averaged over
(t, b); the context KL is summed over dims, divided by ``|D|`` (``"dataset_size"``; the paper's
stochastic lower bound rescales it by 1/|D| because only S is encoded) and by the ``T-1`` predicted
frames of the query clip, then averaged over b. So γ weighs KL(c) against one predicted frame's
reconstruction exactly as β weighs KL(z_t), and γ keeps the paper's meaning whatever the clip length.

Optional terms plug in (:mod:`evf_rl.objectives.terms`): a pixel weight of the reconstruction
(:class:`~evf_rl.objectives.terms.MotionWeight`) and added terms (:class:`~evf_rl.objectives.terms.TwinDifference`,
:class:`~evf_rl.objectives.terms.PropertyRegression`). Free bits on KL(z) (``free_nats``) pay each
frame's KL only above that many nats.

The forward pass has no host synchronisation (no ``.item()``, ``int()`` or ``bool()`` of a tensor
with the default terms), so ``torch.compile(loss)`` captures it whole; the step counter advances
itself in training mode.

Reference: EVF paper §Variational Auto-encoders Over Sets (Eq. objective) and §Stochastic Lower
Bound; SAVP ``generator_loss_fn`` for the normalisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import LossModule

from evf_rl.objectives.terms import LossTerm, MotionWeight

__all__ = ["SetELBOLoss", "gaussian_kl_standard"]


def gaussian_kl_standard(loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``KL(N(loc, scale²) ‖ N(0, I))`` summed over the last dim.

    Examples:
        >>> gaussian_kl_standard(torch.zeros(2, 3), torch.ones(2, 3))
        tensor([0., 0.])
    """
    var = scale.pow(2)
    return 0.5 * (var + loc.pow(2) - 1.0 - torch.log(var)).sum(-1)


class SetELBOLoss(LossModule):
    """Negative set-level ELBO per predicted frame: reconstruction + β·KL_z + γ/(|D|·(T-1))·KL_c (+ terms).

    Normalisation convention: every term is "per predicted frame" of the query clip (see the
    module docstring): the reconstruction is a per-pixel mean over the ``T-1`` predicted frames,
    KL(z) is averaged over the ``T-1`` steps, and KL(c), which the clip pays once, is divided by
    ``|D|`` and by ``T-1``. All three are then averaged over the batch.

    ``forward`` runs ``world_model.observe`` on a shallow copy of the batch (so one reparameterised
    c per batch item and one posterior z per step are drawn *inside* forward: TorchRL runs a loss
    under ``deterministic_sampling_mode``, set here to ``ExplorationType.RANDOM``), then reads the
    outputs under ``tensor_keys``. The default keys are copied from the world model's key
    arguments; :meth:`set_keys` sets them on the loss and, for the keys the two share, on the model.

    Step counter: a persistent int64 buffer ``step_count`` (saved in ``state_dict``) that each
    forward in training mode (``loss.train()``, the default) advances by one after reading it, so the
    β warm-up moves under any trainer; :meth:`set_step` overrides it (the training loop sets it each
    step, which keeps micro-batches and resumes exact). It drives the linear warm-up
    ``β(step) = β · clip((step - beta_warmup_start) / beta_warmup_steps, 0, 1)`` (no warm-up with
    ``beta_warmup_steps=0``; SAVP: 50k → 100k) and the generator's scheduled sampling, if it has it.

    Args:
        world_model: an :class:`~evf_rl.modules.EVFWorldModel` (anything with ``observe(td, step=)``
            or a TensorDict module writing the same keys).
        beta: weight of the z-KL (SAVP/EVF Omnipush: 1e-3).
        gamma: weight of the context KL before the 1/|D| rescaling (not given in the paper; γ = β).
        beta_warmup_steps: length of the linear β ramp (0: none).
        beta_warmup_start: step at which the ramp starts.
        reconstruction: ``"l1"`` (SAVP) or ``"l2"``, both per-pixel means.
        free_nats: free bits on KL(z): ``loss_kl_z = β · mean_t max(KL_t, free_nats)``, so each predicted
            frame's posterior may carry ``free_nats`` nats unpaid (``kl_z_raw`` stays the plain KL).
            0 (default): the plain KL.
        pixel_weight: a module ``(td, frames [B, T, C, H, W]) -> [B, T-1, 1|C, H, W]`` multiplying the
            per-pixel error (e.g. :class:`~evf_rl.objectives.terms.MotionWeight`); None: uniform.
        terms: added terms (:class:`~evf_rl.objectives.terms.LossTerm`), each returning named scalars.

    Returns (forward):
        TensorDict with ``loss_reconstruction``, ``loss_kl_z``, ``loss_kl_context`` (exactly 0 for a model
        whose c has no posterior), each term's entries, and detached diagnostics ``psnr`` (posterior
        reconstruction, max 1), ``kl_z_raw`` (nats per frame), ``kl_context_raw``, ``beta`` (the current β).

    Keys (``_AcceptedKeys``): ``pixels``, ``pred_pixels``, ``z_loc``, ``z_scale``, ``context_loc``,
    ``context_scale``, ``dataset_size`` (``[B]``, read only when c has a posterior and γ > 0).

    Examples:
        >>> from tensordict import TensorDict
        >>> from evf_rl.modules import make_world_model
        >>> wm = make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2)
        >>> loss = SetELBOLoss(wm, beta=1e-3)
        >>> td = TensorDict({"query": {"pixels": torch.rand(2, 4, 3, 16, 16), "action": torch.rand(2, 4, 4)}},
        ...                 batch_size=[2])
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_kl_context', 'loss_kl_z', 'loss_reconstruction']
        >>> float(out["loss_kl_context"]), int(loss.step_count)
        (0.0, 1)

    Reference: EVF §Variational Auto-encoders Over Sets, §Stochastic Lower Bound.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss.

        Attributes:
            pixels: ground-truth query frames ``[B, T, C, H, W]`` (uint8 or float in [0, 1]).
            pred_pixels: predictions of frames 1..T-1 ``[B, T-1, C, H, W]``.
            z_loc, z_scale: posterior over z ``[B, T-1, Dz]``.
            context_loc, context_scale: E_φ(c | S) ``[B, Dc]`` (absent for SAVP and the oracle).
            dataset_size: ``|D|`` per batch item ``[B]``.
        """

        pixels: NestedKey = ("query", "pixels")
        pred_pixels: NestedKey = ("query", "pred_pixels")
        z_loc: NestedKey = ("query", "z_loc")
        z_scale: NestedKey = ("query", "z_scale")
        context_loc: NestedKey = ("context", "loc")
        context_scale: NestedKey = ("context", "scale")
        dataset_size: NestedKey = "dataset_size"

    default_keys = _AcceptedKeys
    _WM_KEY_ATTRS = {
        "pixels": "pixels_key", "pred_pixels": "pred_pixels_key", "z_loc": "z_loc_key", "z_scale": "z_scale_key",
        "context_loc": "context_loc_key", "context_scale": "context_scale_key",
    }  # fmt: skip

    def __init__(
        self,
        world_model,
        *,
        beta: float = 1e-3,
        gamma: float = 1e-3,
        beta_warmup_steps: int = 0,
        beta_warmup_start: int = 0,
        reconstruction: Literal["l1", "l2"] = "l1",
        free_nats: float = 0.0,
        pixel_weight: MotionWeight | None = None,
        terms: Sequence[LossTerm] = (),
    ) -> None:
        super().__init__()
        if reconstruction not in ("l1", "l2"):
            raise ValueError(f"reconstruction: expected 'l1' or 'l2', got {reconstruction!r}")
        if beta < 0 or gamma < 0 or beta_warmup_steps < 0 or free_nats < 0:
            raise ValueError(f"beta, gamma, beta_warmup_steps, free_nats must be >= 0, got {beta}, {gamma}, "
                             f"{beta_warmup_steps}, {free_nats}")
        self.world_model = world_model
        self.reconstruction, self.free_nats = reconstruction, float(free_nats)
        self.beta_warmup_steps, self.beta_warmup_start = int(beta_warmup_steps), int(beta_warmup_start)
        self.register_coeff_buffer("beta", beta)
        self.register_coeff_buffer("gamma", gamma)
        self._gamma_positive = gamma > 0  # a Python bool: forward branches without reading the buffer
        self.register_buffer("step_count", torch.zeros((), dtype=torch.int64))
        self.pixel_weight = pixel_weight
        self.terms = nn.ModuleList(terms)
        # TorchRL runs LossModule.forward under this exploration type; the ELBO must sample.
        self.deterministic_sampling_mode = ExplorationType.RANDOM
        wm_keys = {k: getattr(world_model, a) for k, a in self._WM_KEY_ATTRS.items() if hasattr(world_model, a)}
        if wm_keys:
            super().set_keys(**wm_keys)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def set_keys(self, **kwargs) -> None:
        """Set the loss's keys; those the world model shares (pixels, predictions, posteriors) are set on
        the model too (``world_model.set_keys``), so that both read and write the same entries.

        Raises:
            ValueError: a name that is not an accepted key (TorchRL's message).
        """
        super().set_keys(**kwargs)
        shared = {self._WM_KEY_ATTRS[k]: v for k, v in kwargs.items() if k in self._WM_KEY_ATTRS}
        if shared and hasattr(self.world_model, "set_keys"):
            self.world_model.set_keys(**shared)

    @property
    def in_keys(self) -> list[NestedKey]:
        """The batch keys the loss reads: the world model's inputs, ``dataset_size`` for KL(c), the terms'."""
        keys = list(getattr(self.world_model, "in_keys", [self.tensor_keys.pixels]))
        if getattr(self.world_model, "context_is_inferred", False):
            keys.append(self.tensor_keys.dataset_size)
        for plug in [self.pixel_weight, *self.terms]:
            if plug is not None:
                keys += [k for k in plug.in_keys if k not in getattr(self.world_model, "out_keys", [])]
        return list(dict.fromkeys(keys))

    @property
    def out_keys(self) -> list[str]:
        """The entries of the returned TensorDict; training sums those that start with ``loss_``."""
        keys = ["loss_reconstruction", "loss_kl_z", "loss_kl_context", "psnr", "kl_z_raw", "kl_context_raw", "beta"]
        return [k for term in self.terms for k in term.out_keys] + keys

    def set_step(self, step: int) -> None:
        """Set the training step that drives the β warm-up and scheduled sampling (an override)."""
        self.step_count.fill_(int(step))

    def current_beta(self) -> torch.Tensor:
        """β at the current ``step_count`` (after the warm-up)."""
        if self.beta_warmup_steps == 0:
            return self.beta
        frac = (self.step_count.float() - self.beta_warmup_start) / self.beta_warmup_steps
        return self.beta * frac.clamp(0.0, 1.0)

    def _read(self, td: TensorDictBase, name: str) -> torch.Tensor:
        key = getattr(self.tensor_keys, name)
        value = td.get(key, None)
        if value is None:
            raise ValueError(f"SetELBOLoss: key {key!r} ({name}) missing after the world model ran")
        return value

    def _context_kl(self, td: TensorDictBase, B: int, T1: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss_kl_context, kl_context_raw)``: γ/(|D|·(T-1))·KL(c), or exact zeros without a posterior."""
        context_dim = getattr(self.world_model, "context_dim", None)
        has_context = context_dim > 0 if context_dim is not None else self.tensor_keys.context_loc in td.keys(True)
        # a given context (the oracle's) has no posterior, and so no KL(c)
        if not (has_context and getattr(self.world_model, "context_is_inferred", True)):
            zero = torch.zeros((), device=like.device, dtype=like.dtype)
            return zero, zero
        kl_c = gaussian_kl_standard(self._read(td, "context_loc"), self._read(td, "context_scale"))  # [B]
        if self._gamma_positive:
            size = self._read(td, "dataset_size").to(kl_c.dtype).reshape(B)
            torch._assert_async((size > 0).all(), f"{self.tensor_keys.dataset_size!r}: expected positive |D|")
            return (self.gamma * kl_c / (size * T1)).mean(), kl_c.mean()
        return (self.gamma * kl_c / T1).mean(), kl_c.mean()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute the loss terms for a batch ``[B]`` (see the class docstring)."""
        td = tensordict.copy()  # shallow: the model's outputs do not leak into the caller's batch
        observe = getattr(self.world_model, "observe", None)
        step = self.step_count.clone()
        td = observe(td, step=step) if observe is not None else self.world_model(td)
        beta = self.current_beta()
        if self.training:
            self.step_count.add_(1)

        pixels = self._read(td, "pixels")
        target = pixels.float().div(255.0) if pixels.dtype == torch.uint8 else pixels
        pred = self._read(td, "pred_pixels")
        B, T1, C, H, W = pred.shape
        frames = target[:, : T1 + 1]  # frames 0..T-1
        target = frames[:, 1:]  # frames 1..T-1
        err = pred - target
        per_pixel = err.abs() if self.reconstruction == "l1" else err.pow(2)
        if self.pixel_weight is not None:  # broadcast over channels; still a mean over all pixels
            per_pixel = per_pixel * self.pixel_weight(td, frames)
        rec = per_pixel.mean()

        kl_z_t = gaussian_kl_standard(self._read(td, "z_loc"), self._read(td, "z_scale"))  # [B, T-1]
        kl_z = kl_z_t.mean()  # over (b, t)
        # free bits: a frame's KL costs nothing below free_nats (its gradient is 0 there)
        kl_z_paid = kl_z_t.clamp_min(self.free_nats).mean() if self.free_nats > 0 else kl_z
        loss_kl_c, kl_c_raw = self._context_kl(td, B, T1, pred)

        extra: dict[str, torch.Tensor] = {}
        for term in self.terms:
            extra.update(term(td, pred, target))
        with torch.no_grad():
            mse = err.pow(2).mean(dim=(-3, -2, -1)).clamp_min(1e-10)  # [B, T-1]
            psnr = (-10.0 * torch.log10(mse)).mean()
        return TensorDict(
            {
                **extra,
                "loss_reconstruction": rec,
                "loss_kl_z": beta * kl_z_paid,
                "loss_kl_context": loss_kl_c,
                "psnr": psnr,
                "kl_z_raw": kl_z.detach(),
                "kl_context_raw": kl_c_raw.detach(),
                "beta": beta.detach().clone(),
            },
            batch_size=[],
        )
