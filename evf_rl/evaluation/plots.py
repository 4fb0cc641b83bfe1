"""Figures and videos for the evaluation: per-step metric curves, GIF grids, contact sheets,
t-SNE of context embeddings and learning curves.

Dimension legend: ``K`` clips, ``T`` frames, ``3, H, W`` RGB frames, ``N`` points, ``D`` embedding
size, ``T'`` predicted steps.

Everything is drawn with matplotlib's object API on an Agg canvas (``matplotlib.figure.Figure``),
so the global pyplot backend is never changed and no display is needed. If ``MPLCONFIGDIR`` is not
set, it is pointed at a fresh temporary folder *before* matplotlib is imported, so nothing is
written to ``~/.config`` or ``~/.cache``. Every output file is written atomically (temporary file
in the same folder, then :func:`os.replace`). GIFs are written with imageio (pillow plugin),
looping forever. In GIF grids and contact sheets, small frames are upscaled (nearest neighbour, an
integer factor) to at least ``min_frame_px`` (128) pixels per cell, and labels use a ~15 px font.

Reference: paper §4, Fig. 4 (per-step PSNR/SSIM/LPIPS curves with a training-length marker),
Fig. 3/5 (qualitative predictions) and Fig. 6 (t-SNE of the experience embeddings).
"""

from __future__ import annotations

import csv
import os
import tempfile
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

if "MPLCONFIGDIR" not in os.environ:  # must precede the matplotlib import
    os.environ["MPLCONFIGDIR"] = tempfile.mkdtemp(prefix="evf-rl-mpl-")

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from evf_rl.utils.io import atomic_write
from evf_rl.evaluation.video_grids import contact_sheet_png, preview_gif, to_numpy, video_grid_gif

__all__ = [
    "contact_sheet_png",
    "difference_curves",
    "learning_curves",
    "per_step_curves",
    "preview_gif",
    "tsne_plot",
    "video_grid_gif",
]

_METRIC_LABELS = {"psnr": "PSNR (dB)", "ssim": "SSIM", "lpips": "LPIPS distance"}


def _save_figure(fig: Figure, path: str | os.PathLike, *, dpi: int) -> Path:
    path = Path(path)
    FigureCanvasAgg(fig)
    return atomic_write(path, lambda f: fig.savefig(f, dpi=dpi, format=path.suffix.lstrip(".") or "png"),
                        binary=True)


def _panels(n: int) -> tuple[Figure, Any]:
    """A figure of ``n`` metric panels side by side."""
    fig = Figure(figsize=(4.2 * n, 3.4), layout="constrained")
    return fig, fig.subplots(1, n, squeeze=False)[0]


def _finish(fig: Figure, axes: Any, path: str | os.PathLike, *, title: str | None, dpi: int) -> Path:
    """The legend in the first panel, the title, and the figure written atomically."""
    axes[0].legend(fontsize="small")
    if title:
        fig.suptitle(title)
    return _save_figure(fig, path, dpi=dpi)


def per_step_curves(
    results: Mapping[str, Mapping[str, tuple[Any, Any]]],
    path: str | os.PathLike,
    *,
    metrics: Sequence[str] | None = None,
    first_step: int = 1,
    train_length: int | None = None,
    title: str | None = None,
    dpi: int = 100,
) -> Path:
    """Per-step metric curves: one panel per metric, one line per method with a shaded s.e. band.

    Args:
        results: method name -> metric name -> ``(mean [T'], se [T'])``, or directly the
            :class:`~evf_rl.evaluation.Summary` returned by :func:`~evf_rl.evaluation.summarize`.
        path: output image (PNG; the suffix picks the format).
        metrics: metrics to draw, in order; default: every metric present, in first-seen order.
        first_step: x value (frame index) of the first predicted step, e.g. the number of
            context frames.
        train_length: if given, a dashed vertical line at this frame index (the training length).
        title: figure title.
        dpi: resolution.

    Returns:
        The written path.

    Examples:
        >>> import tempfile, os
        >>> res = {"EVF": {"psnr": ([20.0, 19.0], [0.5, 0.6])}}
        >>> p = per_step_curves(res, os.path.join(tempfile.mkdtemp(), "c.png"))
        >>> p.stat().st_size > 0
        True
    """
    if not results:
        raise ValueError("results is empty: expected method -> metric -> (mean, se)")
    if metrics is None:
        metrics = list(dict.fromkeys(m for per in results.values() for m in per))
    if not metrics:
        raise ValueError("no metrics to plot")
    fig, axes = _panels(len(metrics))
    for ax, metric in zip(axes, metrics):
        for method, per in results.items():
            if metric not in per:
                continue
            entry = per[metric]
            if hasattr(entry, "se") and hasattr(entry, "mean"):  # a video.Summary
                entry = (entry.mean, entry.se)
            mean, se = (to_numpy(v).astype(np.float64).reshape(-1) for v in entry)
            if mean.shape != se.shape:
                raise ValueError(
                    f"results[{method!r}][{metric!r}]: mean {mean.shape} and se {se.shape} differ"
                )
            steps = np.arange(first_step, first_step + mean.size)
            (line,) = ax.plot(steps, mean, label=method)
            se = np.nan_to_num(se, nan=0.0)
            ax.fill_between(steps, mean - se, mean + se, color=line.get_color(), alpha=0.25, lw=0)
        if train_length is not None:
            ax.axvline(train_length, color="k", ls="--", lw=1, label="training length")
        ax.set_xlabel("frame")
        ax.set_ylabel(_METRIC_LABELS.get(metric, metric))
        ax.grid(alpha=0.3)
    return _finish(fig, axes, path, title=title, dpi=dpi)


def difference_curves(
    results: Mapping[str, Mapping[str, Sequence[Mapping[str, Any]]]],
    path: str | os.PathLike,
    *,
    metrics: Sequence[str] | None = None,
    first_step: int = 1,
    title: str | None = None,
    dpi: int = 100,
) -> Path:
    """Paired differences per step: one panel per metric, one line per comparison with its interval
    shaded, and the zero line (no difference).

    Args:
        results: metric -> comparison (e.g. ``"oracle - SAVP"``) -> one dict per step with ``mean``,
            ``ci_low``, ``ci_high`` (a :class:`~evf_rl.evaluation.PairedDifference` as a dict; a step
            without ``mean`` is drawn as a gap), as in ``results["paired"]["per_frame"]`` of
            :func:`~evf_rl.evaluation.evaluate_prediction`.
        path: output image (PNG; the suffix picks the format).
        metrics: metrics to draw, in order; default: every metric in ``results``.
        first_step: x value (frame index) of the first step.
        title: figure title.
        dpi: resolution.

    Returns:
        The written path.

    Examples:
        >>> import tempfile, os
        >>> res = {"psnr": {"EVF - SAVP": [{"mean": 0.5, "ci_low": 0.1, "ci_high": 0.9}, {"mean": 0.2}]}}
        >>> difference_curves(res, os.path.join(tempfile.mkdtemp(), "d.png")).stat().st_size > 0
        True
    """
    metrics = list(results) if metrics is None else [m for m in metrics if m in results]
    if not metrics:
        raise ValueError("results is empty: expected metric -> comparison -> per-step differences")
    fig, axes = _panels(len(metrics))
    for ax, metric in zip(axes, metrics):
        for name, steps in results[metric].items():
            cols = [[np.nan if d.get(f) is None else d[f] for d in steps] for f in ("mean", "ci_low", "ci_high")]
            mean, lo, hi = (np.asarray(c, dtype=np.float64) for c in cols)
            x = np.arange(first_step, first_step + mean.size)
            (line,) = ax.plot(x, mean, label=name)
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.25, lw=0)
        ax.axhline(0.0, color="k", lw=1)
        ax.set_xlabel("frame")
        ax.set_ylabel("difference in " + _METRIC_LABELS.get(metric, metric))
        ax.grid(alpha=0.3)
    return _finish(fig, axes, path, title=title, dpi=dpi)


def _is_continuous(values: np.ndarray) -> bool:
    return np.issubdtype(values.dtype, np.floating)


def tsne_plot(
    embeddings: Any,
    labels: Mapping[str, Sequence[Any]],
    path: str | os.PathLike,
    *,
    perplexity: float | None = None,
    seed: int = 0,
    continuous: Sequence[str] | None = None,
    method: Literal["auto", "exact", "barnes_hut"] = "auto",
    dpi: int = 100,
) -> Path:
    """t-SNE of embeddings, one panel per colouring (categorical legend or continuous colour bar).

    Args:
        embeddings: ``[N, D]`` (e.g. the context means of many support sets), ``N >= 4``.
        labels: colouring name -> ``N`` values, e.g. ``{"family": [...], "mass offset": [...]}``.
            Floating-point values get a continuous colour bar; strings, ints and bools are
            categorical (override with ``continuous``).
        path: output PNG.
        perplexity: t-SNE perplexity; default ``min(30, (N - 1) / 3)`` (at least 1), adapted to
            small ``N`` since scikit-learn requires ``perplexity < N``.
        seed: random state of the embedding.
        continuous: names in ``labels`` to force to a continuous colour scale.
        method: scikit-learn's gradient method; ``"auto"`` uses ``"exact"`` up to 1000 points
            (faster and more accurate there; Barnes-Hut took ~17 s on 18 points on a loaded
            2-core machine) and ``"barnes_hut"`` above.
        dpi: resolution.

    Returns:
        The written path. Constant or duplicate embeddings (a collapsed encoder) are jittered with
        Gaussian noise of ``1e-3`` times their largest per-dimension std (``1e-6`` of their magnitude
        when that is 0), and each panel's title says so.
    """
    from sklearn.manifold import TSNE

    x = to_numpy(embeddings).astype(np.float64)
    if x.ndim != 2 or x.shape[0] < 4:
        raise ValueError(f"embeddings must be [N, D] with N >= 4, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("embeddings contain non-finite values")
    if not labels:
        raise ValueError("labels is empty: expected name -> N values")
    n = x.shape[0]
    cols = {}
    for name, vals in labels.items():
        v = to_numpy(vals)
        if v.shape[:1] != (n,) or v.ndim != 1:
            raise ValueError(f"labels[{name!r}] must have {n} values, got shape {v.shape}")
        cols[name] = v
    if perplexity is None:
        perplexity = max(1.0, min(30.0, (n - 1) / 3.0))
    if not 0 < perplexity < n:
        raise ValueError(f"perplexity must be in (0, N={n}), got {perplexity}")
    if method == "auto":
        method = "exact" if n <= 1000 else "barnes_hut"
    note = ""
    spread = float(x.std(axis=0).max())
    if len(np.unique(x.round(9), axis=0)) < n or spread < 1e-9:
        # constant or duplicate rows (e.g. a collapsed encoder) break t-SNE's PCA init and distances:
        # jitter, and say so on the figure
        scale = 1e-3 * max(spread, 1e-6 * max(1.0, float(np.abs(x).max())))
        x = x + np.random.default_rng(seed).normal(scale=scale, size=x.shape)
        note = f" (duplicate embeddings: jittered by N(0, {scale:.1e}))"
    tsne = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed, method=method)
    xy = tsne.fit_transform(x)
    forced = set(continuous or ())
    fig = Figure(figsize=(4.4 * len(cols), 4.0), layout="constrained")
    axes = fig.subplots(1, len(cols), squeeze=False)[0]
    for ax, (name, v) in zip(axes, cols.items()):
        if name in forced or _is_continuous(v):
            sc = ax.scatter(xy[:, 0], xy[:, 1], c=v.astype(np.float64), cmap="viridis", s=14)
            fig.colorbar(sc, ax=ax, label=name)
        else:
            cats = list(dict.fromkeys(v.tolist()))
            colours = [f"C{i % 10}" for i in range(len(cats))]
            markers = "os^vD<>ph*"
            for i, cat in enumerate(cats):
                mask = np.array([u == cat for u in v.tolist()])
                ax.scatter(
                    xy[mask, 0], xy[mask, 1], s=14, color=colours[i],
                    marker=markers[(i // 10) % len(markers)], label=str(cat),
                )
            if len(cats) <= 20:
                ax.legend(fontsize="x-small", markerscale=0.8, loc="best")
        ax.set_title(name + note, fontsize="small" if note else None)
        ax.set_xticks([])
        ax.set_yticks([])
    return _save_figure(fig, path, dpi=dpi)


def _read_scalar_csvs(root: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    files = [root] if root.is_file() else sorted(root.rglob("*.csv"))
    if not files:
        raise FileNotFoundError(f"{root}: no CSV files found")
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for f in files:
        with open(f, newline="") as fh:
            rows = [r for r in csv.reader(fh) if r]
        if not rows:
            continue
        try:
            float(rows[0][0])
            header = None
        except ValueError:
            header, rows = rows[0], rows[1:]
        data = np.array([[float(c) for c in r] for r in rows], dtype=np.float64).reshape(len(rows), -1)
        if header is None:
            # TorchRL CSVLogger: scalars/<name>.csv with lines "step,value".
            if data.shape[1] != 2:
                raise ValueError(f"{f}: expected 'step,value' lines, got {data.shape[1]} columns")
            name = f.relative_to(root).with_suffix("").as_posix() if root.is_dir() else f.stem
            name = name.removeprefix("scalars/")
            out[name] = (data[:, 0], data[:, 1])
        else:
            # A wide CSV: first column steps, one column per scalar.
            for j, col in enumerate(header[1:], start=1):
                out[col] = (data[:, 0], data[:, j])
    return out


def learning_curves(
    scalars: Mapping[str, Any] | str | os.PathLike,
    path: str | os.PathLike,
    *,
    logy: Sequence[str] = (),
    dpi: int = 100,
) -> Path:
    """Plots training scalars, one panel per scalar.

    Args:
        scalars: name -> values ``[S]`` (steps 0..S-1), or ``(steps, values)``, or an ``[S, 2]``
            array of ``(step, value)`` rows; or a path: a TorchRL ``CSVLogger`` folder (every
            ``*.csv`` below it, lines ``step,value``, named by their path relative to the folder,
            without a leading ``scalars/``, e.g. ``"train/loss"``) or one CSV
            file (``step,value`` lines, or a header row ``step,<name>,...``).
        path: output PNG.
        logy: names drawn with a logarithmic y axis.
        dpi: resolution.

    Returns:
        The written path.
    """
    if isinstance(scalars, (str, os.PathLike)):
        series = _read_scalar_csvs(Path(scalars))
    else:
        series = {}
        for name, v in scalars.items():
            if isinstance(v, tuple) and len(v) == 2:
                steps, vals = (to_numpy(u).astype(np.float64).reshape(-1) for u in v)
            else:
                a = to_numpy(v).astype(np.float64)
                if a.ndim == 2 and a.shape[1] == 2:
                    steps, vals = a[:, 0], a[:, 1]
                elif a.ndim == 1:
                    steps, vals = np.arange(a.size, dtype=np.float64), a
                else:
                    raise ValueError(f"scalars[{name!r}]: expected [S], [S, 2] or (steps, values), got {a.shape}")
            if steps.shape != vals.shape:
                raise ValueError(f"scalars[{name!r}]: steps {steps.shape} and values {vals.shape} differ")
            series[name] = (steps, vals)
    if not series:
        raise ValueError("no scalars to plot")
    ncols = min(3, len(series))
    nrows = -(-len(series) // ncols)
    fig = Figure(figsize=(4.2 * ncols, 3.0 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).reshape(-1)
    for ax, (name, (steps, vals)) in zip(axes, series.items()):
        ax.plot(steps, vals, lw=1)
        if name in logy:
            ax.set_yscale("log")
        ax.set_title(name, fontsize="small")
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    for ax in axes[len(series):]:
        ax.set_visible(False)
    return _save_figure(fig, path, dpi=dpi)
