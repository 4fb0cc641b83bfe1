"""Drawing N samples per clip and scoring them per step: single, mean-over-N and best-of-N."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from evf_rl.utils.io import atomic_write_text
from evf_rl.evaluation.metrics import (
    DEFAULT_PSNR_MAX_DB,
    _finite_or_raise,
    to_float_image,
)
from evf_rl.evaluation.video import METRIC_MODES, _per_step_metrics

_VARIANTS = ("single", "mean_over_n", "best")  # per-clip values kept for every method and horizon



# ------------------------------------------------------------------------------------- utilities


def _model_kind(model: torch.nn.Module | None) -> str | None:
    if model is None:
        return None
    hparams = getattr(model, "hparams", None)
    if isinstance(hparams, dict) and "kind" in hparams:
        return str(hparams["kind"])
    kind = getattr(model, "kind", None)
    return str(kind) if kind is not None else None


def _derive_seed(*ints: int) -> int:
    return int(np.random.SeedSequence([int(i) for i in ints]).generate_state(1, np.uint32)[0])


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _summary_dict(s: Any) -> dict[str, Any]:
    return {
        "per_step_mean": [_num(v) for v in s.mean.tolist()],
        "per_step_se": [_num(v) for v in s.se.tolist()],
        "mean": _num(s.mean_over_steps),
        "mean_se": _num(s.se_over_steps),
        "last": _num(s.last),
        "last_se": _num(s.last_se),
        "num_clips": s.num_clips,
    }


def _step_metrics(samples: torch.Tensor, target: torch.Tensor, metrics: Sequence[str], lpips_model) -> dict:
    """Per-step metrics of ``samples`` ``[B, k, K, 3, H, W]`` against ``target`` ``[B, K, 3, H, W]``
    -> metric -> ``[B, k, K]`` float64 on the CPU (the conventions of :func:`best_of_n`)."""

    b, k = samples.shape[:2]
    expected = (b, k, *target.shape[1:])
    if not isinstance(samples, torch.Tensor) or tuple(samples.shape) != expected:
        got = tuple(samples.shape) if isinstance(samples, torch.Tensor) else type(samples).__name__
        raise ValueError(f"predictions must be [B, k, K, 3, H, W] = {expected}, got {got}")
    samples = to_float_image(samples.detach(), name="predictions")
    values = _per_step_metrics(samples, to_float_image(target, name="target").to(samples.device), metrics,
                               lpips_model=lpips_model, psnr_max_db=DEFAULT_PSNR_MAX_DB, metric_chunk=256)
    out = {}
    for m, v in values.items():
        v = v.detach().to(torch.float64).cpu()
        _finite_or_raise(v, name=f"{m} of the predictions")
        out[m] = v
    return out


class _Sampler:
    """Draws the ``N`` prior samples of one batch ``chunk`` at a time and scores each once.

    Keeps, per clip and metric, the first sample's per-step values (single sample), the sum over
    samples (mean over N) and, for every horizon, the best-of-N choice on that horizon's frames
    (the rule of :func:`~evf_rl.evaluation.best_of_n`: best time average, strictly better replaces,
    so ties keep the lowest index); also the frames of the best-PSNR sample on all ``K`` frames.
    """

    def __init__(self, draw: Callable, target: torch.Tensor, metrics: Sequence[str], lpips_model,
                 horizons: Sequence[int]) -> None:

        self.draw, self.target, self.metrics, self.lpips_model = draw, target, tuple(metrics), lpips_model
        self.horizons = tuple(horizons)
        b, K = target.shape[:2]
        self.sign = {m: 1.0 if METRIC_MODES[m] == "max" else -1.0 for m in self.metrics}
        self.single: dict[str, torch.Tensor] | None = None
        self.total = {m: torch.zeros(b, K, dtype=torch.float64) for m in self.metrics}
        self.best_score = {(h, m): torch.full((b,), -math.inf, dtype=torch.float64)
                           for h in self.horizons for m in self.metrics}
        self.best_index = {(h, m): torch.zeros(b, dtype=torch.int64) for h in self.horizons for m in self.metrics}
        self.best_steps = {(h, m): torch.zeros(b, h, dtype=torch.float64) for h in self.horizons for m in self.metrics}
        self.best_frames = torch.zeros(target.shape, dtype=torch.uint8)
        self._frames_score = torch.full((b,), -math.inf, dtype=torch.float64)
        self.done = 0

    def run(self, num_samples: int, *, chunk: int, generator: torch.Generator | None) -> None:
        while self.done < num_samples:
            self.step(min(chunk, num_samples - self.done), generator)

    def step(self, k: int, generator: torch.Generator | None = None) -> None:
        with torch.no_grad():
            s = self.draw(k, generator)  # [B, k, K, 3, H, W] in [0, 1]
            values = _step_metrics(s, self.target, self.metrics, self.lpips_model)  # metric -> [B, k, K]
        b = s.shape[0]
        if self.single is None:
            self.single = {m: v[:, 0].clone() for m, v in values.items()}
        for m, v in values.items():
            self.total[m] += v.sum(1)
            for h in self.horizons:
                score = self.sign[m] * v[..., :h].mean(-1)  # [B, k]
                chunk_best, arg = score.max(dim=1)  # first maximum within the chunk
                better = chunk_best > self.best_score[h, m]
                self.best_score[h, m] = torch.where(better, chunk_best, self.best_score[h, m])
                self.best_index[h, m] = torch.where(better, arg + self.done, self.best_index[h, m])
                picked = v[..., :h].gather(1, arg.view(b, 1, 1).expand(b, 1, h)).squeeze(1)
                self.best_steps[h, m] = torch.where(better[:, None], picked, self.best_steps[h, m])
        if "psnr" in values:  # frames of the best sample on all K frames, for the GIF
            score, arg = values["psnr"].mean(-1).max(dim=1)
            better = score > self._frames_score
            if better.any():
                idx = better.nonzero().flatten()
                frames = s[idx.to(s.device), arg[idx].to(s.device)]
                self.best_frames[idx] = (frames.clamp(0, 1) * 255).round().to(torch.uint8).cpu()
                self._frames_score[idx] = score[idx]
        self.done += k

    def values(self, variant: str, metric: str, horizon: int) -> torch.Tensor:
        """``[B, horizon]`` per-step values of one variant (``"single"``, ``"mean_over_n"``, ``"best"``)."""
        if variant == "best":
            return self.best_steps[horizon, metric]
        if variant == "single":
            return self.single[metric][:, :horizon]
        return (self.total[metric] / self.done)[:, :horizon]


def _horizons(horizon: int | Sequence[int]) -> tuple[int, ...]:
    hs = [horizon] if isinstance(horizon, (int, np.integer)) and not isinstance(horizon, bool) else list(horizon)
    if not hs or any(not isinstance(h, (int, np.integer)) or isinstance(h, bool) or h < 1 for h in hs):
        raise ValueError(f"horizon must be a positive int or a non-empty list of them, got {horizon!r}")
    return tuple(sorted({int(h) for h in hs}))


def _atomic_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2))


def _make_draw(model: torch.nn.Module | None, td: TensorDict, context_frames: int):
    """``draw(k, generator) -> [B, k, K, 3, H, W]`` float in [0, 1]; models see only the context frames.

    Every model gets the query's ``C`` context frames, all its actions and the support set; an
    oracle (``hparams["kind"] == "oracle"``) also gets ``"object_properties"`` (its look-alike control
    ``"look_alike_properties"`` too) and the object pose
    of the context frames, ``("query", "object_pose")[:, :C]`` (its yaw at frame 0 turns the
    properties into the image frame). The learned models never see the hidden properties.
    """
    C = context_frames
    pixels = td["query", "pixels"]
    if model is None:  # copy-last-frame
        K = pixels.shape[1] - C

        def copy_last(k: int, generator: torch.Generator | None = None) -> torch.Tensor:
            last = pixels[:, C - 1].float().div(255.0)
            return last[:, None, None].expand(-1, k, K, *last.shape[1:]).contiguous()

        return copy_last

    keys = {name: getattr(model, name, default) for name, default in (
        ("pixels_key", ("query", "pixels")), ("action_key", ("query", "action")),
        ("support_pixels_key", ("support", "pixels")), ("support_action_key", ("support", "action")),
        ("pred_pixels_key", ("query", "pred_pixels")), ("properties_key", "object_properties"),
        ("object_pose_key", ("query", "object_pose")), ("look_alike_key", "look_alike_properties"))}
    oracle = _model_kind(model) == "oracle"
    if oracle and "object_properties" not in td.keys():
        raise ValueError("the oracle needs 'object_properties' in the batch (a dataset with hidden properties)")

    def imagine(k: int, generator: torch.Generator | None = None) -> torch.Tensor:
        inp = TensorDict(batch_size=td.batch_size, device=td.device)
        inp.set(keys["pixels_key"], pixels[:, :C])  # no ground truth beyond the context reaches the model
        inp.set(keys["action_key"], td["query", "action"])
        inp.set(keys["support_pixels_key"], td["support", "pixels"])
        inp.set(keys["support_action_key"], td["support", "action"])
        if oracle:
            inp.set(keys["properties_key"], td["object_properties"])
            if "look_alike_properties" in td.keys():  # written beside them, read by the look-alike control
                inp.set(keys["look_alike_key"], td["look_alike_properties"])
            inp.set(keys["object_pose_key"], td["query", "object_pose"][:, :C])
        pred = model.imagine(inp, num_samples=k, generator=generator).get(keys["pred_pixels_key"])
        return pred[:, :, C - 1:].clamp(0, 1)  # predictions of frames C..L-1

    return imagine


