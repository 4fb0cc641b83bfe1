"""Building world models: :func:`make_world_model` (EVF, SAVP, the oracle, from flat options) and
:func:`two_stage_world_model` (a trained oracle's generator fed by an experience encoder)."""

from __future__ import annotations

import inspect
from typing import Any, Literal

from tensordict.utils import NestedKey
from torch import nn

from evf_rl.modules.context import ContextSource, ExperienceContext, OracleContext
from evf_rl.modules.encoders import ExperienceEncoder, FrameEncoder
from evf_rl.modules.tracking import TrackingExperienceEncoder
from evf_rl.modules.video_predictor import VideoPredictor
from evf_rl.modules.world_model import EVFWorldModel

__all__ = ["make_world_model", "two_stage_world_model", "world_model_defaults"]


def make_world_model(
    kind: Literal["evf", "savp", "oracle"] = "evf",
    *,
    action_dim: int,
    image_size: int = 64,
    channels: int = 3,
    ngf: int = 32,
    z_dim: int = 8,
    context_dim: int | None = None,
    context_frames: int = 2,
    nef: int = 64,
    posterior_action: bool = False,
    support_action: bool = False,
    encoder_conv_channels: tuple[int, int, int, int] = (32, 64, 64, 64),
    encoder_feature_dim: int = 128,
    encoder_hidden_dim: int = 128,
    encoder_logvar_init: float | None = None,
    lstm_kernel_size: int = 5,
    num_cdna_kernels: int = 4,
    cdna_kernel_size: int = 5,
    schedule_sampling_k: float | None = None,
    context_mode: Literal["sample", "mean"] = "sample",
    conditioning: Literal["concat", "film"] = "concat",
    interaction_dim: int = 0,
    oracle_frame: Literal["image", "object"] = "image",
    oracle_properties: Literal["true", "constant", "pose", "look-alike"] = "true",
    context_query: bool = False,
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
) -> EVFWorldModel:
    """Build an EVF, SAVP or oracle world model from flat options (what a checkpoint records).

    The model is assembled from its parts: a :class:`~evf_rl.modules.VideoPredictor`, a
    :class:`~evf_rl.modules.FrameEncoder` and a context source chosen by ``kind``.

    Args:
        kind: ``"evf"`` (c from E_φ(c | S); ``context_dim`` 5 by default), ``"savp"`` (no context) or
            ``"oracle"`` (c = the batch's true hidden properties; ``context_dim`` is their number, 4 for
            the pushing benchmark, see :meth:`~evf_rl.envs.ObjectSpec.hidden_properties`).
        action_dim: ``A``.
        image_size: ``S`` (multiple of 16 with an experience encoder, else of 8; ≥ 16).
        channels: image channels.
        ngf: generator width (SAVP: 32).
        z_dim: ``Dz`` (SAVP: 8).
        context_dim: ``Dc`` (default 5 for EVF, 4 for the oracle; must be 0 or None for SAVP).
        context_frames: ground-truth frames fed before the model runs on its own predictions (2).
        nef: frame-encoder width (SAVP: 64).
        posterior_action: whether q_ψ also sees ``a_t``.
        support_action: whether E_φ reads the support actions (default no: learning from observations).
        encoder_conv_channels, encoder_feature_dim, encoder_hidden_dim: E_φ sizes (:class:`ExperienceEncoder`).
        encoder_logvar_init: E_φ's log-variance head starts at this constant (None: PyTorch's default init,
            log σ² near 0, so an untrained c is loc + 1·ε; e.g. -6 starts c almost noise-free).
        lstm_kernel_size, num_cdna_kernels, cdna_kernel_size, schedule_sampling_k, conditioning,
            interaction_dim: generator options (see :class:`~evf_rl.modules.VideoPredictor`).
        context_mode: EVF: ``"sample"`` or ``"mean"`` (:class:`~evf_rl.modules.ExperienceContext`).
        oracle_frame, oracle_properties: the oracle's frame and controls (:class:`~evf_rl.modules.OracleContext`).
        context_query: EVF: E_φ also reads the query's context frames (c in the query's frame).
        experience_encoder: EVF: ``"conv"`` (:class:`ExperienceEncoder`, the paper's), ``"track"``
            (:class:`~evf_rl.modules.TrackingExperienceEncoder`) or a module with their call, used as
            given (``hparams`` then records ``"custom"``; a checkpoint reloads into a model built with
            the same module).
        pixels_key, action_key, support_pixels_key, support_action_key, properties_key, look_alike_key,
            object_pose_key: input keys.
        context_loc_key, context_scale_key, context_sample_key, pred_pixels_key, z_loc_key, z_scale_key:
            output keys.

    Returns:
        an :class:`EVFWorldModel` whose ``hparams`` rebuild it.

    Examples:
        >>> savp = make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4)
        >>> savp.context_dim, savp.experience_encoder is None
        (0, True)
        >>> make_world_model(**savp.hparams).hparams == savp.hparams
        True
        >>> oracle = make_world_model("oracle", action_dim=4, image_size=16, ngf=4, nef=4, context_dim=4)
        >>> oracle.kind, oracle.experience_encoder is None, oracle.in_keys[-2:]
        ('oracle', True, ['object_properties', ('query', 'object_pose')])

    Reference: EVF §Experiments (SAVP baseline: the same generator without c).
    """
    options = {k: v for k, v in locals().items() if k != "kind"}
    dc = _context_dim(kind, context_dim)
    for name, value, allowed in (("context_mode", context_mode, ("sample", "mean")),
                                 ("oracle_frame", oracle_frame, ("image", "object")),
                                 ("oracle_properties", oracle_properties, ("true", "constant", "pose", "look-alike"))):
        if value not in allowed:
            raise ValueError(f"{name}: expected {' or '.join(map(repr, allowed))}, got {value!r}")
    predictor = VideoPredictor(
        action_dim=action_dim, z_dim=z_dim, context_dim=dc, image_size=image_size, channels=channels, ngf=ngf,
        lstm_kernel_size=lstm_kernel_size, num_cdna_kernels=num_cdna_kernels, cdna_kernel_size=cdna_kernel_size,
        schedule_sampling_k=schedule_sampling_k, conditioning=conditioning, interaction_dim=interaction_dim)
    frame_encoder = FrameEncoder(z_dim=z_dim, context_dim=dc, action_dim=action_dim if posterior_action else 0,
                                 channels=channels, nef=nef)
    source: ContextSource | None = None
    if kind == "evf":
        encoder = _experience_encoder(
            experience_encoder, conv_channels=tuple(encoder_conv_channels), context_dim=dc, image_size=image_size,
            channels=channels, action_dim=action_dim if support_action else 0, feature_dim=encoder_feature_dim,
            hidden_dim=encoder_hidden_dim, query_frames=context_frames if context_query else 0,
            logvar_init=encoder_logvar_init)
        source = ExperienceContext(
            encoder, context_dim=dc, mode=context_mode, support_action=support_action, image_size=image_size, channels=channels,
            support_pixels_key=support_pixels_key, support_action_key=support_action_key, query_pixels_key=pixels_key,
            loc_key=context_loc_key, scale_key=context_scale_key, sample_key=context_sample_key)
    elif isinstance(experience_encoder, nn.Module):
        raise ValueError(f"experience_encoder: a {kind.upper()} model has no experience encoder to replace")
    elif kind == "oracle":
        source = OracleContext(dc, frame=oracle_frame, properties=oracle_properties, properties_key=properties_key,
                               look_alike_key=look_alike_key, object_pose_key=object_pose_key,
                               sample_key=context_sample_key)
    model = EVFWorldModel(predictor=predictor, frame_encoder=frame_encoder, context_source=source,
                          context_frames=context_frames, posterior_action=posterior_action, pixels_key=pixels_key,
                          action_key=action_key, pred_pixels_key=pred_pixels_key, z_loc_key=z_loc_key,
                          z_scale_key=z_scale_key)
    options.update(context_dim=dc, encoder_conv_channels=tuple(encoder_conv_channels),
                   experience_encoder=experience_encoder if isinstance(experience_encoder, str) else "custom")
    model.spec = {"kind": kind, **options}
    return model


def world_model_defaults() -> dict[str, Any]:
    """:func:`make_world_model`'s default options (a checkpoint written before an option existed takes these)."""
    params = inspect.signature(make_world_model).parameters
    return {k: p.default for k, p in params.items() if p.default is not inspect.Parameter.empty and k != "kind"}


def _context_dim(kind: str, context_dim: int | None) -> int:
    if kind == "savp":
        if context_dim not in (None, 0):
            raise ValueError(f"context_dim: expected 0 for kind='savp', got {context_dim}")
        return 0
    if kind == "evf":
        dc = 5 if context_dim is None else int(context_dim)
        if dc <= 0:
            raise ValueError(f"context_dim: expected > 0 for kind='evf', got {context_dim}")
        return dc
    if kind == "oracle":
        return 4 if context_dim is None else int(context_dim)
    raise ValueError(f"kind: expected 'evf', 'savp' or 'oracle', got {kind!r}")


def _experience_encoder(choice: str | nn.Module, *, conv_channels: tuple[int, ...], logvar_init: float | None,
                        **common: Any) -> nn.Module:
    """E_φ for ``experience_encoder=choice``: the paper's conv encoder, the tracking one, or the module given."""
    if isinstance(choice, nn.Module):
        return choice
    if choice == "conv":
        encoder = ExperienceEncoder(conv_channels=conv_channels, **common)
    elif choice == "track":
        encoder = TrackingExperienceEncoder(**common)
    else:
        raise ValueError(
            f"experience_encoder: expected 'conv', 'track' or an nn.Module, got {choice!r}"
            + (" (a model built with a custom encoder is rebuilt by passing that module again)"
               if choice == "custom" else ""))
    if logvar_init is not None:  # c starts nearly noise-free instead of as loc + 1·ε
        nn.init.zeros_(encoder.logvar.weight)
        nn.init.constant_(encoder.logvar.bias, float(logvar_init))
    return encoder


def two_stage_world_model(oracle: EVFWorldModel, experience_encoder: nn.Module) -> EVFWorldModel:
    """A two-stage (teacher-student) EVF: a trained oracle's generator, with c from an encoder.

    Stage 1 trains the oracle (c = the true hidden properties, :meth:`EVFWorldModel.oracle_context`);
    stage 2 trains ``experience_encoder`` to regress that c from support sets (its ``loc``; e.g.
    ``((loc - oracle.oracle_context(batch)) ** 2).mean()``). The result is an EVF model whose
    generator and frame encoder are the oracle's and whose c is the encoder's mean
    (``context_mode="mean"``): the properties are needed in training only. An encoder with
    ``query_frames > 0`` reads the query's context frames (``context_query=True``).

    Args:
        oracle: a model of kind ``"oracle"``.
        experience_encoder: E(c|S) with the :class:`EVFWorldModel` call, ``context_dim`` outputs.

    Returns:
        The EVF model. ``hparams["experience_encoder"]`` is ``"track"`` or ``"conv"`` when the
        encoder is the one ``make_world_model(**hparams)`` would rebuild, else ``"custom"``.
    """
    if oracle.kind != "oracle":
        raise ValueError(f"two_stage_world_model: expected an oracle model, got kind {oracle.kind!r}")
    drop = ("kind", "experience_encoder", "oracle_frame", "oracle_properties")
    hp = {k: v for k, v in oracle.hparams.items() if k not in drop}
    hp.update(context_mode="mean", context_query=getattr(experience_encoder, "query_frames", 0) > 0)
    model = make_world_model("evf", experience_encoder=experience_encoder, **hp)
    missing, unexpected = model.load_state_dict(oracle.state_dict(), strict=False)
    if unexpected or any(not k.startswith("context_source.encoder.") for k in missing):
        raise ValueError(f"two_stage_world_model: the oracle's weights do not fit: missing {missing}, "
                         f"unexpected {unexpected}")
    for name in ("track", "conv"):  # name the encoder when hparams alone rebuild the same architecture
        try:
            rebuilt = make_world_model(**{**model.hparams, "experience_encoder": name}).experience_encoder
        except ValueError:
            continue
        if type(rebuilt) is type(experience_encoder) and {
            k: v.shape for k, v in rebuilt.state_dict().items()
        } == {k: v.shape for k, v in experience_encoder.state_dict().items()}:
            model.spec["experience_encoder"] = name
            break
    return model
