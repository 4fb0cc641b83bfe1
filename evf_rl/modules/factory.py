"""Building world models: :func:`make_world_model` (EVF, SAVP, the oracle) and
:func:`two_stage_world_model` (a trained oracle's generator fed by an experience encoder)."""

from __future__ import annotations

from typing import Any, Literal

from torch import nn

from evf_rl.modules.world_model import EVFWorldModel

__all__ = ["make_world_model", "two_stage_world_model"]


def make_world_model(
    kind: Literal["evf", "savp", "oracle"] = "evf", *, action_dim: int, image_size: int = 64, **kwargs: Any
):
    """Build an EVF, SAVP or oracle-context world model with working defaults.

    Args:
        kind: ``"evf"`` (context_dim 5 by default), ``"savp"`` (context_dim 0: no experience encoder)
            or ``"oracle"`` (c = the batch's true hidden properties; ``context_dim`` is their number,
            4 for the pushing benchmark, see :meth:`~evf_rl.envs.ObjectSpec.hidden_properties`).
        action_dim: ``A``.
        image_size: ``S``.
        **kwargs: any other :class:`EVFWorldModel` argument (e.g. ``ngf``, ``z_dim``, keys).

    Returns:
        an :class:`EVFWorldModel`.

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
    if kind == "savp":
        if kwargs.get("context_dim", 0) != 0:
            raise ValueError(f"context_dim: expected 0 for kind='savp', got {kwargs['context_dim']}")
        kwargs["context_dim"] = 0
    elif kind == "evf":
        kwargs.setdefault("context_dim", 5)
        if kwargs["context_dim"] <= 0:
            raise ValueError(f"context_dim: expected > 0 for kind='evf', got {kwargs['context_dim']}")
        if kwargs.get("context_source", "encoder") != "encoder":
            raise ValueError(f"context_source: expected 'encoder' for kind='evf', got {kwargs['context_source']!r}")
    elif kind == "oracle":
        kwargs.setdefault("context_dim", 4)
        if kwargs.get("context_source", "oracle") != "oracle":
            raise ValueError(f"context_source: expected 'oracle' for kind='oracle', got {kwargs['context_source']!r}")
        kwargs["context_source"] = "oracle"
    else:
        raise ValueError(f"kind: expected 'evf', 'savp' or 'oracle', got {kind!r}")
    return EVFWorldModel(action_dim=action_dim, image_size=image_size, **kwargs)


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
    hp = {k: v for k, v in oracle.hparams.items() if k not in ("kind", "experience_encoder")}
    hp.update(context_source="encoder", context_mode="mean",
              context_query=getattr(experience_encoder, "query_frames", 0) > 0)
    model = make_world_model("evf", experience_encoder=experience_encoder, **hp)
    missing, unexpected = model.load_state_dict(oracle.state_dict(), strict=False)
    if unexpected or any(not k.startswith("experience_encoder.") for k in missing):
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
            model._hparams["experience_encoder"] = name
            break
    return model
