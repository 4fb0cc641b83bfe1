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

Optional motion weighting (``motion_weight = w > 0``): the per-pixel reconstruction error of frame
t+1 is multiplied by ``1 + w · moving``, where ``moving`` marks the pixels whose ground truth changes
between frames t and t+1 (max over channels of ``|I_{t+1} - I_t| > 0.02`` in [0, 1] units) and, when
the batch holds a pusher mask, that the pusher does not cover at frame t+1. The term stays a mean
over all pixels (the weights are not renormalised), so ``w = 0`` is exactly the plain loss.

Optional twin-difference term (``twin_weight = w_t > 0``, for batches of look-alike twins pushed
alike, ``EpisodicDataset(pair_twins=True)``): for each pair ``(i, j)`` of the batch's
``"twin_index"``, ``w_t · mean |(x̂_i - x̂_j) - (x_i - x_j)|`` over the predicted frames and pixels. The
twins' clips start alike, so their true difference is what the hidden properties do; the term
pays the generator for drawing that difference, which a model can only do through its context.

Reference: EVF paper §Variational Auto-encoders Over Sets (Eq. objective) and §Stochastic Lower
Bound; SAVP ``generator_loss_fn`` for the normalisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import LossModule

__all__ = ["MOTION_THRESHOLD", "SetELBOLoss", "gaussian_kl_standard"]

MOTION_THRESHOLD = 0.02
"""A pixel "moves" from frame t to t+1 when max over channels of ``|I_{t+1} - I_t|`` exceeds this (in [0, 1])."""


def gaussian_kl_standard(loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``KL(N(loc, scale²) ‖ N(0, I))`` summed over the last dim.

    Examples:
        >>> gaussian_kl_standard(torch.zeros(2, 3), torch.ones(2, 3))
        tensor([0., 0.])
    """
    var = scale.pow(2)
    return 0.5 * (var + loc.pow(2) - 1.0 - torch.log(var)).sum(-1)


class SetELBOLoss(LossModule):
    """Negative set-level ELBO per predicted frame: reconstruction + β·KL_z + γ/(|D|·(T-1))·KL_c.

    Normalisation convention: every term is "per predicted frame" of the query clip (see the
    module docstring): the reconstruction is a per-pixel mean over the ``T-1`` predicted frames,
    KL(z) is averaged over the ``T-1`` steps, and KL(c), which the clip pays once, is divided by
    ``|D|`` and by ``T-1``. All three are then averaged over the batch.

    ``forward`` runs ``world_model.observe`` on a shallow copy of the batch (so one reparameterised
    c per batch item and one posterior z per step are drawn *inside* forward, whatever TorchRL's
    exploration type: ``deterministic_sampling_mode`` is set to ``ExplorationType.RANDOM`` and the
    world model ``rsample``s itself), then reads the outputs under ``tensor_keys``. The default keys
    are copied from the world model's key arguments, so remapping them there is enough;
    :meth:`set_keys` overrides them.

    Step counter: the loss holds a persistent int64 buffer ``step_count`` (saved in ``state_dict``)
    that the training loop sets with :meth:`set_step` (it is not incremented automatically). It
    drives the linear β warm-up, ``β(step) = β · clip((step - beta_warmup_start) / beta_warmup_steps,
    0, 1)`` (no warm-up with ``beta_warmup_steps=0``; SAVP: 50k → 100k), and is passed to
    ``observe(..., step=...)`` for the generator's scheduled sampling, if the model has it.

    Args:
        world_model: an :class:`~evf_rl.modules.EVFWorldModel` (anything with ``observe(td, step=)``
            or a TensorDict module writing the same keys).
        beta: weight of the z-KL (SAVP/EVF Omnipush: 1e-3).
        gamma: weight of the context KL before the 1/|D| rescaling (not given in the paper; γ = β).
        beta_warmup_steps: length of the linear β ramp (0: none).
        beta_warmup_start: step at which the ramp starts.
        reconstruction: ``"l1"`` (SAVP) or ``"l2"``, both per-pixel means.
        motion_weight: ``w`` of the motion-weighted reconstruction: each pixel's error is multiplied
            by ``1 + w`` where the ground truth moves (``max_c |I_{t+1} - I_t| > 0.02``) outside the
            pusher mask of frame t+1 (when ``pusher_mask`` is in the batch), by 1 elsewhere; still a
            mean over all pixels. 0 (default): the plain reconstruction.
        property_weight: teacher-student option (Rapid Motor Adaptation): weight of
            ``loss_property``, the MSE between the model's ``property_pred`` (a head on c) and the true
            hidden properties ``property_target``; needs a model built with ``property_dim > 0``.
            0 (default): off.
        twin_weight: weight of ``loss_twin``, the twin-difference term of the module docstring;
            needs the batch's ``twin_index`` (``EpisodicDataset(pair_twins=True)``). 0 (default): off.
        free_nats: free bits on KL(z): ``loss_kl_z = β · mean_t max(KL_t, free_nats)``, so each predicted
            frame's posterior may carry ``free_nats`` nats unpaid (``kl_z_raw`` stays the plain KL).
            0 (default): the plain KL.

    Returns (forward):
        TensorDict with ``loss_reconstruction``, ``loss_kl_z``, ``loss_kl_context`` (exactly 0 for
        SAVP), ``loss_property`` and ``property_mse`` (only with ``property_weight > 0``), ``loss_twin`` (only with
        ``twin_weight > 0``) and detached diagnostics ``psnr`` (posterior reconstruction, max 1), ``kl_z_raw``,
        ``kl_context_raw``, ``beta`` (the current β).

    Keys (``_AcceptedKeys``): ``pixels``, ``pred_pixels``, ``z_loc``, ``z_scale``, ``context_loc``,
    ``context_scale``, ``dataset_size`` (``[B]``, read only when the model has a context and γ > 0),
    ``pusher_mask`` (``[B, T, 1, H, W]`` bool, optional, read only with ``motion_weight > 0``),
    ``property_pred`` / ``property_target`` (read only with ``property_weight > 0``), ``twin_index``
    (``[B]`` int64, read only with ``twin_weight > 0``).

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
        >>> float(out["loss_kl_context"])
        0.0

    Reference: EVF §Variational Auto-encoders Over Sets, §Stochastic Lower Bound.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss.

        Attributes:
            pixels: ground-truth query frames ``[B, T, C, H, W]`` (uint8 or float in [0, 1]).
            pred_pixels: predictions of frames 1..T-1 ``[B, T-1, C, H, W]``.
            z_loc, z_scale: posterior over z ``[B, T-1, Dz]``.
            context_loc, context_scale: E_φ(c | S) ``[B, Dc]`` (absent for SAVP).
            dataset_size: ``|D|`` per batch item ``[B]``.
            pusher_mask: pixels covered by the pusher ``[B, T, 1, H, W]`` bool (optional; only the
                motion-weighted reconstruction reads it, to leave the robot's own motion unweighted).
            property_pred, property_target: the teacher head's regression of the true hidden
                properties from c and its target ``[B, P]`` (read only with ``property_weight > 0``).
            twin_index: the batch index of each item's twin clip ``[B]`` (read only with ``twin_weight > 0``).
        """

        pixels: NestedKey = ("query", "pixels")
        pred_pixels: NestedKey = ("query", "pred_pixels")
        z_loc: NestedKey = ("query", "z_loc")
        z_scale: NestedKey = ("query", "z_scale")
        context_loc: NestedKey = ("context", "loc")
        context_scale: NestedKey = ("context", "scale")
        dataset_size: NestedKey = "dataset_size"
        pusher_mask: NestedKey = ("query", "pusher_mask")
        property_pred: NestedKey = ("context", "property_pred")
        property_target: NestedKey = ("context", "property_target")
        twin_index: NestedKey = "twin_index"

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
        motion_weight: float = 0.0,
        property_weight: float = 0.0,
        twin_weight: float = 0.0,
        free_nats: float = 0.0,
    ) -> None:
        super().__init__()
        if free_nats < 0:
            raise ValueError(f"free_nats must be >= 0, got {free_nats}")
        self.free_nats = float(free_nats)
        if property_weight < 0 or twin_weight < 0:
            raise ValueError(f"property_weight and twin_weight must be >= 0, got {property_weight}, {twin_weight}")
        self.twin_weight = float(twin_weight)
        if property_weight > 0 and getattr(world_model, "property_head", None) is None:
            raise ValueError("property_weight > 0 needs a world model built with property_dim > 0 (a teacher head)")
        self.property_weight = float(property_weight)
        if reconstruction not in ("l1", "l2"):
            raise ValueError(f"reconstruction: expected 'l1' or 'l2', got {reconstruction!r}")
        if beta < 0 or gamma < 0 or beta_warmup_steps < 0 or motion_weight < 0:
            raise ValueError(f"beta, gamma, beta_warmup_steps, motion_weight must be >= 0, got {beta}, {gamma}, "
                             f"{beta_warmup_steps}, {motion_weight}")
        self.world_model = world_model
        self.reconstruction = reconstruction
        self.motion_weight = float(motion_weight)
        self.beta_warmup_steps, self.beta_warmup_start = int(beta_warmup_steps), int(beta_warmup_start)
        self.register_coeff_buffer("beta", beta)
        self.register_coeff_buffer("gamma", gamma)
        self.register_buffer("step_count", torch.zeros((), dtype=torch.int64))
        # TorchRL runs LossModule.forward under this exploration type; the ELBO must sample.
        self.deterministic_sampling_mode = ExplorationType.RANDOM
        wm_keys = {k: getattr(world_model, a) for k, a in self._WM_KEY_ATTRS.items() if hasattr(world_model, a)}
        if wm_keys:
            self.set_keys(**wm_keys)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        """The batch keys the loss reads: the world model's inputs, plus ``dataset_size`` for KL(c).

        ``pusher_mask`` is added with ``motion_weight > 0`` (read when present), and the teacher
        head's target (``properties_key``) with ``property_weight > 0``.
        """
        keys = list(getattr(self.world_model, "in_keys", [self.tensor_keys.pixels]))
        if getattr(self.world_model, "context_is_inferred", False):
            keys.append(self.tensor_keys.dataset_size)
        if self.motion_weight > 0:
            keys.append(self.tensor_keys.pusher_mask)
        if self.property_weight > 0:
            keys.append(getattr(self.world_model, "properties_key", "object_properties"))
        if self.twin_weight > 0:
            keys.append(self.tensor_keys.twin_index)
        return list(dict.fromkeys(keys))

    @property
    def out_keys(self) -> list[str]:
        """The entries of the returned TensorDict; training sums those that start with ``loss_``."""
        keys = ["loss_reconstruction", "loss_kl_z", "loss_kl_context", "psnr", "kl_z_raw", "kl_context_raw", "beta"]
        return ((["loss_property", "property_mse"] if self.property_weight > 0 else [])
                + (["loss_twin"] if self.twin_weight > 0 else []) + keys)

    def set_step(self, step: int) -> None:
        """Set the training step that drives the β warm-up and scheduled sampling."""
        self.step_count.fill_(int(step))

    def current_beta(self) -> torch.Tensor:
        """β at the current ``step_count`` (after the warm-up)."""
        if self.beta_warmup_steps == 0:
            return self.beta
        frac = (self.step_count.float() - self.beta_warmup_start) / self.beta_warmup_steps
        return self.beta * frac.clamp(0.0, 1.0)

    def _read(self, td: TensorDictBase, name: str) -> torch.Tensor:
        key = getattr(self.tensor_keys, name)
        if key not in td.keys(include_nested=True):
            raise ValueError(f"SetELBOLoss: key {key!r} ({name}) missing after the world model ran")
        return td.get(key)

    def motion_mask(self, td: TensorDictBase, frames: torch.Tensor) -> torch.Tensor:
        """``moving`` of the predicted frames 1..T-1, ``[B, T-1, 1, H, W]`` bool (see the class docstring).

        Args:
            td: the batch; its ``pusher_mask`` key, when present, removes the pixels the pusher covers
                at frame t+1.
            frames: ground truth frames 0..T-1 in [0, 1], ``[B, T, C, H, W]``.
        """
        moving = (frames[:, 1:] - frames[:, :-1]).abs().amax(dim=2, keepdim=True) > MOTION_THRESHOLD
        key = self.tensor_keys.pusher_mask
        if key in td.keys(include_nested=True):
            mask = td.get(key)
            B, T, _, H, W = frames.shape
            if mask.dim() != 5 or mask.shape[0] != B or mask.shape[1] < T or tuple(mask.shape[2:]) != (1, H, W):
                raise ValueError(f"SetELBOLoss: {key!r}: expected shape [{B}, {T}, 1, {H}, {W}] bool, "
                                 f"got {list(mask.shape)}")
            moving = moving & ~mask[:, 1:T].bool()
        return moving

    def twin_difference(self, td: TensorDictBase, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``mean |(x̂_i - x̂_j) - (x_i - x_j)|`` over the batch's twin pairs ``(i, j)``, frames and pixels.

        Args:
            td: the batch, holding ``twin_index`` ``[B]`` (each item's twin's batch index).
            pred, target: predicted and true frames 1..T-1, ``[B, T-1, C, H, W]``.

        Raises:
            ValueError: ``twin_index`` is missing, not ``[B]``, or does not pair the items (out of
                range, or i's twin's twin is not i: e.g. a paired batch split into micro-batches).
        """
        key = self.tensor_keys.twin_index
        if key not in td.keys(include_nested=True):
            raise ValueError(f"SetELBOLoss: twin_weight > 0 needs the batch's {key!r}, written by "
                             f"EpisodicDataset(pair_twins=True)")
        twin = td.get(key).to(torch.int64)
        b = pred.shape[0]
        items = torch.arange(b, device=twin.device)
        paired = twin >= 0  # -1: an item without its twin in the batch
        if twin.shape != (b,) or bool((twin >= b).any()) or not torch.equal(twin[twin[paired]], items[paired]):
            raise ValueError(f"SetELBOLoss: {key!r} must pair the {b} items of the batch (i's twin's twin is i), "
                             f"got {twin.tolist()}; a paired batch cannot be split into micro-batches")
        first = items[paired & (items < twin)]
        if len(first) == 0:
            raise ValueError(f"SetELBOLoss: {key!r} pairs no items of the batch: twin_weight > 0 needs batches of "
                             f"twins pushed alike")
        partner = twin[first].to(pred.device)
        first = first.to(pred.device)
        return ((pred[first] - pred[partner]) - (target[first] - target[partner])).abs().mean()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute the loss terms for a batch ``[B]`` (see the class docstring)."""
        td = tensordict.copy()  # shallow: the model's outputs do not leak into the caller's batch
        observe = getattr(self.world_model, "observe", None)
        td = observe(td, step=int(self.step_count)) if observe is not None else self.world_model(td)

        pixels = self._read(td, "pixels")
        target = pixels.float().div(255.0) if pixels.dtype == torch.uint8 else pixels
        pred = self._read(td, "pred_pixels")
        B, T1, C, H, W = pred.shape
        frames = target[:, : T1 + 1]  # frames 0..T-1
        target = frames[:, 1:]  # frames 1..T-1
        err = pred - target
        per_pixel = err.abs() if self.reconstruction == "l1" else err.pow(2)
        if self.motion_weight > 0:  # [B, T-1, 1, H, W] broadcast over channels; still a mean over all pixels
            weight = 1.0 + self.motion_weight * self.motion_mask(td, frames).to(per_pixel.dtype)
            per_pixel = per_pixel * weight
        rec = per_pixel.mean()

        kl_z_t = gaussian_kl_standard(self._read(td, "z_loc"), self._read(td, "z_scale"))  # [B, T-1]
        kl_z = kl_z_t.mean()  # over (b, t)
        # free bits: a frame's KL costs nothing below free_nats (its gradient is 0 there)
        kl_z_paid = kl_z_t.clamp_min(self.free_nats).mean() if self.free_nats > 0 else kl_z
        beta = self.current_beta()

        context_dim = getattr(self.world_model, "context_dim", None)
        has_context = context_dim > 0 if context_dim is not None else self.tensor_keys.context_loc in td.keys(True)
        # an oracle context is given, not inferred: it has no posterior and so no KL(c)
        has_context = has_context and getattr(self.world_model, "context_is_inferred", True)
        if has_context:  # a model with a context must write it: a missing key raises, never a silent 0
            kl_c = gaussian_kl_standard(self._read(td, "context_loc"), self._read(td, "context_scale"))  # [B]
            if float(self.gamma) > 0:
                size = self._read(td, "dataset_size").to(kl_c.dtype).reshape(B)
                if (size <= 0).any():
                    raise ValueError(f"{self.tensor_keys.dataset_size!r}: expected positive |D|, got {size.tolist()}")
                loss_kl_c = (self.gamma * kl_c / (size * T1)).mean()  # per predicted frame, like rec and KL(z)
            else:
                loss_kl_c = (self.gamma * kl_c / T1).mean()
            kl_c_raw = kl_c.mean()
        else:  # SAVP: no context, the term is exactly zero
            loss_kl_c = torch.zeros((), device=pred.device, dtype=pred.dtype)
            kl_c_raw = loss_kl_c

        extra = {}
        if self.property_weight > 0:  # teacher-student: c must predict the true hidden properties
            regression = (self._read(td, "property_pred") - self._read(td, "property_target")).pow(2).mean()
            extra = {"loss_property": self.property_weight * regression, "property_mse": regression.detach()}

        if self.twin_weight > 0:
            extra["loss_twin"] = self.twin_weight * self.twin_difference(td, pred, target)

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
