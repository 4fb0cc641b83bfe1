"""Best-of-N evaluation of stochastic video predictions (the SAVP protocol) and its summaries.

Dimension legend: ``B`` clips in a batch, ``N`` prior samples, ``k`` samples drawn per call,
``T'`` predicted frames, ``3, H, W`` RGB frames.

Protocol (SAVP ``base_model.py`` / ``evaluate.py``, used by the EVF paper's curves):

1. Draw ``N`` (100 in the paper) prior samples of the predicted frames for every clip.
2. For every clip, sample and metric compute the per-step values ``[T']``.
3. **Per clip and per metric separately**, keep the sample whose value *averaged over time* is
   best (max for PSNR and SSIM, min for the LPIPS distance), and report that sample's per-step
   values. The three metrics may therefore come from different samples (an oracle, pitfall 15).
   Ties keep the lowest sample index.
4. Curves: per predicted step, mean over clips +- standard error (:func:`summarize`).

Choosing the best sample independently at each step is a different, more optimistic protocol; it
is computed only with ``oracle_per_step=True`` and reported under the separate keys
``"<metric>_oracle_per_step"``.

Samples are requested from the caller's model ``k = chunk`` at a time, their metrics computed and
only the running best kept, so the ``N`` samples are never held in memory together.
PSNR is clamped at ``psnr_max_db`` (default 100 dB) so that identical frames stay finite in the
averages; LPIPS is the distance (SAVP logs it negated).

Reference: paper §4 ("best of 100 samples", Fig. 4 curves); SAVP (Lee et al. 2018) evaluation.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Sequence

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from evf_rl.evaluation.lpips import LPIPS, load_lpips
from evf_rl.evaluation.metrics import (
    DEFAULT_PSNR_MAX_DB,
    check_finite,
    psnr,
    ssim,
    to_float_image,
)

__all__ = ["METRIC_MODES", "BestOfNResult", "Summary", "best_of_n", "per_step_metrics", "summarize"]

MetricName = Literal["psnr", "ssim", "lpips"]

#: Whether a larger ("max") or smaller ("min") value of each metric is better.
METRIC_MODES: dict[str, str] = {"psnr": "max", "ssim": "max", "lpips": "min"}


@dataclass
class BestOfNResult:
    """Outcome of :func:`best_of_n`.

    Attributes:
        values: metric name -> ``[B, T']`` per-step values of the sample chosen for that metric
            (``"psnr"``, ``"ssim"``, ``"lpips"``); with ``oracle_per_step=True`` also
            ``"<metric>_oracle_per_step"`` -> ``[B, T']`` best value at each step independently.
        indices: metric name -> ``[B]`` int64 index (in ``0..N-1``) of the chosen sample.
        num_samples: ``N``.
    """

    values: dict[str, torch.Tensor]
    indices: dict[str, torch.Tensor]
    num_samples: int

    def to_tensordict(self) -> TensorDict:
        """Returns a TensorDict ``[B]`` with ``values`` entries and ``"<metric>_index"`` entries."""
        data = dict(self.values)
        data.update({f"{k}_index": v for k, v in self.indices.items()})
        batch = next(iter(self.indices.values())).shape[:1]
        return TensorDict(data, batch_size=batch)


@dataclass
class Summary:
    """Mean and standard error over clips of per-step metric values.

    Attributes:
        mean: ``[T']`` mean over clips at each predicted step.
        se: ``[T']`` standard error ``std(ddof=1) / sqrt(num_clips)`` (NaN with one clip).
        mean_over_steps: mean over clips of each clip's time-averaged value (= ``mean.mean()``).
        se_over_steps: standard error of the per-clip time averages.
        last: mean at the last predicted frame.
        last_se: standard error at the last predicted frame.
        num_clips: number of clips.
    """

    mean: torch.Tensor
    se: torch.Tensor
    mean_over_steps: float
    se_over_steps: float
    last: float
    last_se: float
    num_clips: int = field(default=0)


def _se(x: torch.Tensor, dim: int = 0) -> torch.Tensor:
    n = x.shape[dim]
    if n < 2:
        return torch.full_like(x.select(dim, 0), float("nan"))
    return x.std(dim=dim, unbiased=True) / math.sqrt(n)


def summarize(values: torch.Tensor) -> Summary:
    """Per-step mean and standard error over clips, plus time-averaged and last-frame values.

    Args:
        values: ``[num_clips, T']`` per-clip per-step metric values (e.g. a
            :attr:`BestOfNResult.values` entry, or several batches concatenated along dim 0).

    Returns:
        A :class:`Summary` (float64 statistics).

    Raises:
        ValueError: on a wrong shape or non-finite values (clamp PSNR first).

    Examples:
        >>> s = summarize(torch.tensor([[1.0, 2.0], [3.0, 4.0]]))
        >>> s.mean.tolist(), s.se.tolist(), s.mean_over_steps, s.last
        ([2.0, 3.0], [1.0, 1.0], 2.5, 3.0)
    """
    if not isinstance(values, torch.Tensor) or values.dim() != 2 or values.numel() == 0:
        shape = tuple(values.shape) if isinstance(values, torch.Tensor) else type(values).__name__
        raise ValueError(f"values must be a non-empty tensor [num_clips, T'], got {shape}")
    check_finite(values, name="summarize(values)")
    v = values.detach().to(torch.float64).cpu()
    mean = v.mean(0)
    se = _se(v, 0)
    per_clip = v.mean(1)
    return Summary(
        mean=mean,
        se=se,
        mean_over_steps=per_clip.mean().item(),
        se_over_steps=_se(per_clip[:, None], 0).item(),
        last=mean[-1].item(),
        last_se=se[-1].item(),
        num_clips=v.shape[0],
    )


def per_step_metrics(
    pred: torch.Tensor,
    target: torch.Tensor,
    metrics: Sequence[str],
    *,
    lpips_model: LPIPS | None,
    psnr_max_db: float,
    metric_chunk: int,
) -> dict[str, torch.Tensor]:
    """Every metric of ``k`` samples per clip against the clip's target, frame by frame.

    Args:
        pred: ``[B, k, T', 3, H, W]`` float predictions in [0, 1].
        target: ``[B, T', 3, H, W]`` float ground truth in [0, 1].
        metrics: names among ``"psnr"``, ``"ssim"``, ``"lpips"``.
        lpips_model: the LPIPS network (required when ``"lpips"`` is asked for).
        psnr_max_db: PSNR clamp (identical frames would be ``inf``).
        metric_chunk: frames per PSNR/SSIM call (bounds memory).

    Returns:
        metric -> ``[B, k, T']`` float64 (on ``pred``'s device). One clip is scored at a time, so the
        expanded target is only ``k * T'`` frames.

    Examples:
        >>> pred = torch.zeros(1, 2, 3, 3, 16, 16)
        >>> per_step_metrics(pred, torch.zeros(1, 3, 3, 16, 16), ["psnr"], lpips_model=None,
        ...                  psnr_max_db=100.0, metric_chunk=8)["psnr"].shape
        torch.Size([1, 2, 3])
    """
    b, k = pred.shape[:2]
    out: dict[str, list[torch.Tensor]] = {m: [] for m in metrics}
    for i in range(b):  # one clip at a time: the expanded target is only k * T' frames
        p = pred[i]
        t = target[i].unsqueeze(0).expand_as(p).contiguous()
        for m in metrics:
            if m == "psnr":
                v = psnr(p, t, max_db=psnr_max_db, chunk_size=metric_chunk)
            elif m == "ssim":
                v = ssim(p, t, chunk_size=metric_chunk)
            else:
                assert lpips_model is not None
                v = lpips_model(p, t)
            out[m].append(v.to(torch.float64))
    return {m: torch.stack(v, 0) for m, v in out.items()}


def _check_best_of_n(metrics: tuple[str, ...], num_samples: Any, chunk: Any, target: Any) -> None:
    unknown = [m for m in metrics if m not in METRIC_MODES]
    if not metrics or unknown or len(set(metrics)) != len(metrics):
        raise ValueError(
            f"metrics must be distinct names from {tuple(METRIC_MODES)}, got {metrics!r}"
        )
    if not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples must be a positive int, got {num_samples!r}")
    if not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be a positive int, got {chunk!r}")
    if not isinstance(target, torch.Tensor) or target.dim() != 5 or target.shape[2] != 3:
        shape = tuple(target.shape) if isinstance(target, torch.Tensor) else type(target).__name__
        raise ValueError(f"target must be a tensor [B, T', 3, H, W], got {shape}")


def _keep_best(m: str, v: torch.Tensor, done: int, sign: float, best_score: dict, best_index: dict,
               best_steps: dict, oracle: dict | None) -> None:
    """Folds one chunk's per-step values ``v`` ``[B, k, T']`` of metric ``m`` into the running best."""
    b, _, t_pred = v.shape
    check_finite(v, name=f"{m} of sample_fn output")
    score = sign * v.mean(-1)  # [B, k]
    chunk_best, arg = score.max(dim=1)  # first maximum within the chunk
    better = chunk_best > best_score[m]  # strict: ties keep the earlier sample
    best_score[m] = torch.where(better, chunk_best, best_score[m])
    best_index[m] = torch.where(better, arg + done, best_index[m])
    picked = v.gather(1, arg.view(b, 1, 1).expand(b, 1, t_pred)).squeeze(1)
    best_steps[m] = torch.where(better[:, None], picked, best_steps[m])
    if oracle is not None:
        oracle[m] = torch.maximum(oracle[m], (sign * v).amax(dim=1))


def _sampling_generator(sample_fn: Callable, generator: torch.Generator | None, seed: int | None,
                        device: torch.device) -> torch.Generator | None:
    """The generator ``sample_fn`` is called with (from ``seed`` if given), checked to be accepted."""
    if generator is None and seed is not None:
        generator = torch.Generator(device=device).manual_seed(seed)
    if generator is not None:
        try:
            inspect.signature(sample_fn).bind(1, generator=generator)
        except TypeError as err:
            raise TypeError(
                "generator/seed given, so sample_fn must accept sample_fn(k, generator=...)"
            ) from err
    return generator


def best_of_n(
    sample_fn: Callable[..., torch.Tensor],
    target: torch.Tensor,
    *,
    num_samples: int = 100,
    metrics: Sequence[MetricName] = ("psnr", "ssim", "lpips"),
    chunk: int = 10,
    oracle_per_step: bool = False,
    lpips_model: LPIPS | None = None,
    generator: torch.Generator | None = None,
    seed: int | None = None,
    psnr_max_db: float = DEFAULT_PSNR_MAX_DB,
    metric_chunk: int = 256,
    progress: bool | None = None,
) -> BestOfNResult:
    """Best-of-N metrics per clip and per metric (SAVP protocol, see the module docstring).

    Args:
        sample_fn: ``sample_fn(k)`` returns ``k`` prior samples of the predicted frames for the
            whole batch, ``[B, k, T', 3, H, W]`` float in [0, 1] (e.g. ``lambda k:
            wm.imagine(td, num_samples=k)["query", "pred_pixels"]``). If ``generator`` or ``seed``
            is given it is called as ``sample_fn(k, generator=gen)`` instead.
        target: ground truth of the predicted frames ``[B, T', 3, H, W]``, uint8 or float in [0, 1].
        num_samples: ``N``, the number of prior samples per clip (100 in the paper).
        metrics: subset of ``("psnr", "ssim", "lpips")``.
        chunk: samples requested per ``sample_fn`` call (bounds memory); the last call may ask
            for fewer.
        oracle_per_step: also return the per-step oracle (best sample chosen independently at
            every step), under ``"<metric>_oracle_per_step"``.
        lpips_model: the :class:`~evf_rl.evaluation.LPIPS` to use; ``None`` loads the cached
            pretrained one on ``target``'s device (only if ``"lpips"`` is requested).
        generator: passed to ``sample_fn`` for reproducible samples.
        seed: if given (and ``generator`` is not), a new ``torch.Generator`` on ``target``'s
            device seeded with it is passed to ``sample_fn``.
        psnr_max_db: PSNR clamp (identical frames would give ``inf``).
        metric_chunk: frames per chunk inside :func:`psnr` / :func:`ssim`.
        progress: show a tqdm bar over samples (``None``, default: only on a TTY; ``False``: never).

    Returns:
        A :class:`BestOfNResult` with ``values[m]`` ``[B, T']`` (float64, on CPU) and
        ``indices[m]`` ``[B]``.

    Examples:
        >>> target = torch.rand(2, 3, 3, 16, 16)
        >>> def sample_fn(k):  # a stand-in for the world model's prior samples
        ...     return torch.rand(2, k, 3, 3, 16, 16)
        >>> res = best_of_n(sample_fn, target, num_samples=4, chunk=2, metrics=("psnr",))
        >>> res.values["psnr"].shape, res.indices["psnr"].shape
        (torch.Size([2, 3]), torch.Size([2]))
    """
    metrics = tuple(metrics)
    _check_best_of_n(metrics, num_samples, chunk, target)
    target_f = to_float_image(target, name="target")
    b, t_pred = target.shape[:2]
    if "lpips" in metrics and lpips_model is None:
        lpips_model = load_lpips(device=target.device)
    generator = _sampling_generator(sample_fn, generator, seed, target.device)
    sign = {m: 1.0 if METRIC_MODES[m] == "max" else -1.0 for m in metrics}
    # Running best per metric, in "higher is better" units (score = sign * time-mean).
    best_score = {m: torch.full((b,), -math.inf, dtype=torch.float64) for m in metrics}
    best_index = {m: torch.zeros(b, dtype=torch.int64) for m in metrics}
    best_steps = {m: torch.zeros(b, t_pred, dtype=torch.float64) for m in metrics}
    oracle = {m: torch.full((b, t_pred), -math.inf, dtype=torch.float64) for m in metrics}

    done = 0
    bar = tqdm(total=num_samples, disable=None if progress is None else not progress, desc="best-of-N")
    try:
        while done < num_samples:
            k = min(chunk, num_samples - done)
            with torch.no_grad():
                samples = sample_fn(k, generator=generator) if generator is not None else sample_fn(k)
            expected = (b, k, t_pred, *target.shape[2:])
            if not isinstance(samples, torch.Tensor) or tuple(samples.shape) != expected:
                got = tuple(samples.shape) if isinstance(samples, torch.Tensor) else type(samples).__name__
                raise ValueError(
                    f"sample_fn({k}) must return predictions [B, k, T', 3, H, W] = {expected}, got {got}"
                )
            samples = to_float_image(samples.detach(), name="sample_fn output")
            values = per_step_metrics(
                samples,
                target_f.to(samples.device),
                metrics,
                lpips_model=lpips_model,
                psnr_max_db=psnr_max_db,
                metric_chunk=metric_chunk,
            )
            for m, v in values.items():  # v: [B, k, T']
                _keep_best(m, v.cpu(), done, sign[m], best_score, best_index, best_steps,
                           oracle if oracle_per_step else None)
            done += k
            bar.update(k)
    finally:
        bar.close()

    out_values: dict[str, torch.Tensor] = {m: best_steps[m] for m in metrics}
    if oracle_per_step:
        out_values.update({f"{m}_oracle_per_step": sign[m] * oracle[m] for m in metrics})
    return BestOfNResult(values=out_values, indices=best_index, num_samples=num_samples)
