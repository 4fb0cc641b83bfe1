"""Paired comparisons of two methods evaluated on the same clips: mean difference and bootstrap CI.

Every method of ``evf-rl evaluate`` is scored on identical clips, so the clip-to-clip spread (easy
and hard clips) is shared and cancels in the per-clip differences ``d_i = a_i - b_i``. The
uncertainty of the mean difference is then estimated by a **percentile bootstrap over clips**:
``R`` resamples of the ``n`` clips with replacement (the same resampled clips for ``a`` and
``b``), the mean difference of each, and the ``(1 - confidence) / 2`` and ``(1 + confidence) / 2``
quantiles of those ``R`` means (numpy's default linear interpolation).

Resampling, exactly: ``rng = np.random.default_rng(seed)``; the ``[R, n]`` clip indices are
``rng.integers(0, n, size=(rows, n))`` drawn block after block of ``rows`` resamples, with
``rows = max(1, 2**22 // n)``; for ``R * n <= 2**22`` that is a single call
``rng.integers(0, n, size=(R, n))``. Functions called with the same ``seed`` and ``n`` therefore
resample the same clips, so :func:`share_of_gain`'s numerator and denominator move together.

For ``R * n <= 2**22`` these are exactly the resamples of ``scipy.stats.bootstrap(..., rng=np.random.default_rng(seed))``
(which draws ``rng.integers(0, n, (R, n))`` too), so the percentile interval is scipy's ``method="percentile"``
one. The resampling stays this module's own rather than a call to scipy, which is no runtime dependency,
and because :func:`share_of_gain` and :func:`paired_ratio_ci` need the same resampled clips in their
numerator and denominator. :func:`paired_bootstrap_ci` also offers the bias-corrected and accelerated
(BCa) interval, ``method="bca"``, scipy's ``method="BCa"`` on the same resamples; the default stays the
percentile interval, the one every recorded result used.

Clips of one object are not independent (they share the object and its support set), so with few
clips per object the interval is somewhat optimistic; it is exact in the limit of many objects.

:func:`r_squared` scores a regression of the hidden properties (the experiments' probes of c).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from statistics import NormalDist
from typing import Any, Callable, Literal, Sequence

import numpy as np

__all__ = ["GainShare", "PairedDifference", "bootstrap_ci", "paired_bootstrap_ci", "paired_ratio_ci", "r_squared",
           "share_of_gain"]

_BLOCK = 2**22  # index entries per resampling block (32 MiB of int64)


@dataclass(frozen=True)
class PairedDifference:
    """Mean of the per-clip differences ``a - b`` and its bootstrap interval.

    Attributes:
        mean: mean over clips of ``a_i - b_i``.
        ci_low, ci_high: the bootstrap interval's bounds.
        n: number of clips (pairs).
        se: standard error of the mean difference, ``std(d, ddof=1) / sqrt(n)``.
        confidence: the interval's nominal coverage (e.g. 0.95).
        num_resamples: ``R``.
        method: the interval's, ``"percentile"`` (the default) or ``"bca"``.
    """

    mean: float
    ci_low: float
    ci_high: float
    n: int
    se: float
    confidence: float
    num_resamples: int
    method: str = "percentile"

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the fields."""
        return asdict(self)


@dataclass(frozen=True)
class GainShare:
    """The share of the oracle's gain that a method reaches, ``(x - base) / (oracle - base)``.

    A ratio of mean paired differences over the same clips, with a percentile-bootstrap interval
    (the same resampled clips in the numerator and the denominator).

    Attributes:
        share: ``mean(x - base) / mean(oracle - base)`` (NaN when the oracle's gain is exactly 0).
        ci_low, ci_high: the bootstrap interval's bounds (NaN if fewer than half the resamples define
            the ratio).
        gain: ``mean(x - base)``.
        oracle_gain: ``mean(oracle - base)``.
        oracle_gain_ci_low, oracle_gain_ci_high: the denominator's own interval. When it contains 0
            the oracle's gain is not resolved and the share is meaningless (``stable`` is False).
        stable: whether the denominator's interval excludes 0.
        n: number of clips.
        confidence, num_resamples: as :class:`PairedDifference`.
    """

    share: float
    ci_low: float
    ci_high: float
    gain: float
    oracle_gain: float
    oracle_gain_ci_low: float
    oracle_gain_ci_high: float
    stable: bool
    n: int
    confidence: float
    num_resamples: int

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the fields."""
        return asdict(self)


def _as_vector(x: Any, name: str) -> np.ndarray:
    try:
        v = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: expected numbers, got {type(x).__name__} ({err})") from err
    if v.ndim != 1:
        raise ValueError(f"{name}: expected a 1-d sequence of per-clip values, got shape {v.shape}")
    if not np.isfinite(v).all():
        bad = np.flatnonzero(~np.isfinite(v))
        raise ValueError(f"{name}: {len(bad)} non-finite value(s) (NaN or inf), first at clip {int(bad[0])}")
    return v


def _check(arrays: dict[str, Any], *, num_resamples: int, confidence: float) -> list[np.ndarray]:
    vs = [_as_vector(x, name) for name, x in arrays.items()]
    shapes = {name: v.shape for name, v in zip(arrays, vs)}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"paired values must have the same shape (one value per clip), got {shapes}")
    n = vs[0].shape[0]
    if n < 2:
        raise ValueError(f"need at least 2 paired clips for a bootstrap interval, got {n}")
    if not isinstance(num_resamples, (int, np.integer)) or isinstance(num_resamples, bool) or num_resamples < 1:
        raise ValueError(f"num_resamples must be a positive int, got {num_resamples!r}")
    if not (isinstance(confidence, (int, float)) and 0.0 < float(confidence) < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    return vs


def _resampled_means(ds: Sequence[np.ndarray], num_resamples: int, seed: int, *,
                     statistic: Callable[..., np.ndarray] = np.mean) -> list[np.ndarray]:
    """``statistic`` (mean by default) of each ``d`` ``[n]`` over the same ``R`` bootstrap resamples of
    the clips -> ``[R]`` each."""
    n = ds[0].shape[0]
    rng = np.random.default_rng(seed)
    rows = max(1, _BLOCK // n)
    out = [np.empty(num_resamples, np.float64) for _ in ds]
    for start in range(0, num_resamples, rows):
        r = min(rows, num_resamples - start)
        idx = rng.integers(0, n, size=(r, n))
        for d, o in zip(ds, out):
            o[start:start + r] = statistic(d[idx], axis=1)
    return out


def _ratio_bounds(m_num: np.ndarray, m_den: np.ndarray, confidence: float) -> tuple[float, float]:
    """Percentile interval of ``m_num / m_den`` over the resamples with a non-zero denominator
    (NaN bounds when more than half have a zero one)."""
    defined = m_den != 0.0
    if defined.mean() < 0.5:
        return math.nan, math.nan
    with np.errstate(divide="ignore", invalid="ignore"):
        return _bounds(m_num[defined] / m_den[defined], confidence)


def _bounds(means: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = 1.0 - float(confidence)
    lo, hi = np.quantile(means, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(lo), float(hi)


def _bca_bounds(d: np.ndarray, means: np.ndarray, confidence: float) -> tuple[float, float]:
    """The BCa interval of the mean of ``d`` from its resampled means (Efron & Tibshirani 1993, 14.3):
    bias correction ``z0 = Φ⁻¹(share of resampled means below the mean, ties counted half)``,
    acceleration ``a`` from the jackknife means, then the percentile interval at the adjusted levels
    ``Φ(z0 + (z0 + z) / (1 - a (z0 + z)))`` for ``z = ±Φ⁻¹((1 - confidence) / 2)`` (scipy's formulas).
    NaN bounds when every resampled mean lies on one side of the mean (``z0`` infinite)."""
    theta = float(d.mean())
    share = (np.count_nonzero(means < theta) + np.count_nonzero(means <= theta)) / (2 * means.size)
    if not 0.0 < share < 1.0:
        return math.nan, math.nan
    normal = NormalDist()
    z0 = normal.inv_cdf(share)
    n = d.shape[0]
    jackknife = (d.sum() - d) / (n - 1)  # the mean without clip i
    u = (n - 1) * (jackknife.mean() - jackknife)
    spread = float(np.sum(u**2))
    accel = float(np.sum(u**3)) / (6.0 * spread**1.5) if spread > 0 else 0.0
    z = normal.inv_cdf((1.0 - float(confidence)) / 2.0)
    levels = [normal.cdf(z0 + (z0 + zz) / (1.0 - accel * (z0 + zz))) for zz in (z, -z)]
    lo, hi = np.quantile(means, levels)
    return float(lo), float(hi)


def paired_bootstrap_ci(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    *,
    num_resamples: int = 10000,
    confidence: float = 0.95,
    seed: int = 0,
    method: Literal["percentile", "bca"] = "percentile",
) -> PairedDifference:
    """Mean per-clip difference ``a - b`` with a paired bootstrap interval (module docstring).

    Args:
        a, b: ``[n]`` per-clip values of two methods on the same clips, in the same order (e.g. the
            time-averaged single-sample PSNR of EVF and SAVP).
        num_resamples: ``R``, bootstrap resamples of the clips.
        confidence: nominal coverage of the interval.
        seed: seeds the resampling.
        method: ``"percentile"`` (default: the quantiles of the resampled means) or ``"bca"`` (bias
            corrected and accelerated, from the same resamples plus the ``n`` jackknife means; better
            coverage for skewed differences).

    Returns:
        A :class:`PairedDifference`.

    Raises:
        ValueError: ``a`` and ``b`` of different shapes or not 1-d, fewer than 2 clips, a NaN or
            infinite value, ``num_resamples < 1``, ``confidence`` outside (0, 1) or an unknown ``method``.

    Examples:
        >>> r = paired_bootstrap_ci([3.0, 4.0, 5.0], [2.0, 3.0, 4.0])  # every clip 1 better
        >>> r.mean, r.ci_low, r.ci_high, r.se, r.n
        (1.0, 1.0, 1.0, 0.0, 3)
    """
    if method not in ("percentile", "bca"):
        raise ValueError(f"method: expected 'percentile' or 'bca', got {method!r}")
    va, vb = _check({"a": a, "b": b}, num_resamples=num_resamples, confidence=confidence)
    d = va - vb
    n = d.shape[0]
    (means,) = _resampled_means([d], int(num_resamples), seed)
    lo, hi = _bounds(means, confidence) if method == "percentile" else _bca_bounds(d, means, confidence)
    return PairedDifference(
        mean=float(d.mean()), ci_low=lo, ci_high=hi, n=int(n),
        se=float(d.std(ddof=1) / math.sqrt(n)), confidence=float(confidence), num_resamples=int(num_resamples),
        method=method,
    )


def share_of_gain(
    x: Sequence[float] | np.ndarray,
    base: Sequence[float] | np.ndarray,
    oracle: Sequence[float] | np.ndarray,
    *,
    num_resamples: int = 10000,
    confidence: float = 0.95,
    seed: int = 0,
) -> GainShare:
    """``mean(x - base) / mean(oracle - base)`` (e.g. EVF's share of the oracle's gain over SAVP).

    Args:
        x, base, oracle: ``[n]`` per-clip values of the three methods on the same clips.
        num_resamples, confidence, seed: as :func:`paired_bootstrap_ci` (same ``seed`` and ``n``:
            the same resampled clips).

    Returns:
        A :class:`GainShare`; the interval is the percentile interval of the ratio over the resamples
        whose denominator is non-zero.

    Raises:
        ValueError: as :func:`paired_bootstrap_ci`.

    Examples:
        >>> s = share_of_gain([1.5, 2.5], [1.0, 2.0], [2.0, 3.0])
        >>> s.share, s.gain, s.oracle_gain
        (0.5, 0.5, 1.0)
    """
    vx, vb, vo = _check({"x": x, "base": base, "oracle": oracle}, num_resamples=num_resamples,
                        confidence=confidence)
    num, den = vx - vb, vo - vb
    n = num.shape[0]
    m_num, m_den = _resampled_means([num, den], int(num_resamples), seed)
    lo, hi = _ratio_bounds(m_num, m_den, confidence)
    d_lo, d_hi = _bounds(m_den, confidence)
    g, og = float(num.mean()), float(den.mean())
    return GainShare(
        share=g / og if og != 0.0 else math.nan, ci_low=lo, ci_high=hi, gain=g, oracle_gain=og,
        oracle_gain_ci_low=d_lo, oracle_gain_ci_high=d_hi, stable=bool(d_lo > 0.0 or d_hi < 0.0), n=int(n),
        confidence=float(confidence), num_resamples=int(num_resamples),
    )


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    *,
    statistic: str = "mean",
    num_resamples: int = 10000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``(estimate, ci_low, ci_high)`` of the mean or median of ``values``, percentile bootstrap.

    Resamples as :func:`paired_bootstrap_ci` (same ``seed`` and ``n``: the same resampled episodes).

    Raises:
        ValueError: ``statistic`` not ``"mean"``/``"median"``, or as :func:`paired_bootstrap_ci`.

    Examples:
        >>> bootstrap_ci([2.0, 2.0, 2.0])
        (2.0, 2.0, 2.0)
    """
    if statistic not in ("mean", "median"):
        raise ValueError(f"statistic: expected 'mean' or 'median', got {statistic!r}")
    (v,) = _check({"values": values}, num_resamples=num_resamples, confidence=confidence)
    fn = np.mean if statistic == "mean" else np.median
    (stats,) = _resampled_means([v], int(num_resamples), seed, statistic=fn)
    lo, hi = _bounds(stats, confidence)
    return float(fn(v)), lo, hi


def paired_ratio_ci(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    *,
    num_resamples: int = 10000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """``(mean(a) / mean(b), ci_low, ci_high)`` over paired episodes (e.g. EVF's error / SAVP's).

    The same resampled episodes for numerator and denominator; resamples with ``mean(b) = 0`` are
    dropped (NaN bounds when more than half are).

    Examples:
        >>> paired_ratio_ci([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
        (0.5, 0.5, 0.5)
    """
    va, vb = _check({"a": a, "b": b}, num_resamples=num_resamples, confidence=confidence)
    m_a, m_b = _resampled_means([va, vb], int(num_resamples), seed)
    lo, hi = _ratio_bounds(m_a, m_b, confidence)
    return (float(va.mean() / vb.mean()) if vb.mean() != 0 else math.nan), lo, hi


def r_squared(pred: Any, truth: Any) -> np.ndarray:
    """Per column, the coefficient of determination ``1 - MSE / variance of the truth`` of ``[n, P]``
    predictions against ``[n, P]`` targets (0 is predicting the mean, 1 is exact; the variance is floored
    at 1e-12, so a constant column gives a large negative score rather than a division by zero).

    Raises:
        ValueError: the two are not 2-d arrays of one shape.

    Examples:
        >>> r_squared([[0.0, 1.0], [2.0, 3.0]], [[0.0, 1.0], [2.0, 3.0]]).tolist()
        [1.0, 1.0]
        >>> r_squared([[1.0], [1.0]], [[0.0], [2.0]]).tolist()
        [0.0]
    """
    pred, truth = np.asarray(pred, dtype=np.float64), np.asarray(truth, dtype=np.float64)
    if pred.ndim != 2 or pred.shape != truth.shape:
        raise ValueError(f"r_squared: expected predictions and targets [n, P] of one shape, got {pred.shape} and "
                         f"{truth.shape}")
    return 1.0 - ((pred - truth) ** 2).mean(axis=0) / np.maximum(truth.var(axis=0), 1e-12)
