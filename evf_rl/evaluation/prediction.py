"""Video-prediction evaluation of trained runs and baselines on identical clips (``evf-rl evaluate``).

Dimension legend: ``B`` query clips of one object, ``N`` prior samples, ``k`` samples per call,
``C`` context frames, ``K`` predicted frames (the longest horizon), ``L = C + K`` clip length,
``M`` support clips, ``T_s`` support length, ``3, H, W`` RGB frames, ``Dc`` context size, ``P``
hidden properties.

Protocol (paper §Experiments; SAVP's evaluation: best of N prior samples, per-step curves):

- **Methods.** Every run directory is read from its checkpoint: ``kind="evf"`` gives ``"EVF"``;
  ``kind="oracle"`` gives ``"oracle"`` (c = the object's true hidden properties, the upper bound of
  any context); ``kind="savp"`` trained plainly (``config.meta.algorithm == "none"``) gives
  ``"SAVP"`` and ``"SAVP-F"`` (finetuned on the object's support set); ``kind="savp"`` meta-trained
  (``"maml"``/``"fomaml"``) gives ``"SAVP-MAML"``, finetuned the same way as SAVP-F, as the paper
  says. ``"copy-last-frame"`` (the last context frame repeated; deterministic, so ``N = 1``) is
  always added. Labels that occur twice get the run directory's name appended.
- **Identical data.** Per object of the split, one support set ``S`` of ``M`` clips of ``T_s``
  frames (the first ``M`` non-overlapping clips of :meth:`EpisodicDataset.clips`) and up to
  ``clips_per_object`` query clips of ``L`` frames outside the support clips' span (a seeded
  uniform draw among sets of disjoint placements, :meth:`EpisodicDataset.support_for`), all
  pairwise disjoint and never crossing a segment start. The same ``S`` is EVF's experience and
  SAVP-F's / SAVP-MAML's finetuning data (finetuned once per object, not per clip). The models see
  only the ``C`` context frames and all ``L - 1`` actions of a query, so ``K`` may exceed the
  training length (stitched pushes); the oracle also gets ``"object_properties"`` and the object
  pose of the ``C`` context frames (never a future frame).
- **Samples.** ``N`` prior samples per clip (batched, ``chunk`` at a time), each scored once per
  predicted frame. Three numbers per clip and metric, each the time average over the predicted
  frames: **best of N** (the SAVP protocol of :func:`~evf_rl.evaluation.best_of_n`: per clip and
  per metric the sample with the best time-averaged value, lowest index on ties), **single sample**
  (the first seeded sample: no selection by the ground truth) and **mean over N** (the mean of
  the N samples' values). Every horizon ``h`` of ``horizons`` is scored on the first ``h``
  predicted frames of the same predictions (best of N chosen on those ``h`` frames).
- **Paired differences.** Every method minus SAVP on the same clips (per-clip differences of the
  time-averaged values), with the mean and a percentile-bootstrap interval over clips
  (:func:`~evf_rl.evaluation.statistics.paired_bootstrap_ci`); with an EVF and an oracle run also
  EVF's share of the oracle's gain, ``(EVF - SAVP) / (oracle - SAVP)``
  (:func:`~evf_rl.evaluation.statistics.share_of_gain`).
- **Support swap** (EVF and oracle runs; SAVP as a control whose drop must be exactly 0): one
  seeded sample per clip of object A predicted from (a) A's own support set, (b) the support set
  of A's look-alike twin (another object of the split with the same ``family``, ``params``,
  ``rgba`` and ``half_height``, so it looks the same in every frame but has other hidden
  properties; its support set drawn the same way as A's) and (c) that of a random other object
  (seeded, not A's twin), with the same random draws in all three so that only the context
  differs. For the oracle the swap replaces ``"object_properties"``. Reported: the paired drops
  ``own - twin`` and ``own - random`` with their intervals.
- **Summaries.** Per predicted step mean ± s.e. over clips, the mean over predicted frames and the
  last frame (:func:`~evf_rl.evaluation.summarize`).
- **Context embeddings** (EVF runs only): the ``loc`` of ``E(c|S)`` of ``retrieval_sets`` disjoint
  support sets per object, drawn in a t-SNE coloured by family and by the hidden property, and
  nearest-neighbour retrieval scores (:func:`~evf_rl.evaluation.retrieval_scores`).

Outputs in ``out/``, results before pictures: ``results.json`` and ``results.md`` are written
(atomically) before any plot is drawn; then ``curves.png`` (best of N, x = 1-based frame number,
dashed line at the training clip length), ``predictions.gif`` (ground truth and each method's
best-PSNR sample, context frames prepended) and ``tsne.png``. A plot that fails logs a warning
naming it and the reason, is noted in ``notes`` and leaves the results in place.

Reference: paper §Experiments (Omnipush: Fig. 4 curves, Fig. 3 qualitative, Fig. 6 t-SNE).
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from evf_rl.utils.io import directory_lock
from evf_rl.checkpoints import resolve_device
from evf_rl.data import EpisodicDataset
from evf_rl.evaluation.clips import select_clips
from evf_rl.evaluation.comparisons import paired_differences, support_swap
from evf_rl.evaluation.embeddings import context_embeddings
from evf_rl.evaluation.lpips import load_lpips
from evf_rl.evaluation.methods import Method as _Method
from evf_rl.evaluation.methods import methods_from_runs
from evf_rl.evaluation.prediction_report import draw_plots, write_results
from evf_rl.evaluation.prediction_settings import EvaluateSettings
from evf_rl.evaluation.sampling import model_kind, score_method
from evf_rl.settings import add_arguments_from, settings_from_arguments

__all__ = ["METHOD_NAMES", "EvaluateSettings", "add_arguments", "evaluate_prediction", "main", "select_clips"]

logger = logging.getLogger(__name__)

#: Base labels of the methods :func:`evaluate_prediction` can evaluate.
METHOD_NAMES = ("EVF", "oracle", "SAVP", "SAVP-F", "SAVP-MAML", "copy-last-frame")
_METRICS = ("psnr", "ssim", "lpips")
_DEFAULT_CONTEXT = 2
_DEFAULT_SUPPORT_LENGTH = 12  # FRAMES_PER_PUSH: one push per support video


# ---------------------------------------------------------------------------------------- methods


def _evaluate_bases(kind: str | None, algorithm: str, run: Path) -> list[str]:
    """evaluate's methods of a run: an EVF, an oracle, SAVP (and SAVP-F from it), or SAVP-MAML."""
    if kind == "evf":
        return ["EVF"]
    if kind == "oracle" and algorithm == "none":
        return ["oracle"]
    if kind == "savp" and algorithm == "none":
        return ["SAVP", "SAVP-F"]
    if kind == "savp" and algorithm in ("maml", "fomaml"):
        return ["SAVP-MAML"]
    raise ValueError(f"{run}: cannot evaluate model kind {kind!r} with meta algorithm {algorithm!r}")


def _methods_from_runs(runs: Sequence[str | os.PathLike], *, device: torch.device) -> list[_Method]:
    return methods_from_runs(runs, device=device, bases=_evaluate_bases)


# ------------------------------------------------------------------------------------ evaluation


def evaluate_prediction(settings: EvaluateSettings | None = None, /, **overrides: Any) -> dict[str, Any]:
    """Evaluates EVF / oracle / SAVP / SAVP-F / SAVP-MAML / copy-last-frame on identical clips (module docstring).

    Args:
        settings: data, runs, clips and protocol (:class:`EvaluateSettings`; its fields document every
            option). Without it, the keyword ``overrides`` build one (``data`` and ``out`` are required).
        **overrides: fields of :class:`EvaluateSettings` replacing those of ``settings``.

    Returns:
        The ``results.json`` content: ``"protocol"``, ``"clips"``, ``"support"``, ``"methods"``
        (label -> best-of-N ``metrics``, ``single_sample``, ``mean_over_n`` summaries at the longest
        horizon, ``per_clip`` values, ``horizons`` (the same per horizon), wall time), ``"paired"``
        (differences to SAVP, share of the oracle's gain), ``"swap"``, ``"retrieval"``,
        ``"notes"``, ``"files"``, ``"wall_time_s"``.

    Raises:
        ValueError: a setting out of range, mismatched runs (context frames, image size), an unknown
            method name, an oracle run on a dataset without hidden properties, or no object with room
            for a support set and a query clip.

    Examples:
        >>> res = evaluate_prediction(data="data/demo", runs=["runs/evf", "runs/savp"], out="eval")  # doctest: +SKIP
        >>> res["paired"]["horizons"]["10"]["single"]["psnr"]["EVF - SAVP"]["mean"]  # doctest: +SKIP
    """
    s = EvaluateSettings(**overrides) if settings is None else replace(settings, **overrides)
    horizons = _check(s)
    if s.threads is not None:
        torch.set_num_threads(s.threads)
    with directory_lock(s.out, purpose="evf-rl evaluate"):
        return _evaluate(s, horizons)


def _horizons(horizon: int | Sequence[int]) -> tuple[int, ...]:
    hs = [horizon] if isinstance(horizon, (int, np.integer)) and not isinstance(horizon, bool) else list(horizon)
    if not hs or any(not isinstance(h, (int, np.integer)) or isinstance(h, bool) or h < 1 for h in hs):
        raise ValueError(f"horizon must be a positive int or a non-empty list of them, got {horizon!r}")
    return tuple(sorted({int(h) for h in hs}))


def _check(s: EvaluateSettings) -> tuple[int, ...]:
    """Checks the settings' ranges; returns the sorted horizons."""
    horizons = _horizons(s.horizon)
    for name in ("samples", "clips_per_object", "support_size", "chunk", "bootstrap_resamples"):
        v = getattr(s, name)
        if not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    if s.finetune_steps < 0 or s.retrieval_sets < 0:
        raise ValueError(f"finetune_steps and retrieval_sets must be >= 0, got {s.finetune_steps}, "
                         f"{s.retrieval_sets}")
    if not 0.0 < float(s.confidence) < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {s.confidence!r}")
    return horizons


def _select_methods(s: EvaluateSettings, dev: torch.device) -> list[_Method]:
    """The runs' methods and copy-last-frame, restricted to ``s.methods``."""
    all_methods = _methods_from_runs(list(s.runs), device=dev)
    all_methods.append(_Method(label="copy-last-frame", base="copy-last-frame"))
    if s.methods is None:
        return all_methods
    wanted = set(s.methods)
    known = {m.label for m in all_methods} | {m.base for m in all_methods}
    unknown = sorted(wanted - known)
    if unknown:
        raise ValueError(f"methods: unknown {unknown}; available {sorted(known)}")
    return [m for m in all_methods if m.label in wanted or m.base in wanted]


def _open_dataset(s: EvaluateSettings, models: list[_Method], K: int, notes: list[str]
                  ) -> tuple[Any, int, int, set[int]]:
    """The dataset at the models' size; returns it, C, the support length and the training clip lengths."""
    contexts = {int(m.model.context_frames) for m in models}
    if len(contexts) > 1:
        raise ValueError(f"runs disagree on context_frames {sorted(contexts)}: evaluate them separately")
    C = contexts.pop() if contexts else _DEFAULT_CONTEXT
    support_length = s.support_length
    if support_length is None:
        lengths = {int((m.config.get("data") or {}).get("support_length", _DEFAULT_SUPPORT_LENGTH)) for m in models}
        support_length = max(lengths) if lengths else _DEFAULT_SUPPORT_LENGTH
        if len(lengths) > 1:
            notes.append(f"runs trained with support lengths {sorted(lengths)}; evaluated with the max, {support_length}")
    train_lengths = {int((m.config.get("data") or {}).get("clip_length", 0)) for m in models} - {0}
    sizes = {int(m.model.image_size) for m in models}
    if len(sizes) > 1:
        raise ValueError(f"runs disagree on image_size {sorted(sizes)}: evaluate them separately")
    # frames are area-downsampled at load when the models are smaller than the stored data
    dataset = EpisodicDataset(s.data, split=s.split, clip_length=C + K, support_size=0,
                              support_length=support_length, with_actions=True, seed=s.seed,
                              support_exclude=s.support_exclude,
                              image_size=sizes.pop() if sizes else None)
    for m in models:
        if m.model.image_size != dataset.image_size or m.model.action_dim != dataset.action_dim:
            raise ValueError(
                f"{m.run}: model expects {m.model.image_size}px frames and {m.model.action_dim}-d actions, "
                f"dataset {s.data} has {dataset.image_size}px and {dataset.action_dim}-d"
            )
        if model_kind(m.model) == "oracle" and not getattr(dataset, "properties_dim", 0):
            raise ValueError(f"{m.run}: an oracle run needs a dataset whose objects record hidden properties; "
                             f"{s.data} has none")
    return dataset, C, support_length, train_lengths


def _choose_clips(s: EvaluateSettings, dataset: Any, L: int, support_length: int, notes: list[str]):
    """Support sets and query clips per object; returns ``support, queries, objects``."""
    support, queries, skipped = select_clips(dataset, clip_length=L, support_size=s.support_size,
                                             support_length=support_length, clips_per_object=s.clips_per_object,
                                             seed=s.seed)
    for oid, why in skipped.items():
        logger.warning("object %d skipped: %s", oid, why)
        notes.append(f"object {oid} skipped: {why}")
    objects = sorted(queries)[:s.max_objects]
    if not objects:
        raise ValueError(f"{s.data}: no {s.split!r} object has room for {s.support_size} support clips of "
                         f"{support_length} frames and one {L}-frame query clip; lower support_size or horizon")
    short = {o: len(queries[o]) for o in objects if len(queries[o]) < s.clips_per_object}
    if short:
        notes.append(f"{len(short)} of {len(objects)} objects have fewer than {s.clips_per_object} query clips "
                     f"of {L} frames (object: clips) {short}")
    return support, queries, objects


def _protocol(s: EvaluateSettings, *, horizons, C, support_length, train_lengths, clip_list, objects, metrics,
              do_swap, dev) -> dict[str, Any]:
    K = horizons[-1]
    return {
        "split": s.split,
        "num_samples": s.samples,
        "horizon": K,
        "horizons": list(horizons),
        "context_frames": C,
        "clip_length": C + K,
        "train_clip_length": max(train_lengths) if train_lengths else None,
        "clips": len(clip_list),
        "objects": len(objects),
        "clips_per_object": s.clips_per_object,
        "support_size": s.support_size,
        "support_length": support_length,
        "finetune_steps": s.finetune_steps,
        "finetune_lr": s.finetune_lr,
        "seed": s.seed,
        "metrics": list(metrics),
        "best_of_n": "per clip and per metric, the sample with the best time-averaged value (SAVP)",
        "single_sample": "the first seeded prior sample of each clip (no selection)",
        "mean_over_n": "per clip, the mean over the N samples of the time-averaged value",
        "per_clip": "time averages over the horizon's predicted frames, in the order of 'clips' (and, at the "
                    "longest horizon, 'single_per_step': the single sample's value at every predicted frame)",
        "paired": "per-clip differences to SAVP on the same clips; mean and percentile-bootstrap interval",
        "bootstrap": {"num_resamples": s.bootstrap_resamples, "confidence": float(s.confidence), "seed": s.seed},
        "swap": do_swap,
        "psnr": "whole-frame, clamped at 100 dB",
        "lpips": "AlexNet v0.1 distance, lower is better",
        "device": str(dev),
    }


@dataclass
class _Data:
    """What one evaluation scores: the dataset, the frame counts, the metrics and every object's clips."""

    dataset: Any
    C: int  # context frames
    support_length: int
    train_lengths: set[int]
    metrics: tuple[str, ...]
    lpips_model: Any
    support: dict[int, np.ndarray]  # object -> support starts [M]
    queries: dict[int, np.ndarray]  # object -> query starts
    objects: list[int]
    clip_list: list[dict[str, int]]
    gif_objects: list[int]
    batches: dict[int, TensorDict]  # object -> its query clips with its support set


def _evaluate(s: EvaluateSettings, horizons: tuple[int, ...]) -> dict[str, Any]:
    """:func:`evaluate_prediction` once its settings are checked and ``out`` is locked."""
    t_total = time.perf_counter()
    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    dev = resolve_device(s.device)
    notes: list[str] = []
    all_methods = _select_methods(s, dev)
    data = _load_data(s, [m for m in all_methods if m.model is not None], horizons[-1], dev, notes)
    method_results, per_clip_values, gif_rows = _score_methods(s, all_methods, data, horizons, dev)

    boot = dict(num_resamples=s.bootstrap_resamples, confidence=float(s.confidence), seed=s.seed)
    paired = paired_differences(all_methods, per_clip_values, horizons=horizons, metrics=data.metrics, notes=notes,
                                **boot)
    do_swap, swap_results = _swap(s, all_methods, data, horizons, dev, notes, boot)
    retrieval, tsne_jobs = context_embeddings(
        [m for m in all_methods if m.base == "EVF"], data.dataset, data.objects, out=out, device=dev,
        support_size=s.support_size, support_length=data.support_length, retrieval_sets=s.retrieval_sets,
        seed=s.seed, notes=notes,
    )

    results: dict[str, Any] = {
        "protocol": _protocol(s, horizons=horizons, C=data.C, support_length=data.support_length,
                              train_lengths=data.train_lengths, clip_list=data.clip_list, objects=data.objects,
                              metrics=data.metrics, do_swap=do_swap, dev=dev),
        "clips": data.clip_list,
        "support": {str(o): data.support[o].tolist() for o in data.objects},
        "methods": method_results,
        "paired": paired,
        "swap": swap_results,
        "retrieval": retrieval,
        "notes": notes,
        "files": {"results": str(out / "results.json"), "table": str(out / "results.md")},
    }
    # Results before pictures: the numbers are on disk before any plot is attempted.
    results["wall_time_s"] = time.perf_counter() - t_total
    write_results(out, results)

    files = draw_plots(results, method_results, gif_rows, tsne_jobs, out=out, metrics=data.metrics, C=data.C,
                       train_lengths=data.train_lengths, samples=s.samples, split=s.split, seed=s.seed, notes=notes)
    results["files"].update(files)
    results["wall_time_s"] = time.perf_counter() - t_total
    write_results(out, results)
    return results


def _load_data(s: EvaluateSettings, models: list[_Method], K: int, dev: torch.device, notes: list[str]) -> _Data:
    """The dataset at the models' size, the metrics it allows (and the LPIPS network), and every object's
    support set and query clips, loaded."""
    dataset, C, support_length, train_lengths = _open_dataset(s, models, K, notes)
    L = C + K
    if "psnr" not in s.metrics:
        raise ValueError(f"metrics: psnr is required (the paired tables and the swaps read it), got {list(s.metrics)}")
    metrics = tuple(m for m in _METRICS if m in s.metrics)  # in the table's order
    if "lpips" in metrics and dataset.image_size < 32:
        metrics = tuple(m for m in metrics if m != "lpips")
        notes.append(f"LPIPS skipped: {dataset.image_size}px frames are below AlexNet's 31px minimum")
    lpips_model = load_lpips(s.lpips_weights, device=dev) if "lpips" in metrics else None
    support, queries, objects = _choose_clips(s, dataset, L, support_length, notes)
    clip_list = [{"object_id": int(o), "start": int(st), "length": L} for o in objects for st in queries[o]]
    batches = {o: dataset.load([o] * len(queries[o]), queries[o], [support[o]] * len(queries[o]),
                               clip_length=L, support_length=support_length) for o in objects}
    return _Data(dataset=dataset, C=C, support_length=support_length, train_lengths=train_lengths, metrics=metrics,
                 lpips_model=lpips_model, support=support, queries=queries, objects=objects, clip_list=clip_list,
                 gif_objects=objects[: max(int(s.gif_clips), 0)], batches=batches)


def _score_methods(s: EvaluateSettings, all_methods: list[_Method], data: _Data, horizons: tuple[int, ...],
                   dev: torch.device) -> tuple[dict[str, Any], dict[str, dict], dict[str, torch.Tensor]]:
    """Every method on every clip (:func:`~evf_rl.evaluation.sampling.score_method`); returns the methods'
    results entries, their per-clip values and the GIF rows (ground truth first)."""
    method_results: dict[str, Any] = {}
    per_clip_values: dict[str, dict[tuple[int, str, str], np.ndarray]] = {}
    gif_rows: dict[str, torch.Tensor] = {
        "ground truth": torch.stack([data.batches[o]["query", "pixels"][0] for o in data.gif_objects])
    } if data.gif_objects else {}
    bar = tqdm(total=len(all_methods) * len(data.clip_list), disable=None if s.progress is None else not s.progress,
               desc="evaluate", unit="clip", dynamic_ncols=True)
    try:
        for meth in all_methods:
            entry, values, gif_frames = score_method(
                meth, settings=s, objects=data.objects, batches=data.batches, queries=data.queries,
                context_frames=data.C, horizons=horizons, metrics=data.metrics, lpips_model=data.lpips_model,
                gif_objects=data.gif_objects, device=dev, bar=bar)
            method_results[meth.label], per_clip_values[meth.label] = entry, values
            if gif_frames:
                gif_rows[meth.label] = torch.stack(gif_frames)
    finally:
        bar.close()
    return method_results, per_clip_values, gif_rows


def _swap(s: EvaluateSettings, all_methods: list[_Method], data: _Data, horizons: tuple[int, ...],
          dev: torch.device, notes: list[str], boot: dict[str, Any]) -> tuple[bool, dict[str, Any]]:
    """The support-swap test of the EVF and oracle methods, SAVP as its control (unless ``s.swap`` is False)."""
    swap_methods = [m for m in all_methods if m.base in ("EVF", "oracle")]
    do_swap = bool(swap_methods) if s.swap is None else bool(s.swap)
    if not do_swap:
        return False, {"note": "not run" + (" (no EVF or oracle method)" if not swap_methods else " (swap=False)")}
    controls = [m for m in all_methods if m.base == "SAVP"]
    return True, support_swap(
        swap_methods + controls, data.dataset, data.objects, data.batches, data.queries, support_size=s.support_size,
        support_length=data.support_length, C=data.C, horizons=horizons, metrics=data.metrics,
        lpips_model=data.lpips_model, seed=s.seed, device=dev, notes=notes, boot=boot,
    )


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the ``evaluate`` options to ``parser`` (used by ``evf-rl evaluate``): one per
    :class:`EvaluateSettings` field."""
    return add_arguments_from(parser, EvaluateSettings)


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs :func:`evaluate_prediction` from parsed :func:`add_arguments` options; returns its results."""
    results = evaluate_prediction(settings_from_arguments(EvaluateSettings, args))
    logger.info("wrote %s", results["files"]["table"])
    return results
