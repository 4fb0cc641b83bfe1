"""Checkpoints and devices: what training writes and what evaluation, planning and adaptation read.

A run directory holds ``checkpoint.pt``: tensors and plain containers only (it loads with
``torch.load(weights_only=True)``), written atomically. This module sits below training,
adaptation and evaluation, so none of them needs another to load a model.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import torch

from evf_rl.utils.io import atomic_torch_save
from evf_rl.config import TrainConfig
from evf_rl.modules import make_world_model, world_model_defaults
from evf_rl.modules.world_model import LEGACY_PREFIXES
from evf_rl.objectives.checked import NonFiniteLossError  # re-exported: its home before objectives/checked.py
from evf_rl.run_dirs import CHECKPOINT_NAME, EMA_RUN, run_name  # re-exported: the run directory's layout

__all__ = ["CHECKPOINT_NAME", "EMA_RUN", "LEGACY_PROPERTY_HEAD", "NonFiniteLossError", "load_checkpoint",
           "load_world_model", "resolve_device", "run_name", "run_steps", "save_checkpoint", "upgrade_checkpoint",
           "world_model_hparams"]

_CHECKPOINT_FORMAT = "evf-rl-checkpoint"
_CHECKPOINT_VERSION = 2
"""2 (evf-rl 0.2): the world model composed of parts, optional loss-term state under ``"loss"``; version 1
checkpoints (0.1, one model with its cores as attributes) are upgraded when loaded (:func:`upgrade_checkpoint`)."""


def resolve_device(device: str | torch.device | None) -> torch.device:
    """``None`` → CUDA when available, else CPU."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


# --------------------------------------------------------------------------------------------
# Checkpoints


def save_checkpoint(
    path: str | Path,
    *,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None,
    step: int,
    config: TrainConfig,
    elapsed_s: float = 0.0,
    metrics: dict[str, float] | None = None,
    ema: dict[str, Any] | None = None,
    loss: dict[str, torch.Tensor] | None = None,
) -> Path:
    """Write a checkpoint atomically (temporary file, fsync, ``os.replace``).

    The file holds only tensors and plain Python containers, so it loads with
    ``torch.load(weights_only=True)``. ``ema``: the state of the run's
    :class:`~evf_rl.training.averaging.WeightAverage`, if it keeps one (stored under ``"ema"``).
    ``loss``: the loss module's own state (its step counter and the parameters of plugged-in terms,
    such as a teacher head; stored under ``"loss"``).
    """
    path = Path(path)
    state = {
        "format": _CHECKPOINT_FORMAT,
        "version": _CHECKPOINT_VERSION,
        "step": int(step),
        "model": model.state_dict(),
        "model_hparams": dict(model.hparams),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "config": config.to_dict(),
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "elapsed_s": float(elapsed_s),
        "metrics": {k: float(v) for k, v in (metrics or {}).items()},
    }
    if ema is not None:
        state["ema"] = ema
    if loss is not None:
        state["loss"] = loss
    atomic_torch_save(state, path)
    return path


def load_checkpoint(path: str | Path, *, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load and validate a checkpoint written by :func:`save_checkpoint` (``weights_only=True``).

    Args:
        path: a checkpoint file, or a run directory holding ``checkpoint.pt``.

    Raises:
        FileNotFoundError: no checkpoint at ``path``.
        ValueError: the file is not an evf-rl checkpoint or is unreadable (names the file).
    """
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint (train a model first with `evf-rl train`)")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # truncated / corrupt files surface as various pickle/zip errors
        raise ValueError(f"{path}: unreadable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(state, dict) or state.get("format") != _CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an evf-rl checkpoint")
    if state.get("version") not in (1, _CHECKPOINT_VERSION):
        raise ValueError(
            f"{path}: checkpoint version {state.get('version')} is not supported "
            f"(expected 1 or {_CHECKPOINT_VERSION})"
        )
    return upgrade_checkpoint(state)


LEGACY_PROPERTY_HEAD = "legacy_property_head"
"""Where an upgraded 0.1 checkpoint keeps its teacher head (``state["loss"]``), for the training loop to
move into the :class:`~evf_rl.objectives.PropertyRegression` term it now belongs to."""


def upgrade_checkpoint(state: dict[str, Any]) -> dict[str, Any]:
    """A version-1 checkpoint (evf-rl 0.1) in the version-2 layout; a version-2 one unchanged.

    In 0.1 the world model held its cores as attributes and took the oracle and the teacher head as
    options: the hparams ``context_source`` (implied by ``kind``) and ``property_dim`` are dropped, the
    model's ``property_head.*`` tensors move to ``state["loss"]`` (the teacher head is a loss term now)
    and the cores' state-dict prefixes are renamed (:data:`evf_rl.modules.world_model.LEGACY_PREFIXES`).
    """
    if state.get("version") == _CHECKPOINT_VERSION:
        return state
    state = dict(state)
    hparams = dict(state.get("model_hparams", {}))
    hparams.pop("context_source", None)
    hparams.pop("property_dim", None)
    model = dict(state.get("model", {}))
    head = {k[len("property_head."):]: model.pop(k) for k in list(model) if k.startswith("property_head.")}
    for old, new in LEGACY_PREFIXES.items():
        for key in [k for k in model if k.startswith(old)]:
            model[new + key[len(old):]] = model.pop(key)
    state.update(version=_CHECKPOINT_VERSION, model_hparams=hparams, model=model)
    if isinstance(state.get("ema"), dict) and isinstance(state["ema"].get("model"), dict):  # the average's copy
        ema_model = {k: v for k, v in state["ema"]["model"].items() if not k.startswith("property_head.")}
        state["ema"] = {**state["ema"], "model": ema_model}
    if head:
        state["loss"] = {**state.get("loss", {}), **{f"{LEGACY_PROPERTY_HEAD}.{k}": v for k, v in head.items()}}
    return state


def run_steps(run: str | Path) -> int:
    """The optimisation steps a run has completed: the step its checkpoint was saved at (a finished
    ``evf-rl train --steps N`` holds ``N``; a cut-off one the last checkpoint's step, where ``--resume``
    continues).

    Args:
        run: a run directory holding ``checkpoint.pt`` (``RUN/ema`` too), or the checkpoint file.

    Raises:
        FileNotFoundError, ValueError: as :func:`load_checkpoint` (no checkpoint, or not a readable one).
    """
    return int(load_checkpoint(run, map_location="cpu")["step"])


def load_world_model(path: str | Path, *, device: str | torch.device | None = None) -> torch.nn.Module:
    """Rebuild a trained world model (EVF or SAVP) from a run directory or checkpoint, in eval mode."""

    device = resolve_device(device)
    state = load_checkpoint(path, map_location=device)
    model = make_world_model(**world_model_hparams(state["model_hparams"]))
    model.load_state_dict(state["model"])
    return model.to(device).eval()


def world_model_hparams(saved: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's model hparams with the defaults of options added after it was written.

    Raises:
        ValueError: naming options that :func:`~evf_rl.modules.make_world_model` does not take.
    """
    defaults = world_model_defaults()
    unknown = sorted(set(saved) - set(inspect.signature(make_world_model).parameters))
    if unknown:
        raise ValueError(f"model hparams {unknown}: not options of make_world_model (a newer evf-rl's checkpoint?)")
    return {**{k: v for k, v in defaults.items() if k not in saved}, **saved}
