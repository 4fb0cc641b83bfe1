"""The EVF world model: a context source, the posterior q_ψ, the prior and the generator g_θ over TensorDicts.

Dimension legend: ``B`` batch, ``N`` samples per batch item, ``M`` support videos, ``T`` query time,
``T_s`` support time, ``C`` channels, ``H = W = S`` image size, ``A`` action dim, ``Dz``, ``Dc``,
``n`` flattened batch of the step-wise API.

The model composes its parts (:mod:`evf_rl.modules.parts`, :mod:`evf_rl.modules.context`); it does
not branch on what they are. The context source decides what c is: none (SAVP), E_φ(c | S) (EVF, in
sample or mean mode, end to end or two-stage) or the true hidden properties (the oracle and its
controls). :func:`~evf_rl.modules.make_world_model` builds each kind from flat options.

Step-wise API (what :class:`~evf_rl.envs.VideoModelEnv` and the planners call; any world model with
these members plugs into them): ``image_size``, ``action_dim``, ``context_dim``, :meth:`state_shapes`,
:meth:`encode_context` (models whose c comes from a support set), :meth:`initial_state` (warm the
recurrent state up over context frames) and :meth:`imagine_step` (one imagined frame).

Reference: EVF paper §Method (Overview; Variational Auto-encoders Over Sets; Stochastic Lower Bound)
and §Model Architectures; SAVP for the prior/posterior use of z at test time.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from evf_rl.modules.context import ContextSource, ExperienceContext, OracleContext
from evf_rl.modules.encoders import FrameEncoder
from evf_rl.modules.inputs import as_key, read_tensor
from evf_rl.modules.parts import GeneratorStep, Posterior, Prior
from evf_rl.modules.sampling import explores, gaussian_draw, standard_normal
from evf_rl.modules.video_predictor import VideoPredictor
from evf_rl.utils.pixels import to_float_pixels

__all__ = ["EVFWorldModel", "LEGACY_PREFIXES"]


class EVFWorldModel(TensorDictModuleBase):
    """Experience-embedded action-conditioned stochastic video predictor (EVF; SAVP without a context).

    ``forward`` is :meth:`observe` (training pass: c from the context source, z from the posterior).
    :meth:`imagine` predicts with prior z's (evaluation, planning). Outputs are written beside the
    inputs under the configured keys (the batch layout of :mod:`evf_rl.data.episodic`). Pixels may be
    ``uint8`` (converted to float in [0, 1] here, once) or float in [0, 1]. Every draw follows TorchRL's
    exploration type (:mod:`evf_rl.modules.sampling`); :class:`~evf_rl.objectives.SetELBOLoss` samples.

    Args:
        predictor: g_θ, :class:`~evf_rl.modules.VideoPredictor` (its ``context_dim`` is c's size).
        frame_encoder: q_ψ, :class:`~evf_rl.modules.FrameEncoder` (its ``context_dim`` equal to the
            predictor's: the paper's q_ψ sees c).
        context_source: where c comes from (:class:`~evf_rl.modules.ExperienceContext`,
            :class:`~evf_rl.modules.OracleContext`, or another :class:`~evf_rl.modules.ContextSource`);
            ``None`` with a context-free predictor is SAVP.
        context_frames: ground-truth frames fed before the model runs on its own predictions (2).
        posterior_action: whether q_ψ also sees ``a_t`` (SAVP: yes; the paper's q_ψ(z_t | I_{1:t}, c): no).
        pixels_key, action_key: the query's inputs ``[B, T, C, H, W]`` and ``[B, T, A]``.
        pred_pixels_key, z_loc_key, z_scale_key: outputs ``[B, T-1, C, H, W]`` and ``[B, T-1, Dz]``.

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
        predictor: VideoPredictor,
        frame_encoder: FrameEncoder,
        context_source: ContextSource | None = None,
        context_frames: int = 2,
        posterior_action: bool = False,
        pixels_key: NestedKey = ("query", "pixels"),
        action_key: NestedKey = ("query", "action"),
        pred_pixels_key: NestedKey = ("query", "pred_pixels"),
        z_loc_key: NestedKey = ("query", "z_loc"),
        z_scale_key: NestedKey = ("query", "z_scale"),
    ) -> None:
        super().__init__()
        dc = predictor.context_dim
        if (context_source is None) != (dc == 0) or (context_source is not None and context_source.context_dim != dc):
            raise ValueError(f"context_source: the predictor takes c of size {dc}, so expected "
                             f"{'None' if dc == 0 else f'a source of context_dim {dc}'}, got "
                             f"{None if context_source is None else context_source.context_dim}")
        if frame_encoder.context_dim != dc or frame_encoder.z_dim != predictor.z_dim:
            raise ValueError(f"frame_encoder: expected context_dim {dc} and z_dim {predictor.z_dim} (the "
                             f"predictor's), got {frame_encoder.context_dim} and {frame_encoder.z_dim}")
        if posterior_action and frame_encoder.action_dim != predictor.action_dim:
            raise ValueError(f"frame_encoder: posterior_action needs action_dim {predictor.action_dim}, "
                             f"got {frame_encoder.action_dim}")
        if context_frames < 1:
            raise ValueError(f"context_frames must be >= 1, got {context_frames}")
        self.generator = GeneratorStep(predictor)
        self.posterior = Posterior(frame_encoder, action=posterior_action)
        self.prior = Prior(predictor.z_dim)
        self.context_source = context_source
        self.context_frames, self.posterior_action = int(context_frames), bool(posterior_action)
        self.action_dim, self.image_size, self.channels = predictor.action_dim, predictor.image_size, predictor.channels
        self.z_dim, self.context_dim = predictor.z_dim, dc
        self.pixels_key, self.action_key = as_key(pixels_key), as_key(action_key)
        self.pred_pixels_key, self.z_loc_key, self.z_scale_key = as_key(pred_pixels_key), as_key(z_loc_key), as_key(
            z_scale_key)
        self.spec: dict[str, Any] | None = None  # make_world_model records its arguments here
        self._declare_keys()
        self._register_load_state_dict_pre_hook(_rename_legacy_keys)

    # ----------------------------------------------------------------------------------- the parts
    @property
    def predictor(self) -> VideoPredictor:
        """g_θ, the generator's core."""
        return self.generator.predictor

    @property
    def frame_encoder(self) -> FrameEncoder:
        """q_ψ, the posterior's core."""
        return self.posterior.frame_encoder

    @property
    def experience_encoder(self) -> torch.nn.Module | None:
        """E_φ's encoder when c comes from a support set, else ``None``."""
        src = self.context_source
        return src.encoder if isinstance(src, ExperienceContext) else None

    @property
    def kind(self) -> str:
        """``"savp"`` (no context), ``"oracle"`` (c = the true properties) or ``"evf"`` (any other source)."""
        return "savp" if self.context_source is None else "oracle" if isinstance(self.context_source,
                                                                                 OracleContext) else "evf"

    @property
    def context_is_inferred(self) -> bool:
        """Whether c has a posterior whose KL the set-ELBO pays (E_φ(c | S))."""
        return self.context_source is not None and self.context_source.inferred

    @property
    def hparams(self) -> dict[str, Any]:
        """``make_world_model(**wm.hparams)`` rebuilds the model (its ``kind`` and every option).

        Raises:
            ValueError: the model was assembled from parts, not built by ``make_world_model``.
        """
        if self.spec is None:
            raise ValueError("hparams: this model was assembled from parts; build it with make_world_model to save "
                             "and rebuild it from a checkpoint, or save its state_dict yourself")
        return dict(self.spec)

    def __getattr__(self, name: str) -> Any:
        # the context source's keys read as the model's (support_pixels_key, context_loc_key, properties_key, ...)
        if name.endswith("_key") and not name.startswith("_"):
            modules = self.__dict__.get("_modules", {})
            src = modules.get("context_source")
            short = _SOURCE_KEY_NAMES.get(name, name)
            if src is not None and short in src.__dict__:
                return src.__dict__[short]
            if name in _CONTEXT_KEY_DEFAULTS:
                return _CONTEXT_KEY_DEFAULTS[name]
        return super().__getattr__(name)

    def set_keys(self, **keys: NestedKey) -> EVFWorldModel:
        """Remap keys by their attribute names (``pixels_key=...``, ``context_loc_key=...``); returns self.

        The context source's keys are set on it (``context_loc_key`` is its ``loc_key``), and the
        declared ``in_keys`` / ``out_keys`` follow.

        Raises:
            ValueError: naming an attribute that is not one of the model's or its context source's keys.
        """
        src = self.context_source
        for name, key in keys.items():
            short = _SOURCE_KEY_NAMES.get(name, name)
            if name in ("pixels_key", "action_key", "pred_pixels_key", "z_loc_key", "z_scale_key"):
                setattr(self, name, as_key(key))
                if name == "pixels_key" and src is not None and "query_pixels_key" in src.__dict__:
                    src.query_pixels_key = as_key(key)
            elif src is not None and short in src.__dict__:
                setattr(src, short, as_key(key))
            else:
                raise ValueError(f"set_keys: {name!r} is not a key of this {self.kind.upper()} model")
        if src is not None:
            src.declare_keys()
        self._declare_keys()
        return self

    def _declare_keys(self) -> None:
        src = self.context_source
        context_in = [k for k in (src.in_keys if src is not None else []) if k != self.pixels_key]
        context_out = list(src.out_keys) if src is not None else []
        self.in_keys = [self.pixels_key, self.action_key] + context_in
        self.out_keys = [self.pred_pixels_key, self.z_loc_key, self.z_scale_key] + context_out

    # ---------------------------------------------------------------------------------- the context
    def encode_context(self, support_pixels: torch.Tensor, support_action: torch.Tensor | None = None,
                       query_pixels: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """E_φ(c | S) for a support set, ``(loc, scale)`` each ``[B, Dc]``
        (:meth:`~evf_rl.modules.ExperienceContext.encode`).

        Raises:
            ValueError: the model's c does not come from a support set.
        """
        if not isinstance(self.context_source, ExperienceContext):
            raise ValueError(f"encode_context: this {self.kind.upper()} model has no experience encoder")
        return self.context_source.encode(support_pixels, support_action, query_pixels)

    def oracle_context(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The oracle's c ``[B, Dc]`` from the batch's true properties (:class:`~evf_rl.modules.OracleContext`).

        Raises:
            ValueError: the model is not an oracle.
        """
        if not isinstance(self.context_source, OracleContext):
            raise ValueError(f"oracle_context: this is a {self.kind} model, its c does not come from the batch")
        c, _, _ = self.context_source.context(tensordict, batch_size=tensordict.batch_size[0])
        return c

    def posterior_z(self, prev_frame: torch.Tensor, frame: torch.Tensor, context: torch.Tensor | None = None, *,
                    action: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """q_ψ(z | prev_frame, frame, c) of one transition, ``(loc, scale)`` each ``[..., Dz]``.

        Args:
            prev_frame, frame: ``[..., C, H, W]`` uint8 or float in [0, 1].
            context: ``[..., Dc]`` (``None`` for SAVP).
            action: ``[..., A]``, only with ``posterior_action=True``.
        """
        if self.posterior_action and action is None:
            raise ValueError("posterior_z: action is required when the model is built with posterior_action=True")
        act = action if self.posterior_action else None
        return self.frame_encoder(to_float_pixels(prev_frame), to_float_pixels(frame), act, context)

    # -------------------------------------------------------------------------------- step-wise API
    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shapes of the recurrent state (the generator's)."""
        return self.predictor.state_shapes()

    def initial_state(self, context_pixels: torch.Tensor, context_action: torch.Tensor,
                      context: torch.Tensor | None = None, *,
                      generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """The recurrent state after teacher forcing over context frames (z of each transition from q_ψ).

        Args:
            context_pixels: ``[n, Tc, C, H, W]`` float in [0, 1]; the last one is the current frame.
            context_action: ``[n, Tc, A]`` (the last one unused).
            context: c ``[n, Dc]`` (``None`` for SAVP).
            generator: random generator of the posterior draws (under exploration).

        Returns:
            ``{name: [n, *shape]}`` for every entry of :meth:`state_shapes`.
        """
        n, Tc = context_pixels.shape[:2]
        state = self.predictor.initial_state(n, device=context_pixels.device, dtype=context_pixels.dtype)
        for t in range(Tc - 1):
            act = context_action[:, t] if self.posterior_action else None
            loc, scale = self.frame_encoder(context_pixels[:, t], context_pixels[:, t + 1], act, context)
            z = gaussian_draw(loc, scale, generator=generator)
            _, state = self.predictor.step(context_pixels[:, t], context_pixels[:, 0], context_action[:, t], z,
                                           context, state)
        return state

    def imagine_step(self, frame: torch.Tensor, first_frame: torch.Tensor, action: torch.Tensor,
                     context: torch.Tensor | None, state: dict[str, torch.Tensor], *,
                     generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One imagined frame with a prior z (the prior mean when not exploring).

        Args:
            frame, first_frame: ``[n, C, H, W]`` float in [0, 1].
            action: ``[n, A]``.
            context: ``[n, Dc]`` or ``None``.
            state: the recurrent state ``{name: [n, *shape]}``.
            generator: random generator of the prior draw.

        Returns:
            ``(next frame [n, C, H, W], new state)``.
        """
        z = self.prior.draw(frame.shape[:-3], like=frame, generator=generator)
        return self.predictor.step(frame, first_frame, action, z, context, state)

    # ------------------------------------------------------------------------------- whole sequences
    def _query(self, td: TensorDictBase, *, same_length: bool) -> tuple[torch.Tensor, torch.Tensor]:
        C, S, A = self.channels, self.image_size, self.action_dim
        action = read_tensor(td, self.action_key, (None, None, A), "B, T, A", pixels=False)
        B, T, _ = action.shape
        pixels = read_tensor(td, self.pixels_key, (B, T if same_length else None, C, S, S), "B, T, C, H, W",
                             pixels=True)
        if T < 2:
            raise ValueError(f"{self.action_key!r}: expected at least 2 time steps, got shape {list(action.shape)}")
        need = T if same_length else min(self.context_frames, T)
        if pixels.shape[1] < need:
            raise ValueError(f"{self.pixels_key!r}: expected at least {need} frames "
                             f"(context_frames={self.context_frames}), got shape {list(pixels.shape)}")
        return pixels, action

    def _posterior(self, pixels, action, context) -> tuple[torch.Tensor, torch.Tensor]:
        """q_ψ over the transitions of ``pixels`` ``[B, T', C, H, W]`` -> loc, scale ``[B, T'-1, Dz]``."""
        B, T = pixels.shape[:2]
        ctx = None if context is None else context[:, None].expand(B, T - 1, context.shape[-1])
        act = action[:, : T - 1] if self.posterior_action else None
        return self.frame_encoder(pixels[:, :-1], pixels[:, 1:], act, ctx)

    def _write_context(self, td: TensorDictBase, sample, loc, scale) -> None:
        src = self.context_source
        td.set(src.sample_key, sample)
        if loc is not None:
            td.set(src.loc_key, loc)
            td.set(src.scale_key, scale)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Same as :meth:`observe`."""
        return self.observe(tensordict)

    def observe(self, tensordict: TensorDictBase, *, step: int | torch.Tensor | None = None) -> TensorDictBase:
        """Training pass: c from the context source, z from the posterior, teacher forcing.

        The generator is teacher-forced on the first ``context_frames`` frames (and scheduled-sampled
        after them when the predictor has ``schedule_sampling_k`` and ``step`` is given, in training
        mode). Draws follow the exploration type (the set-ELBO samples).

        Args:
            tensordict: batch ``[B]`` with ``pixels_key`` ``[B, T, C, H, W]``, ``action_key`` ``[B, T, A]``
                and what the context source reads (e.g. the support set).
            step: training step, for scheduled sampling.

        Returns:
            the input tensordict with ``pred_pixels_key`` ``[B, T-1, C, H, W]``, ``z_loc_key`` /
            ``z_scale_key`` ``[B, T-1, Dz]`` and the context source's outputs ``[B, Dc]``.
        """
        pixels, action = self._query(tensordict, same_length=True)
        B = pixels.shape[0]
        context = None
        if self.context_source is not None:
            context, loc, scale = self.context_source.context(tensordict, batch_size=B,
                                                              query_pixels=pixels[:, : self.context_frames])
            context = context.to(pixels.dtype)
            self._write_context(tensordict, context, loc, scale)
        z_loc, z_scale = self._posterior(pixels, action, context)  # [B, T-1, Dz]
        z = gaussian_draw(z_loc, z_scale)
        pred = self.predictor.rollout(pixels, action, z, context, context_frames=self.context_frames,
                                      sampling_step=step)
        tensordict.set(self.pred_pixels_key, pred)
        tensordict.set(self.z_loc_key, z_loc)
        tensordict.set(self.z_scale_key, z_scale)
        return tensordict

    def imagine(self, tensordict: TensorDictBase, *, num_samples: int | None = None,
                context: torch.Tensor | None = None, generator: torch.Generator | None = None) -> TensorDictBase:
        """Prediction with prior z's (as SAVP: the first ``context_frames - 1`` z's from the posterior).

        ``T - 1`` frames are predicted, ``T = tensordict[action_key].shape[1]`` (may exceed the training
        length; ``pixels_key`` needs only the first ``context_frames``). The autograd graph is recorded
        as in any forward: evaluate under ``torch.no_grad()``, or every sample's graph is kept.

        Args:
            tensordict: batch ``[B]``; without ``context`` it needs what the context source reads.
            num_samples: ``N`` samples per item (own z's; own c when the source samples); ``None``: one,
                no N dim.
            context: a given c ``[B, Dc]`` instead of the context source's.
            generator: random generator for every draw (reproducible rollouts).

        Returns:
            the input tensordict with ``pred_pixels_key`` ``[B, T-1, C, H, W]`` (``[B, N, T-1, C, H, W]``
            with ``num_samples``), the c used under ``context_sample_key`` ``[B, Dc]`` (``[B, N, Dc]``) and,
            when c came from a support set, its loc/scale ``[B, Dc]``.
        """
        pixels, action = self._query(tensordict, same_length=False)
        B, T, A = action.shape
        N = 1 if num_samples is None else int(num_samples)
        if N < 1:
            raise ValueError(f"num_samples must be >= 1 or None, got {num_samples}")
        pixels = pixels[:, : self.context_frames]
        ctx = self._imagined_context(tensordict, pixels, context, B, N, generator)
        if ctx is not None:
            self._write_context_sample(tensordict, ctx, num_samples)
            ctx = ctx.reshape(B * N, -1)  # [BN, Dc]

        def flat(x: torch.Tensor) -> torch.Tensor:  # [B, ...] -> [B*N, ...], sample-major within b
            return x[:, None].expand(B, N, *x.shape[1:]).reshape(B * N, *x.shape[1:])

        pixels, action = flat(pixels), flat(action)
        explore = explores()  # not exploring: every z is its distribution's mean
        z = pixels.new_zeros(B * N, T - 1, self.z_dim)  # prior N(0, I)
        z = standard_normal(z, generator=generator) if explore else z
        n_post = min(self.context_frames, T) - 1
        if n_post > 0:
            q_loc, q_scale = self._posterior(pixels[:, : n_post + 1], action, ctx)
            z_post = q_loc + q_scale * standard_normal(q_loc, generator=generator) if explore else q_loc
            z = torch.cat([z_post, z[:, n_post:]], dim=1)
        pred = self.predictor.rollout(pixels, action, z, ctx, context_frames=self.context_frames)
        tensordict.set(self.pred_pixels_key, pred.view(B, N, *pred.shape[1:]) if num_samples is not None else pred)
        return tensordict

    def _imagined_context(self, td, pixels, context, B, N, generator) -> torch.Tensor | None:
        """c ``[B, N, Dc]`` for :meth:`imagine`: given, or the context source's (its loc/scale written)."""
        if self.context_source is None:
            if context is not None:
                raise ValueError("context: this is a SAVP model (no context), expected None")
            return None
        if context is not None:
            if tuple(context.shape) != (B, self.context_dim):
                raise ValueError(f"context: expected shape [{B}, {self.context_dim}], got {list(context.shape)}")
            return context[:, None].expand(B, N, -1)
        ctx, loc, scale = self.context_source.context(td, batch_size=B, query_pixels=pixels, num_samples=N,
                                                      generator=generator)
        if loc is not None:
            td.set(self.context_source.loc_key, loc)
            td.set(self.context_source.scale_key, scale)
        return ctx.to(pixels.dtype)

    def _write_context_sample(self, td: TensorDictBase, ctx: torch.Tensor, num_samples: int | None) -> None:
        td.set(self.context_source.sample_key, ctx if num_samples is not None else ctx[:, 0])


_SOURCE_KEY_NAMES = {"context_loc_key": "loc_key", "context_scale_key": "scale_key",
                     "context_sample_key": "sample_key"}
"""The model's names for its context source's output keys."""

_CONTEXT_KEY_DEFAULTS: dict[str, NestedKey] = {
    "support_pixels_key": ("support", "pixels"), "support_action_key": ("support", "action"),
    "context_loc_key": ("context", "loc"), "context_scale_key": ("context", "scale"),
    "context_sample_key": ("context", "sample"), "properties_key": "object_properties",
    "look_alike_key": "look_alike_properties", "object_pose_key": ("query", "object_pose"),
}
"""The context keys a model without that key's source reports (a SAVP model's ``support_pixels_key``, ...)."""


LEGACY_PREFIXES = {"predictor.": "generator.predictor.", "frame_encoder.": "posterior.frame_encoder.",
                   "experience_encoder.": "context_source.encoder."}
"""State-dict prefixes of evf-rl 0.1 (one model with its cores as attributes) and their names since 0.2."""


def _rename_legacy_keys(state_dict, prefix, *args) -> None:
    """Load a 0.1 state dict: its cores' prefixes renamed in place (:data:`LEGACY_PREFIXES`)."""
    for key in [k for k in state_dict if k.startswith(prefix)]:
        rest = key[len(prefix):]
        for old, new in LEGACY_PREFIXES.items():
            if rest.startswith(old):
                state_dict[prefix + new + rest[len(old):]] = state_dict.pop(key)
                break
