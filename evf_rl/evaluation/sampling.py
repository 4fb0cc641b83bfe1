"""Drawing N samples per clip and scoring them per step: single, mean-over-N and best-of-N, and one
method's results entry over every clip of an evaluation (:func:`score_method`).

Dimension legend: ``B`` query clips of one object, ``k`` samples per call, ``C`` context frames,
``K`` predicted frames, ``3, H, W`` RGB frames.

Reference: paper §Experiments (best of N prior samples, per-step curves; SAVP's evaluation).
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Callable, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from evf_rl.adaptation.finetune import finetune
from evf_rl.evaluation.methods import Method
from evf_rl.evaluation.metrics import DEFAULT_PSNR_MAX_DB, check_finite, to_float_image
from evf_rl.evaluation.prediction_settings import EvaluateSettings
from evf_rl.evaluation.video import METRIC_MODES, per_step_metrics, summarize

__all__ = ["VARIANTS", "Sampler", "derive_seed", "finite_or_none", "make_draw", "model_kind", "score_method",
           "step_metrics"]

logger = logging.getLogger(__name__)

#: The per-clip values kept for every method and horizon: the first sample, the mean over N, best of N.
VARIANTS = ("single", "mean_over_n", "best")


# ------------------------------------------------------------------------------------- utilities


def model_kind(model: torch.nn.Module | None) -> str | None:
    """A world model's kind (``"evf"``, ``"savp"``, ``"oracle"``, ...): ``hparams["kind"]``, else its ``kind``
    attribute; ``None`` for no model (copy-last-frame) or a model that names none."""
    if model is None:
        return None
    hparams = getattr(model, "hparams", None)
    if isinstance(hparams, dict) and "kind" in hparams:
        return str(hparams["kind"])
    kind = getattr(model, "kind", None)
    return str(kind) if kind is not None else None


def derive_seed(*ints: int) -> int:
    """A 32-bit seed derived from ``ints`` (``numpy.random.SeedSequence``): the evaluation's seed, an object
    and a purpose (1 prior samples, 2 finetuning, 3 support swap) give independent, reproducible streams."""
    return int(np.random.SeedSequence([int(i) for i in ints]).generate_state(1, np.uint32)[0])


def finite_or_none(x: float) -> float | None:
    """``x`` as a float, or ``None`` when it is not finite (what ``results.json`` writes as ``null``)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _summary_dict(s: Any) -> dict[str, Any]:
    return {
        "per_step_mean": [finite_or_none(v) for v in s.mean.tolist()],
        "per_step_se": [finite_or_none(v) for v in s.se.tolist()],
        "mean": finite_or_none(s.mean_over_steps),
        "mean_se": finite_or_none(s.se_over_steps),
        "last": finite_or_none(s.last),
        "last_se": finite_or_none(s.last_se),
        "num_clips": s.num_clips,
    }


def step_metrics(samples: torch.Tensor, target: torch.Tensor, metrics: Sequence[str], lpips_model) -> dict:
    """Per-step metrics of ``samples`` ``[B, k, K, 3, H, W]`` against ``target`` ``[B, K, 3, H, W]``
    -> metric -> ``[B, k, K]`` float64 on the CPU (the conventions of :func:`best_of_n`: PSNR clamped at
    :data:`DEFAULT_PSNR_MAX_DB`).

    Raises:
        ValueError: ``samples`` of another shape, or a non-finite metric value.
    """

    b, k = samples.shape[:2]
    expected = (b, k, *target.shape[1:])
    if not isinstance(samples, torch.Tensor) or tuple(samples.shape) != expected:
        got = tuple(samples.shape) if isinstance(samples, torch.Tensor) else type(samples).__name__
        raise ValueError(f"predictions must be [B, k, K, 3, H, W] = {expected}, got {got}")
    samples = to_float_image(samples.detach(), name="predictions")
    values = per_step_metrics(samples, to_float_image(target, name="target").to(samples.device), metrics,
                              lpips_model=lpips_model, psnr_max_db=DEFAULT_PSNR_MAX_DB, metric_chunk=256)
    out = {}
    for m, v in values.items():
        v = v.detach().to(torch.float64).cpu()
        check_finite(v, name=f"{m} of the predictions")
        out[m] = v
    return out


class Sampler:
    """Draws the ``N`` prior samples of one batch ``chunk`` at a time and scores each once.

    Keeps, per clip and metric, the first sample's per-step values (single sample), the sum over
    samples (mean over N) and, for every horizon, the best-of-N choice on that horizon's frames
    (the rule of :func:`~evf_rl.evaluation.best_of_n`: best time average, strictly better replaces,
    so ties keep the lowest index); also the frames of the best-PSNR sample on all ``K`` frames.

    Args:
        draw: ``draw(k, generator) -> [B, k, K, 3, H, W]`` float in [0, 1] (:func:`make_draw`).
        target: ``[B, K, 3, H, W]`` uint8 ground truth of the predicted frames.
        metrics: metric names (:func:`step_metrics`); ``lpips_model`` serves ``"lpips"``.
        horizons: the frame counts the best of N is chosen on (each ``<= K``).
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
        """Draws and scores samples ``chunk`` at a time until ``num_samples`` are done."""
        while self.done < num_samples:
            self.step(min(chunk, num_samples - self.done), generator)

    def step(self, k: int, generator: torch.Generator | None = None) -> None:
        """Draws ``k`` more samples and folds their scores into the running values."""
        with torch.no_grad():
            s = self.draw(k, generator)  # [B, k, K, 3, H, W] in [0, 1]
            values = step_metrics(s, self.target, self.metrics, self.lpips_model)  # metric -> [B, k, K]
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


def make_draw(model: torch.nn.Module | None, td: TensorDict, context_frames: int):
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
    oracle = model_kind(model) == "oracle"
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


# ------------------------------------------------------------------------------- one method's scores


def score_method(method: Method, *, settings: EvaluateSettings, objects: Sequence[int], batches: dict[int, TensorDict],
                 queries: dict[int, np.ndarray], context_frames: int, horizons: tuple[int, ...],
                 metrics: Sequence[str], lpips_model, gif_objects: Sequence[int], device: torch.device,
                 bar: Any) -> tuple[dict[str, Any], dict[Any, np.ndarray], list[torch.Tensor]]:
    """One method of ``evf-rl evaluate`` on every clip: finetuned once per object on its support set when it
    adapts (SAVP-F, SAVP-MAML), then ``settings.samples`` prior samples per clip (one for copy-last-frame)
    scored by a :class:`Sampler`.

    Args:
        method: the method (its model, ``None`` for copy-last-frame).
        settings: the evaluation's settings (samples, chunk, seed, finetuning steps and rate, support size).
        objects: the evaluated objects, in order; ``batches[o]`` holds the query clips ``queries[o]`` of
            object ``o`` with its support set.
        context_frames: ``C``; the clips hold ``C + horizons[-1]`` frames.
        horizons: sorted; each is scored on the first ``h`` predicted frames.
        metrics: the metric names; ``lpips_model`` serves ``"lpips"``.
        gif_objects: objects whose first clip's best-PSNR sample is returned for the GIF.
        device: where the models run.
        bar: a tqdm bar, advanced by the clips scored.

    Returns:
        ``(entry, values, gif_frames)``: the method's ``results.json`` entry (best-of-N ``metrics``,
        ``single_sample``, ``mean_over_n`` at the longest horizon and per horizon, ``per_clip`` values,
        wall time); per-clip time averages ``(horizon, variant, metric) -> [clips]`` and
        ``("per_step", metric) -> [clips, K]`` (the single sample's, for the paired statistics); and the
        GIF rows ``[C + K, 3, H, W]`` of ``gif_objects``.
    """
    s, C, dev = settings, context_frames, device
    t0 = time.perf_counter()
    finetune_s = 0.0
    vals: dict[tuple[int, str, str], list[torch.Tensor]] = {
        (h, v, k): [] for h in horizons for v in VARIANTS for k in metrics}
    idx: dict[tuple[int, str], list[torch.Tensor]] = {(h, k): [] for h in horizons for k in metrics}
    gif_frames = []
    n = 1 if method.model is None else s.samples
    for o in objects:
        bar.set_postfix(method=method.label, object=o)
        td = batches[o].to(dev)
        model = method.model
        if method.adapts:
            tf = time.perf_counter()
            sup = TensorDict({"pixels": td["support", "pixels"][0], "action": td["support", "action"][0]},
                             batch_size=[s.support_size])
            beta = (method.config.get("loss") or {}).get("beta")
            gen_ft = torch.Generator(device=dev).manual_seed(derive_seed(s.seed, o, 2))
            model = finetune(model, sup, steps=s.finetune_steps, lr=s.finetune_lr, beta=beta,
                             generator=gen_ft, progress=False)
            finetune_s += time.perf_counter() - tf
        target = td["query", "pixels"][:, C:]
        sampler = Sampler(make_draw(model, td, C), target, metrics, lpips_model, horizons)
        gen = torch.Generator(device=dev).manual_seed(derive_seed(s.seed, o, 1))
        sampler.run(n, chunk=s.chunk, generator=gen)
        for h in horizons:
            for k in metrics:
                for v in VARIANTS:
                    vals[h, v, k].append(sampler.values(v, k, h))
                idx[h, k].append(sampler.best_index[h, k])
        if o in gif_objects:
            gif_frames.append(torch.cat([td["query", "pixels"][0, :C].cpu(), sampler.best_frames[0]]))
        bar.update(len(queries[o]))
        del model
    wall = time.perf_counter() - t0
    cat = {key: torch.cat(v) for key, v in vals.items()}
    blocks = {h: _horizon_block(cat, idx, h, metrics, longest=h == horizons[-1]) for h in horizons}
    entry: dict[str, Any] = {
        "base": method.base,
        "run": str(method.run) if method.run is not None else None,
        "num_samples": n,
        "finetuned": method.adapts,
        **blocks[horizons[-1]],
        "horizons": {str(h): b for h, b in blocks.items()},
        "wall_time_s": wall,
        "finetune_time_s": finetune_s,
    }
    logger.info("%s: %.1f s (finetuning %.1f s)", method.label, wall, finetune_s)
    values = {key: v.mean(1).numpy() for key, v in cat.items()}
    values.update({("per_step", k): cat[horizons[-1], "single", k].numpy() for k in metrics})  # [clips, K]
    return entry, values, gif_frames


def _horizon_block(cat: dict[tuple[int, str, str], torch.Tensor], idx: dict[tuple[int, str], list[torch.Tensor]],
                   h: int, metrics: Sequence[str], *, longest: bool) -> dict[str, Any]:
    """One horizon's summaries and per-clip values (at the longest, also the single sample's per frame)."""
    return {
        "metrics": {k: _summary_dict(summarize(cat[h, "best", k])) for k in metrics},
        "single_sample": {k: _summary_dict(summarize(cat[h, "single", k])) for k in metrics},
        "mean_over_n": {k: _summary_dict(summarize(cat[h, "mean_over_n", k])) for k in metrics},
        "per_clip": {k: {"best": [finite_or_none(x) for x in cat[h, "best", k].mean(1).tolist()],
                         "single": [finite_or_none(x) for x in cat[h, "single", k].mean(1).tolist()],
                         "mean_over_n": [finite_or_none(x) for x in cat[h, "mean_over_n", k].mean(1).tolist()],
                         "best_index": torch.cat(idx[h, k]).tolist(),
                         **({"single_per_step": [[finite_or_none(x) for x in row]
                                                 for row in cat[h, "single", k].tolist()]} if longest else {})}
                 for k in metrics},
    }
