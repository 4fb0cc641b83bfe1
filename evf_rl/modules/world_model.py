"""The EVF world model: experience encoder E_φ, frame encoder q_ψ and generator g_θ over TensorDicts.

Dimension legend: ``B`` batch, ``N`` samples per batch item, ``M`` support videos, ``T`` query time,
``T_s`` support time, ``C`` channels, ``H = W = S`` image size, ``A`` action dim, ``Dz``, ``Dc``.

``context_dim = 0`` is the SAVP baseline: the same generator without a context input and without
an experience encoder. ``context_source="oracle"`` (``make_world_model("oracle", ...)``) is the upper
bound of any context: c is the object's true normalised hidden properties, read from the batch
(``"object_properties"``, written by :class:`~evf_rl.data.EpisodicDataset`), not inferred from the
support set. With ``oracle_frame="image"`` (default) its first two entries, the centre-of-mass
offset in the object frame, are turned by the yaw of the query's first frame into the image frame:
that is the form in which the generator can use it (in the object frame it barely can).

Reference: EVF paper §Method (Overview; Variational Auto-encoders Over Sets; Stochastic Lower Bound)
and §Model Architectures; SAVP for the prior/posterior use of z at test time.
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

from evf_rl.modules.encoders import ExperienceEncoder, FrameEncoder
from evf_rl.modules.tracking import TrackingExperienceEncoder
from evf_rl.modules.video_predictor import VideoPredictor
from evf_rl.modules.world_model_inputs import WorldModelInputs, check_options
from evf_rl.utils.pixels import to_float_pixels

__all__ = ["EVFWorldModel"]


def _as_key(key: Any) -> NestedKey:
    return tuple(key) if isinstance(key, list) else key  # JSON round trips turn tuples into lists


def _experience_encoder(choice: str | nn.Module, *, conv_channels: tuple[int, ...], **common: Any) -> nn.Module:
    """E_φ for ``experience_encoder=choice``: the paper's conv encoder, the tracking one, or the module given."""
    if isinstance(choice, nn.Module):
        return choice
    if choice == "conv":
        return ExperienceEncoder(conv_channels=conv_channels, **common)
    if choice == "track":
        return TrackingExperienceEncoder(**common)
    raise ValueError(
        f"experience_encoder: expected 'conv', 'track' or an nn.Module, got {choice!r}"
        + (" (a model built with a custom encoder is rebuilt by passing that module again)"
           if choice == "custom" else "")
    )


class EVFWorldModel(WorldModelInputs, TensorDictModuleBase):
    """Experience-embedded action-conditioned stochastic video predictor (EVF, or SAVP with ``context_dim=0``).

    ``forward`` is :meth:`observe` (training pass: c from the support set, z from the posterior).
    :meth:`imagine` predicts with prior z's (evaluation, planning). Outputs are written beside the
    inputs under the configured keys (the batch layout of :mod:`evf_rl.data.episodic`). Pixels may be ``uint8`` (converted to float in
    [0, 1] here, once) or float in [0, 1].

    Args:
        action_dim: ``A``.
        image_size: ``S`` (multiple of 16 with a context encoder, else of 8; ≥ 16).
        channels: image channels.
        ngf: generator width (SAVP: 32).
        z_dim: ``Dz`` (SAVP: 8).
        context_dim: ``Dc`` (EVF code: 5); 0 gives SAVP.
        context_frames: ground-truth frames fed before the model runs on its own predictions (2).
        nef: frame-encoder width (SAVP: 64).
        posterior_action: whether q_ψ also sees ``a_t`` (SAVP: yes; the paper's q_ψ(z_t | I_{1:t}, c): no).
        support_action: whether E_φ reads ``support_action_key`` (default no: learning from observations).
        encoder_conv_channels, encoder_feature_dim, encoder_hidden_dim: E_φ sizes
            (see :class:`~evf_rl.modules.encoders.ExperienceEncoder`).
        lstm_kernel_size, num_cdna_kernels, cdna_kernel_size, schedule_sampling_k: generator options
            (see :class:`~evf_rl.modules.video_predictor.VideoPredictor`).
        context_mode: how c is read from E_φ(c | S), in training (:meth:`observe`) and in prediction
            (:meth:`imagine`): ``"sample"`` (default, one reparameterised draw per item or sample) or
            ``"mean"`` (c = its loc: no sampling noise; KL(c) still regularises loc and scale).
        conditioning, interaction_dim: the generator's use of ``[a, z, c]``, ``"concat"`` (the paper's) or
            ``"film"``, and the width of its action-context MLP (0: none; see ``VideoPredictor``).
        context_source: ``"encoder"`` (E_φ(c | S), EVF) or ``"oracle"`` (c = the batch's true hidden
            properties ``properties_key`` ``[B, Dc]``; no experience encoder, no KL(c)).
        oracle_frame: ``"image"`` (the oracle's first two entries turned by the yaw of
            ``object_pose_key`` at frame 0) or ``"object"`` (as stored).
        oracle_properties: ``"true"``; its controls ``"constant"`` (c = 0), ``"pose"`` (c = the cosine and sine
            of the first frame's yaw, no property) and ``"look-alike"`` (the mean properties of the object's
            look-alike group, ``look_alike_key``: what the object shares with its twins, not what tells them apart).
        context_query: E_φ also reads the query's ``context_frames`` context frames, so that c can be
            expressed in the query's frame (see :class:`~evf_rl.modules.encoders.ExperienceEncoder`).
        experience_encoder: E_φ itself: ``"conv"`` (the paper's per-frame conv net,
            :class:`~evf_rl.modules.encoders.ExperienceEncoder`), ``"track"`` (the same LSTM over a
            fixed object segmentation's moments, :class:`~evf_rl.modules.tracking.TrackingExperienceEncoder`)
            or any ``nn.Module`` with the same call, ``(support_pixels [B, M, T_s, C, H, W] float,
            support_action [B, M, T_s, A] | None, query_pixels [B, T_q, C, H, W] | None) -> (loc, scale)``
            each ``[B, Dc]``. A module is used as given (``hparams`` then records ``"custom"``, and a
            checkpoint reloads through ``load_state_dict`` into a model built with the same module).
        property_dim: EVF only, a teacher-student option (as in Rapid Motor Adaptation; off with 0): a
            linear head regresses the batch's true hidden properties (``properties_key``, turned into
            the frame of ``oracle_frame``) from c's loc during training; :meth:`observe` writes
            ``("context", "property_pred")`` and ``("context", "property_target")`` for the loss's
            ``property_weight``. Never used at test time.
        pixels_key, action_key, support_pixels_key, support_action_key: input keys.
        properties_key, look_alike_key, object_pose_key: the oracle's input keys.
        context_loc_key, context_scale_key, context_sample_key, pred_pixels_key, z_loc_key, z_scale_key:
            output keys.

    Examples:
        >>> from tensordict import TensorDict
        >>> from evf_rl.modules import make_world_model
        >>> wm = make_world_model("evf", action_dim=4, image_size=16, ngf=4, z_dim=2, context_dim=3, nef=4,
        ...                       encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=8, encoder_hidden_dim=8)
        >>> td = TensorDict({"query": {"pixels": torch.randint(0, 256, (2, 4, 3, 16, 16), dtype=torch.uint8),
        ...                            "action": torch.rand(2, 4, 4)},
        ...                  "support": {"pixels": torch.randint(0, 256, (2, 2, 5, 3, 16, 16), dtype=torch.uint8)}},
        ...                 batch_size=[2])
        >>> wm(td)["query", "pred_pixels"].shape
        torch.Size([2, 3, 3, 16, 16])
        >>> wm.imagine(td, num_samples=3)["query", "pred_pixels"].shape
        torch.Size([2, 3, 3, 3, 16, 16])
    """

    def __init__(
        self,
        *,
        action_dim: int,
        image_size: int = 64,
        channels: int = 3,
        ngf: int = 32,
        z_dim: int = 8,
        context_dim: int = 5,
        context_frames: int = 2,
        nef: int = 64,
        posterior_action: bool = False,
        support_action: bool = False,
        encoder_conv_channels: tuple[int, int, int, int] = (32, 64, 64, 64),
        encoder_feature_dim: int = 128,
        encoder_hidden_dim: int = 128,
        lstm_kernel_size: int = 5,
        num_cdna_kernels: int = 4,
        cdna_kernel_size: int = 5,
        schedule_sampling_k: float | None = None,
        context_mode: Literal["sample", "mean"] = "sample",
        conditioning: Literal["concat", "film"] = "concat",
        interaction_dim: int = 0,
        context_source: Literal["encoder", "oracle"] = "encoder",
        oracle_frame: Literal["image", "object"] = "image",
        oracle_properties: Literal["true", "constant", "pose", "look-alike"] = "true",
        context_query: bool = False,
        property_dim: int = 0,
        experience_encoder: Literal["conv", "track"] | nn.Module = "conv",
        pixels_key: NestedKey = ("query", "pixels"),
        action_key: NestedKey = ("query", "action"),
        support_pixels_key: NestedKey = ("support", "pixels"),
        support_action_key: NestedKey = ("support", "action"),
        context_loc_key: NestedKey = ("context", "loc"),
        context_scale_key: NestedKey = ("context", "scale"),
        context_sample_key: NestedKey = ("context", "sample"),
        pred_pixels_key: NestedKey = ("query", "pred_pixels"),
        z_loc_key: NestedKey = ("query", "z_loc"),
        z_scale_key: NestedKey = ("query", "z_scale"),
        properties_key: NestedKey = "object_properties",
        look_alike_key: NestedKey = "look_alike_properties",
        object_pose_key: NestedKey = ("query", "object_pose"),
    ) -> None:
        super().__init__()
        check_options(context_mode=context_mode, context_source=context_source, oracle_frame=oracle_frame,
                       oracle_properties=oracle_properties, context_dim=context_dim, context_frames=context_frames,
                       property_dim=property_dim)
        keys = {
            "pixels_key": pixels_key, "action_key": action_key, "support_pixels_key": support_pixels_key,
            "support_action_key": support_action_key, "context_loc_key": context_loc_key,
            "context_scale_key": context_scale_key, "context_sample_key": context_sample_key,
            "pred_pixels_key": pred_pixels_key, "z_loc_key": z_loc_key, "z_scale_key": z_scale_key,
            "properties_key": properties_key, "look_alike_key": look_alike_key, "object_pose_key": object_pose_key,
        }  # fmt: skip
        keys = {k: _as_key(v) for k, v in keys.items()}
        for name, key in keys.items():
            setattr(self, name, key)
        encoder_conv_channels = tuple(encoder_conv_channels)
        self._hparams = {
            "action_dim": action_dim, "image_size": image_size, "channels": channels, "ngf": ngf, "z_dim": z_dim,
            "context_dim": context_dim, "context_frames": context_frames, "nef": nef,
            "posterior_action": posterior_action, "support_action": support_action,
            "encoder_conv_channels": encoder_conv_channels, "encoder_feature_dim": encoder_feature_dim,
            "encoder_hidden_dim": encoder_hidden_dim, "lstm_kernel_size": lstm_kernel_size,
            "num_cdna_kernels": num_cdna_kernels, "cdna_kernel_size": cdna_kernel_size,
            "schedule_sampling_k": schedule_sampling_k, "context_mode": context_mode, "conditioning": conditioning,
            "interaction_dim": interaction_dim, "context_source": context_source, "oracle_frame": oracle_frame,
            "oracle_properties": oracle_properties, "context_query": context_query, "property_dim": property_dim,
            "experience_encoder": experience_encoder if isinstance(experience_encoder, str) else "custom", **keys,
        }  # fmt: skip
        self.action_dim, self.image_size, self.channels = action_dim, image_size, channels
        self.z_dim, self.context_dim, self.context_frames = z_dim, context_dim, context_frames
        self.context_mode, self.posterior_action, self.support_action = context_mode, posterior_action, support_action
        self.context_source, self.oracle_frame, self.oracle_properties = context_source, oracle_frame, oracle_properties
        self.context_query = bool(context_query) and context_source == "encoder" and context_dim > 0
        self.predictor = VideoPredictor(
            action_dim=action_dim, z_dim=z_dim, context_dim=context_dim, image_size=image_size, channels=channels, ngf=ngf,
            lstm_kernel_size=lstm_kernel_size, num_cdna_kernels=num_cdna_kernels, cdna_kernel_size=cdna_kernel_size,
            schedule_sampling_k=schedule_sampling_k, conditioning=conditioning, interaction_dim=interaction_dim,
        )  # fmt: skip
        self.frame_encoder = FrameEncoder(
            z_dim=z_dim, context_dim=context_dim, action_dim=action_dim if posterior_action else 0,
            channels=channels, nef=nef,
        )  # fmt: skip
        self.experience_encoder = None
        if context_dim > 0 and context_source == "encoder":
            self.experience_encoder = _experience_encoder(
                experience_encoder, conv_channels=encoder_conv_channels, context_dim=context_dim,
                image_size=image_size, channels=channels, action_dim=action_dim if support_action else 0,
                feature_dim=encoder_feature_dim, hidden_dim=encoder_hidden_dim,
                query_frames=context_frames if self.context_query else 0)
        elif isinstance(experience_encoder, nn.Module):
            raise ValueError(f"experience_encoder: a {self.kind.upper()} model has no experience encoder to replace")
        if property_dim > 0 and self.experience_encoder is None:
            raise ValueError(f"property_dim: the teacher head needs an experience encoder (kind 'evf'), got {self.kind!r}")
        if property_dim > 0 and oracle_frame == "image" and property_dim < 2:
            raise ValueError(f"property_dim: expected >= 2 with oracle_frame='image', got {property_dim}")
        self.property_head = nn.Linear(context_dim, property_dim) if property_dim > 0 else None
        self._declare_keys()

    def _declare_keys(self) -> None:
        """``in_keys`` / ``out_keys``: the query, plus the support set (EVF) or the properties (oracle)."""
        k = self
        if self.experience_encoder is not None:
            context_in = [k.support_pixels_key] + ([k.support_action_key] if self.support_action else [])
            context_out = [k.context_loc_key, k.context_scale_key, k.context_sample_key]
        elif self.context_dim > 0:  # the oracle
            context_in = [k.oracle_input_key] + ([k.object_pose_key] if self.oracle_frame == "image" else [])
            context_out = [k.context_sample_key]
        else:
            context_in, context_out = [], []
        self.in_keys = [k.pixels_key, k.action_key] + context_in
        self.out_keys = [k.pred_pixels_key, k.z_loc_key, k.z_scale_key] + context_out

    @property
    def kind(self) -> str:
        """``"evf"``, ``"savp"`` (``context_dim == 0``) or ``"oracle"`` (``context_source="oracle"``)."""
        return "savp" if self.context_dim == 0 else "oracle" if self.context_source == "oracle" else "evf"

    @property
    def context_is_inferred(self) -> bool:
        """Whether c comes from E_φ(c | S) (and so has a posterior whose KL the set-ELBO pays)."""
        return self.experience_encoder is not None

    @property
    def hparams(self) -> dict[str, Any]:
        """Constructor arguments plus ``kind``: ``make_world_model(**wm.hparams)`` rebuilds the model."""
        return {"kind": self.kind, **self._hparams}

    def encode_context(
        self,
        support_pixels: torch.Tensor,
        support_action: torch.Tensor | None = None,
        query_pixels: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """E_φ(c | S) for a support set.

        Args:
            support_pixels: ``[B, M, T_s, C, H, W]`` uint8, or float in [0, 1].
            support_action: ``[B, M, T_s, A]``; required iff the model was built with ``support_action=True``.
            query_pixels: ``[B, T_q, C, H, W]``, the query's context frames, read when the model was built
                with ``context_query=True``. ``None`` there uses the first support video's first frames
                (an embedding of the object in that video's frame, e.g. for t-SNE of support sets).

        Returns:
            ``(loc, scale)``, each ``[B, Dc]``.
        """
        if self.experience_encoder is None:
            raise ValueError(f"encode_context: this {self.kind.upper()} model (context_source={self.context_source!r}, "
                             f"context_dim={self.context_dim}) has no experience encoder")
        x = support_pixels
        C, S = self.channels, self.image_size
        if x.ndim != 6 or tuple(x.shape[-3:]) != (C, S, S) or not (x.dtype == torch.uint8 or x.is_floating_point()):
            raise ValueError(
                f"support_pixels: expected shape [B, M, T_s, {C}, {S}, {S}] and dtype uint8 or float, "
                f"got shape {list(x.shape)} dtype {x.dtype}"
            )
        if self.context_query:
            query_pixels = x[:, 0, : self.context_frames] if query_pixels is None else query_pixels
            query_pixels = to_float_pixels(query_pixels[:, : self.context_frames])
        else:
            query_pixels = None
        return self.experience_encoder(to_float_pixels(x), support_action, query_pixels)

    def posterior_z(
        self,
        prev_frame: torch.Tensor,
        frame: torch.Tensor,
        context: torch.Tensor | None = None,
        *,
        action: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """q_ψ(z | prev_frame, frame, c) for one transition (e.g. the first context transition when planning).

        Args:
            prev_frame: ``[..., C, H, W]`` uint8 or float in [0, 1].
            frame: ``[..., C, H, W]``.
            context: ``[..., Dc]`` (``None`` for SAVP).
            action: ``[..., A]``, only with ``posterior_action=True``.

        Returns:
            ``(loc, scale)``, each ``[..., Dz]``.
        """
        act = action if self.posterior_action else None
        if self.posterior_action and action is None:
            raise ValueError("posterior_z: action is required when the model is built with posterior_action=True")
        return self.frame_encoder(to_float_pixels(prev_frame), to_float_pixels(frame), act, context)

    def _posterior(self, pixels, action, context) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior over the transitions of ``pixels`` ``[B, T', C, H, W]`` -> loc, scale ``[B, T'-1, Dz]``."""
        B, T, C, H, W = pixels.shape
        ctx = None if context is None else context[:, None].expand(B, T - 1, context.shape[-1])
        act = action[:, : T - 1] if self.posterior_action else None
        return self.frame_encoder(pixels[:, :-1], pixels[:, 1:], act, ctx)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Same as :meth:`observe`."""
        return self.observe(tensordict)

    def observe(self, tensordict: TensorDictBase, *, step: int | None = None) -> TensorDictBase:
        """Training pass: one reparameterised c per batch item from E_φ(c | S) (its loc with
        ``context_mode="mean"``), z from the posterior.

        The generator is teacher-forced on the first ``context_frames`` frames (and scheduled-sampled
        after them when the model has ``schedule_sampling_k`` and ``step`` is given, in training mode).
        Samples are always drawn (``rsample``), whatever the exploration type.

        Args:
            tensordict: batch ``[B]`` with ``pixels_key`` ``[B, T, C, H, W]``, ``action_key`` ``[B, T, A]``
                and, for EVF, ``support_pixels_key`` ``[B, M, T_s, C, H, W]``.
            step: training step, for scheduled sampling.

        Returns:
            the input tensordict with ``pred_pixels_key`` ``[B, T-1, C, H, W]``, ``z_loc_key`` /
            ``z_scale_key`` ``[B, T-1, Dz]`` and, for EVF, the context loc/scale/sample ``[B, Dc]``.
        """
        pixels, action = self._query(tensordict, same_length=True)
        B, T, C, H, W = pixels.shape
        context = None
        if self.experience_encoder is not None:
            c_loc, c_scale = self.encode_context(*self._support(tensordict, B), pixels[:, : self.context_frames])
            # context_mode="mean": c = E_φ's loc in training too, so the generator never sees c's sampling
            # noise (an input that starts as almost pure noise is learned to be ignored)
            context = c_loc if self.context_mode == "mean" else c_loc + c_scale * torch.randn_like(c_loc)  # [B, Dc]
            tensordict.set(self.context_loc_key, c_loc)
            tensordict.set(self.context_scale_key, c_scale)
            tensordict.set(self.context_sample_key, context)
            if self.property_head is not None:  # teacher-student: regress the true properties from c
                target = self.true_properties(tensordict, self.property_head.out_features).to(c_loc.dtype)
                tensordict.set(("context", "property_pred"), self.property_head(c_loc))
                tensordict.set(("context", "property_target"), target)
        elif self.context_dim > 0:  # the oracle
            context = self.oracle_context(tensordict).to(pixels.dtype)
            tensordict.set(self.context_sample_key, context)
        z_loc, z_scale = self._posterior(pixels, action, context)  # [B, T-1, Dz]
        z = z_loc + z_scale * torch.randn_like(z_loc)
        pred = self.predictor.rollout(
            pixels, action, z, context, context_frames=self.context_frames, sampling_step=step
        )
        tensordict.set(self.pred_pixels_key, pred)
        tensordict.set(self.z_loc_key, z_loc)
        tensordict.set(self.z_scale_key, z_scale)
        return tensordict

    def imagine(
        self,
        tensordict: TensorDictBase,
        *,
        num_samples: int | None = None,
        context: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> TensorDictBase:
        """Prediction with prior z's (as SAVP: the first ``context_frames - 1`` z's from the posterior).

        ``T - 1`` frames are predicted, ``T = tensordict[action_key].shape[1]`` (may exceed the training
        length; ``pixels_key`` needs only the first ``context_frames``). The autograd graph is recorded
        as in any forward: evaluate under ``torch.no_grad()``, or every sample's graph is kept.

        Args:
            tensordict: batch ``[B]``; for EVF without ``context`` it needs the support set.
            num_samples: ``N`` samples per item (own z's; own c with ``context_mode="sample"``); ``None``: one, no N dim
            context: a given c ``[B, Dc]`` instead of E_φ(c | S) or the oracle's properties.
            generator: random generator for every draw (reproducible rollouts).

        Returns:
            the input tensordict with ``pred_pixels_key`` ``[B, T-1, C, H, W]`` (``[B, N, T-1, C, H, W]``
            with ``num_samples``); for EVF also ``context_sample_key`` ``[B, Dc]`` (``[B, N, Dc]``) and,
            when c came from the support set, its loc/scale ``[B, Dc]``.
        """
        pixels, action = self._query(tensordict, same_length=False)
        B, T, A = action.shape
        N = 1 if num_samples is None else int(num_samples)
        if N < 1:
            raise ValueError(f"num_samples must be >= 1 or None, got {num_samples}")
        pixels = pixels[:, : self.context_frames]
        ref = pixels

        def randn(*shape: int) -> torch.Tensor:
            return torch.randn(*shape, generator=generator, device=ref.device, dtype=ref.dtype)

        ctx = None
        if self.context_dim > 0:
            if context is None and self.experience_encoder is None:  # the oracle
                ctx = self.oracle_context(tensordict).to(pixels.dtype)[:, None].expand(B, N, -1)
            elif context is None:
                c_loc, c_scale = self.encode_context(*self._support(tensordict, B), pixels)
                tensordict.set(self.context_loc_key, c_loc)
                tensordict.set(self.context_scale_key, c_scale)
                c_loc, c_scale = c_loc[:, None].expand(B, N, -1), c_scale[:, None].expand(B, N, -1)
                ctx = c_loc if self.context_mode == "mean" else c_loc + c_scale * randn(B, N, self.context_dim)
            else:
                if tuple(context.shape) != (B, self.context_dim):
                    raise ValueError(f"context: expected shape [{B}, {self.context_dim}], got {list(context.shape)}")
                ctx = context[:, None].expand(B, N, -1)
            tensordict.set(self.context_sample_key, ctx if num_samples is not None else ctx[:, 0])
            ctx = ctx.reshape(B * N, -1)  # [BN, Dc]
        elif context is not None:
            raise ValueError("context: this is a SAVP model (context_dim=0), expected None")

        def flat(x: torch.Tensor) -> torch.Tensor:  # [B, ...] -> [B*N, ...], sample-major within b
            return x[:, None].expand(B, N, *x.shape[1:]).reshape(B * N, *x.shape[1:])

        pixels, action = flat(pixels), flat(action)
        z = randn(B * N, T - 1, self.z_dim)  # prior N(0, I)
        n_post = min(self.context_frames, T) - 1
        if n_post > 0:
            q_loc, q_scale = self._posterior(pixels[:, : n_post + 1], action, ctx)
            z = torch.cat([q_loc + q_scale * randn(*q_loc.shape), z[:, n_post:]], dim=1)
        pred = self.predictor.rollout(pixels, action, z, ctx, context_frames=self.context_frames)
        pred = pred.view(B, N, *pred.shape[1:]) if num_samples is not None else pred
        tensordict.set(self.pred_pixels_key, pred)
        return tensordict
