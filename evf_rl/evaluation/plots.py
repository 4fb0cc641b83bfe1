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
import functools
import os
import tempfile
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

if "MPLCONFIGDIR" not in os.environ:  # must precede the matplotlib import
    os.environ["MPLCONFIGDIR"] = tempfile.mkdtemp(prefix="evf-rl-mpl-")

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image, ImageDraw, ImageFont

from evf_rl._atomic import atomic_write

__all__ = [
    "contact_sheet_png",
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


def _to_numpy(x: Any) -> np.ndarray:
    # Duck-typed so that this module does not import torch (plots stay cheap to import).
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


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
    fig = Figure(figsize=(4.2 * len(metrics), 3.4), layout="constrained")
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    for ax, metric in zip(axes, metrics):
        for method, per in results.items():
            if metric not in per:
                continue
            entry = per[metric]
            if hasattr(entry, "se") and hasattr(entry, "mean"):  # a video.Summary
                entry = (entry.mean, entry.se)
            mean, se = (_to_numpy(v).astype(np.float64).reshape(-1) for v in entry)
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
    axes[0].legend(fontsize="small")
    if title:
        fig.suptitle(title)
    return _save_figure(fig, path, dpi=dpi)


def _frames_uint8(x: Any, *, name: str) -> np.ndarray:
    # Any [..., 3, H, W] (uint8, or float in [0, 1]) -> uint8 [..., H, W, 3].
    a = _to_numpy(x)
    if a.ndim < 3 or a.shape[-3] != 3:
        raise ValueError(f"{name}: expected frames [..., 3, H, W], got shape {a.shape}")
    if a.dtype != np.uint8:
        if not np.issubdtype(a.dtype, np.floating):
            raise TypeError(f"{name}: expected uint8 or float frames, got dtype {a.dtype}")
        a = np.round(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.moveaxis(a, -3, -1)


_LABEL_FONT_PX = 15  # label / header text height, legible next to >= 128 px cells


@functools.lru_cache(maxsize=None)
def _font(size: int = _LABEL_FONT_PX) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    """A ``size``-pixel font: Pillow's scalable default font (Pillow >= 10.1 with FreeType), else
    matplotlib's bundled DejaVu Sans, else Pillow's fixed bitmap font (~11 px) as a last resort."""
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, ImportError, OSError, AttributeError):  # Pillow < 10.1 or no FreeType
        pass
    try:
        from matplotlib import font_manager

        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
    except (ImportError, OSError, ValueError):
        return ImageFont.load_default()


def _text_box(text: str) -> tuple[int, int, int, int]:
    # (left, top, right, bottom) of ``text`` drawn at (0, 0) in the label font.
    return ImageDraw.Draw(Image.new("RGB", (1, 1))).textbbox((0, 0), text, font=_font())


def _text_width(text: str) -> int:
    box = _text_box(text)
    return box[2] - box[0]


def _upscale_factor(h: int, w: int, min_frame_px: int) -> int:
    """Integer nearest-neighbour factor so that both frame sides reach ``min_frame_px``:
    ``ceil(min_frame_px / min(h, w))``, at least 1 (frames are never shrunk)."""
    if min_frame_px < 0:
        raise ValueError(f"min_frame_px must be >= 0, got {min_frame_px}")
    return max(1, -(-int(min_frame_px) // max(1, min(h, w))))


def _upscale(cells: np.ndarray, factor: int) -> np.ndarray:
    # uint8 [..., H, W, 3] -> [..., factor * H, factor * W, 3], nearest neighbour (pixel blocks).
    if factor == 1:
        return cells
    return np.repeat(np.repeat(cells, factor, axis=-3), factor, axis=-2)


def _compose_rows(
    rows: Sequence[tuple[str | None, np.ndarray]],
    *,
    pad: int,
    header: str | None,
    min_frame_px: int = 128,
) -> np.ndarray:
    # rows: (label, uint8 [C, H, W, 3] cells) -> one uint8 [H_total, W_total, 3] image. Cells are
    # upscaled by _upscale_factor; labels sit in their own column left of the cells (vertically
    # centred on the row), the header in its own band above them, so text never covers a frame.
    h0, w0 = rows[0][1].shape[1:3]
    factor = _upscale_factor(h0, w0, min_frame_px)
    h, w = h0 * factor, w0 * factor
    font = _font()
    boxes = {lbl: _text_box(lbl) for lbl, _ in rows if lbl}
    label_w = max((b[2] - b[0] for b in boxes.values()), default=0)
    label_w = label_w + 2 * pad if label_w else 0
    text_pad = max(pad, 2)
    if header:
        hb = _text_box(header)
        header_h = (hb[3] - hb[1]) + 2 * text_pad
    else:
        header_h = 0
    ncols = max(r.shape[0] for _, r in rows)
    width = label_w + pad + ncols * (w + pad)
    height = header_h + pad + len(rows) * (h + pad)
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    if header:
        draw.text((pad - hb[0], text_pad - hb[1]), header, fill=(0, 0, 0), font=font)
    for i, (label, cells) in enumerate(rows):
        y = header_h + pad + i * (h + pad)
        if label:
            b = boxes[label]
            ty = y + max(0, (h - (b[3] - b[1])) // 2) - b[1]
            draw.text((pad - b[0], ty), label, fill=(0, 0, 0), font=font)
        for j, cell in enumerate(_upscale(cells, factor)):
            canvas.paste(Image.fromarray(cell), (label_w + pad + j * (w + pad), y))
    return np.asarray(canvas)


def preview_gif(videos: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """The training preview: :func:`video_grid_gif` at 4 frames per second (``train(preview_writer=...)``)."""
    return video_grid_gif(videos, path, fps=4)


def video_grid_gif(
    videos: Mapping[str, Any],
    path: str | os.PathLike,
    *,
    fps: float = 8.0,
    pad: int = 2,
    show_time: bool = True,
    min_frame_px: int = 128,
) -> Path:
    """Writes a looping GIF: one labelled row per video source, one column per clip.

    Args:
        videos: name -> frames ``[T, 3, H, W]`` or ``[K, T, 3, H, W]`` (``K`` clips side by side),
            uint8 or float in [0, 1]; put the ground truth first. All entries must share ``T``,
            ``H``, ``W`` (align predictions with the ground truth before calling, e.g. drop the
            context frames of the ground truth or prepend them to the predictions).
        path: output ``.gif``.
        fps: frames per second.
        pad: white padding between cells (pixels).
        show_time: write ``t = i`` above each frame (also keeps consecutive GIF frames distinct,
            which the GIF encoder would otherwise merge).
        min_frame_px: frames smaller than this are upscaled (nearest neighbour, integer factor
            ``ceil(min_frame_px / min(H, W))``) so that each cell is at least this many pixels
            wide and high, e.g. 32 px frames are drawn 4x as 128 px cells; larger frames are
            drawn 1:1. ``0`` or ``1`` disables upscaling.

    Returns:
        The written path. The GIF has ``T`` frames.
    """
    if not videos:
        raise ValueError("videos is empty: expected name -> frames [T, 3, H, W] or [K, T, 3, H, W]")
    arrays: dict[str, np.ndarray] = {}
    for name, v in videos.items():
        a = _frames_uint8(v, name=f"videos[{name!r}]")
        if a.ndim == 4:
            a = a[None]
        if a.ndim != 5:
            raise ValueError(
                f"videos[{name!r}]: expected [T, 3, H, W] or [K, T, 3, H, W], got {a.ndim}-d"
            )
        arrays[name] = a
    shapes = {name: a.shape[1:] for name, a in arrays.items()}
    if len(set(shapes.values())) != 1:
        raise ValueError(f"all videos must share [T, H, W, 3] (after conversion), got {shapes}")
    num_frames = next(iter(arrays.values())).shape[1]
    frames = [
        _compose_rows(
            [(name, a[:, t]) for name, a in arrays.items()],
            pad=pad,
            header=f"t = {t}" if show_time else None,
            min_frame_px=min_frame_px,
        )
        for t in range(num_frames)
    ]
    import imageio.v3 as iio

    return atomic_write(
        path, lambda f: f.write(iio.imwrite("<bytes>", np.stack(frames), extension=".gif",
                                            duration=1000.0 / fps, loop=0)), binary=True)


def contact_sheet_png(
    clips: Mapping[str, Any] | Any,
    path: str | os.PathLike,
    *,
    pad: int = 2,
    min_frame_px: int = 128,
) -> Path:
    """Writes a PNG with one row of frames per clip (frames left to right in time).

    Args:
        clips: name -> frames ``[T, 3, H, W]`` (rows labelled with the names), or an array /
            tensor / sequence of clips ``[R, T, 3, H, W]`` (unlabelled rows); uint8 or float in
            [0, 1]. Rows may have different ``T`` but must share ``H, W``.
        path: output ``.png``.
        pad: white padding between frames (pixels).
        min_frame_px: frames smaller than this are upscaled (nearest neighbour, integer factor
            ``ceil(min_frame_px / min(H, W))``); larger frames are drawn 1:1. ``0`` or ``1``
            disables upscaling.

    Returns:
        The written path.
    """
    if isinstance(clips, Mapping):
        items = [(str(k), _frames_uint8(v, name=f"clips[{k!r}]")) for k, v in clips.items()]
    else:
        items = [(None, _frames_uint8(v, name=f"clips[{i}]")) for i, v in enumerate(clips)]
    if not items:
        raise ValueError("clips is empty: expected rows of frames [T, 3, H, W]")
    for label, a in items:
        if a.ndim != 4:
            raise ValueError(f"clip {label!r}: expected frames [T, 3, H, W], got {a.ndim}-d")
    sizes = {a.shape[1:3] for _, a in items}
    if len(sizes) != 1:
        raise ValueError(f"all clips must share the frame size (H, W), got {sorted(sizes)}")
    image = _compose_rows(items, pad=pad, header=None, min_frame_px=min_frame_px)
    return atomic_write(path, lambda f: Image.fromarray(image).save(f, format="PNG"), binary=True)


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

    x = _to_numpy(embeddings).astype(np.float64)
    if x.ndim != 2 or x.shape[0] < 4:
        raise ValueError(f"embeddings must be [N, D] with N >= 4, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("embeddings contain non-finite values")
    if not labels:
        raise ValueError("labels is empty: expected name -> N values")
    n = x.shape[0]
    cols = {}
    for name, vals in labels.items():
        v = _to_numpy(vals)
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
                steps, vals = (_to_numpy(u).astype(np.float64).reshape(-1) for u in v)
            else:
                a = _to_numpy(v).astype(np.float64)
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
