"""Tests for evf_rl.evaluation.plots (curves, GIF grids, contact sheets, t-SNE, learning curves)."""

from __future__ import annotations

import os
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from evf_rl.evaluation.plots import (
    contact_sheet_png,
    difference_curves,
    learning_curves,
    per_step_curves,
    tsne_plot,
    video_grid_gif,
)


def read_png(path):
    img = iio.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    return img


def no_temp_left(folder):
    return not [p for p in os.listdir(folder) if p.startswith(".")]


def test_per_step_curves(tmp_path):
    results = {
        "EVF": {"psnr": (torch.linspace(25, 20, 10), torch.full((10,), 0.4)),
                "ssim": (np.linspace(0.9, 0.8, 10), np.full(10, 0.01)),
                "lpips": ([0.05] * 10, [0.005] * 10)},
        "SAVP": {"psnr": (torch.linspace(24, 18, 10), torch.full((10,), 0.5)),
                 "ssim": (np.linspace(0.88, 0.7, 10), np.full(10, float("nan")))},  # NaN s.e. (1 clip)
    }
    from evf_rl.evaluation.video import summarize

    results["SAVP"]["lpips"] = summarize(torch.rand(4, 10))  # a Summary is accepted as is
    path = per_step_curves(results, tmp_path / "sub" / "curves.png", first_step=2, train_length=10, title="t")
    img = read_png(path)
    assert img.shape[1] > img.shape[0] * 2  # three panels side by side
    assert no_temp_left(path.parent)
    with pytest.raises(ValueError, match="mean"):
        per_step_curves({"A": {"psnr": ([1, 2, 3], [1, 2])}}, tmp_path / "bad.png")


def test_difference_curves_draw_each_comparison_against_zero(tmp_path):
    def steps(sign):
        return [{"mean": sign * 0.5, "ci_low": sign * 0.5 - 0.2, "ci_high": sign * 0.5 + 0.2} for _ in range(5)] + [
            {"note": "fewer than 2 clips"}]  # a step without a mean: a gap, not an error

    up = {"psnr": {"oracle - SAVP": steps(1)}, "ssim": {"oracle - SAVP": steps(1)}}
    down = {"psnr": {"oracle - SAVP": steps(-1)}, "ssim": {"oracle - SAVP": steps(1)}}
    a = read_png(difference_curves(up, tmp_path / "up.png", metrics=["psnr", "ssim", "lpips"], first_step=3))
    b = read_png(difference_curves(down, tmp_path / "down.png", metrics=["psnr", "ssim", "lpips"], first_step=3))
    assert a.shape == b.shape and a.shape[1] > a.shape[0] * 1.5  # two panels: lpips is not in the results
    assert not np.array_equal(a, b)  # the sign of the difference shows
    assert no_temp_left(tmp_path)
    with pytest.raises(ValueError, match="results is empty"):
        difference_curves({}, tmp_path / "none.png")


def test_video_grid_gif_frame_count_and_layout(tmp_path):
    g = torch.Generator().manual_seed(0)
    t, h = 5, 16
    gt = (torch.rand(t, 3, h, h, generator=g) * 255).to(torch.uint8)
    pred = torch.rand(t, 3, h, h, generator=g)  # float in [0, 1]
    path = video_grid_gif({"ground truth": gt, "EVF": pred}, tmp_path / "grid.gif", fps=5)
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == t and frames.shape[-1] == 3
    assert frames.shape[1] >= 2 * h and frames.shape[2] > h  # two rows, a label column
    assert no_temp_left(tmp_path)
    # Several clips per row: [K, T, 3, H, W] puts K cells side by side.
    multi = video_grid_gif({"gt": gt[None].expand(3, -1, -1, -1, -1), "m": pred[None].expand(3, -1, -1, -1, -1)},
                           tmp_path / "multi.gif", show_time=False)
    frames3 = iio.imread(multi, index=None)
    assert frames3.shape[0] == t and frames3.shape[2] >= 3 * (h + 2)
    meta = iio.immeta(multi, index=None)
    assert meta.get("loop", 0) == 0
    with pytest.raises(ValueError, match="share"):
        video_grid_gif({"gt": gt, "short": pred[:-1]}, tmp_path / "bad.gif")


def test_contact_sheet(tmp_path):
    clips = {"gt": torch.rand(6, 3, 16, 16), "EVF": torch.rand(4, 3, 16, 16)}
    img = read_png(contact_sheet_png(clips, tmp_path / "sheet.png"))
    assert img.shape[0] >= 2 * 16 and img.shape[1] >= 6 * 16
    # Unlabelled rows from an array [R, T, 3, H, W].
    img2 = read_png(contact_sheet_png(np.random.rand(3, 4, 3, 16, 16), tmp_path / "sheet2.png"))
    assert img2.shape[0] >= 3 * 16 and img2.shape[1] >= 4 * 16
    with pytest.raises(ValueError, match="frame size"):
        contact_sheet_png({"a": torch.rand(2, 3, 16, 16), "b": torch.rand(2, 3, 8, 8)}, tmp_path / "x.png")


def _cell_spans(mask_1d):
    # [start, stop) runs of True in a 1-d boolean array.
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask_1d.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def _check_cells_and_text(img, *, n_rows, n_cols, cell_px):
    """Solid red frames: every cell is an exact, untouched cell_px square; dark text exists and lies
    only outside the cells (label column left of them, header band above them)."""
    rgb = img[..., :3].astype(int)
    red = (rgb[..., 0] > 200) & (rgb[..., 1] < 60) & (rgb[..., 2] < 60)
    rows = _cell_spans(red.any(axis=1))
    cols = _cell_spans(red.any(axis=0))
    assert len(rows) == n_rows and len(cols) == n_cols
    assert all(b - a == cell_px for a, b in rows + cols)
    for a, b in rows:
        for c, d in cols:
            assert red[a:b, c:d].all()  # no text (or anything else) drawn over a frame
    dark = rgb.max(axis=-1) < 128
    assert dark.any()
    ys, xs = np.nonzero(dark)
    inside = np.zeros_like(dark)
    for a, b in rows:
        for c, d in cols:
            inside[a:b, c:d] = True
    assert not (dark & inside).any()
    # Text is not clipped by the canvas edge.
    assert ys.min() > 0 and xs.min() > 0 and ys.max() < img.shape[0] - 1
    return rows, cols, dark


def test_video_grid_gif_upscales_small_frames_and_labels_clear_frames(tmp_path):
    t, h = 3, 32
    red = torch.zeros(t, 3, h, h)
    red[:, 0] = 1.0
    two = red[None].expand(2, -1, -1, -1, -1)  # [K=2, T, 3, H, W]
    path = video_grid_gif({"ground truth": two, "prediction (prior)": two},
                          tmp_path / "big.gif")
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == t
    # 32 px -> ceil(128 / 32) = 4x: two rows of 128 px cells, plus padding, labels and header.
    assert frames.shape[1] >= 2 * 128 and frames.shape[2] >= 2 * 128
    for frame in frames:
        rows, cols, dark = _check_cells_and_text(frame, n_rows=2, n_cols=2, cell_px=128)
        assert dark[: rows[0][0]].any()  # the "t = i" header above the first row
        assert dark[:, : cols[0][0]].any()  # the row labels left of the first column
        # Labels are drawn at a legible size (~15 px glyphs, not the 11 px bitmap font).
        label_rows = np.flatnonzero(dark[rows[0][0]:rows[0][1], : cols[0][0]].any(axis=1))
        assert label_rows.max() - label_rows.min() >= 10
    # A non-multiple size still gets an integer factor: 24 px -> ceil(128 / 24) = 6x = 144 px.
    odd = torch.zeros(2, 3, 24, 24)
    odd[:, 0] = 1.0
    frames_odd = iio.imread(video_grid_gif({"a": odd}, tmp_path / "odd.gif"), index=None)
    _check_cells_and_text(frames_odd[0], n_rows=1, n_cols=1, cell_px=144)
    # min_frame_px is an option: 0 keeps the frames 1:1.
    frames_1to1 = iio.imread(video_grid_gif({"a": red}, tmp_path / "small.gif", min_frame_px=0), index=None)
    _check_cells_and_text(frames_1to1[0], n_rows=1, n_cols=1, cell_px=32)


def test_video_grid_gif_does_not_upscale_128px_frames(tmp_path):
    red = torch.zeros(2, 3, 128, 128)
    red[:, 0] = 1.0
    frames = iio.imread(video_grid_gif({"gt": red, "m": red}, tmp_path / "g.gif"), index=None)
    _check_cells_and_text(frames[0], n_rows=2, n_cols=1, cell_px=128)
    assert frames.shape[1] < 2 * 256  # not doubled
    big = torch.zeros(1, 3, 160, 160)
    big[:, 0] = 1.0
    frames_big = iio.imread(video_grid_gif({"gt": big}, tmp_path / "b.gif"), index=None)
    _check_cells_and_text(frames_big[0], n_rows=1, n_cols=1, cell_px=160)  # never shrunk


def test_contact_sheet_upscales_small_frames_and_labels_clear_frames(tmp_path):
    red = np.zeros((5, 3, 32, 32), dtype=np.uint8)
    red[:, 0] = 255
    img = read_png(contact_sheet_png({"obj_000: box #0": red, "obj_001: tri #1": red}, tmp_path / "s.png"))
    rows, cols, dark = _check_cells_and_text(img, n_rows=2, n_cols=5, cell_px=128)
    assert dark[:, : cols[0][0]].any()
    # 128 px frames are drawn 1:1 (unlabelled rows from an array [R, T, 3, H, W]).
    red_128 = red.repeat(4, axis=-1).repeat(4, axis=-2)[None]
    img_128 = read_png(contact_sheet_png(red_128, tmp_path / "t.png"))
    red_mask = (img_128[..., 0] > 200) & (img_128[..., 1] < 60) & (img_128[..., 2] < 60)
    assert [b - a for a, b in _cell_spans(red_mask.any(axis=1))] == [128]
    assert [b - a for a, b in _cell_spans(red_mask.any(axis=0))] == [128] * 5


def test_tsne_plot_tiny(tmp_path):
    rng = np.random.default_rng(0)
    emb = np.concatenate([rng.normal(loc=5 * i, size=(6, 4)) for i in range(3)])
    labels = {"family": ["box"] * 6 + ["tri"] * 6 + ["L"] * 6, "mass offset": rng.uniform(0, 1, 18)}
    img = read_png(tsne_plot(emb, labels, tmp_path / "tsne.png"))
    assert img.shape[1] > img.shape[0]  # two panels
    with pytest.raises(ValueError, match="18 values"):
        tsne_plot(emb, {"family": ["box"] * 5}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="N >= 4"):
        tsne_plot(emb[:3], {"f": [0, 1, 2]}, tmp_path / "bad.png")


def test_learning_curves_from_dict_and_csv_logger(tmp_path):
    p = learning_curves({"loss": torch.linspace(1, 0.1, 20), "kl": (np.arange(5) * 10, np.ones(5))},
                        tmp_path / "lc.png", logy=["loss"])
    read_png(p)
    # TorchRL CSVLogger layout (torchrl/record/loggers/csv.py): <exp>/scalars/<name>.csv, lines
    # "step,value", names with "/" become sub-folders. Written by hand: importing torchrl costs ~5 s.
    root = tmp_path / "logs" / "run"
    (root / "scalars" / "train").mkdir(parents=True)
    (root / "scalars" / "train" / "loss.csv").write_text("".join(f"{s},{1.0 / (s + 1)}\n" for s in range(5)))
    (root / "scalars" / "eval_psnr.csv").write_text("".join(f"{s},{20.0 + s}\n" for s in range(5)))
    # A wide CSV with a header row.
    (tmp_path / "wide.csv").write_text("step,a,b\n0,1,2\n1,3,4\n")
    read_png(learning_curves(tmp_path / "wide.csv", tmp_path / "lc3.png"))
    read_png(learning_curves(root, tmp_path / "lc2.png"))
    from evf_rl.evaluation.plots import _read_scalar_csvs

    series = _read_scalar_csvs(root)
    assert set(series) == {"train/loss", "eval_psnr"}
    np.testing.assert_allclose(series["eval_psnr"][0], [0, 1, 2, 3, 4])
    np.testing.assert_allclose(series["eval_psnr"][1], [20, 21, 22, 23, 24])
    wide = _read_scalar_csvs(tmp_path / "wide.csv")
    assert set(wide) == {"a", "b"}
    np.testing.assert_allclose(wide["b"][1], [2, 4])
    with pytest.raises(FileNotFoundError):
        learning_curves(tmp_path / "empty_dir_missing", tmp_path / "x.png")


def test_import_does_not_touch_home_config(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("MPLCONFIGDIR", "XDG_CONFIG_HOME", "XDG_CACHE_HOME")}
    env["HOME"] = str(tmp_path)
    code = (
        "import os; from evf_rl.evaluation.plots import per_step_curves; "
        f"per_step_curves({{'a': {{'psnr': ([1., 2.], [0.1, 0.1])}}}}, {str(tmp_path / 'c.png')!r}); "
        "print(os.environ['MPLCONFIGDIR'])"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert (tmp_path / "c.png").stat().st_size > 0
    assert not (tmp_path / ".config").exists() and not (tmp_path / ".cache").exists()
    assert "evf-rl-mpl-" in out.stdout


@pytest.mark.parametrize("kind", ["constant", "duplicates"])
def test_tsne_survives_degenerate_embeddings(tmp_path, kind):
    from evf_rl.evaluation.plots import tsne_plot

    x = np.ones((8, 5)) if kind == "constant" else np.repeat(np.random.default_rng(0).normal(size=(2, 5)), 4, axis=0)
    path = tsne_plot(x, {"object": [i // 2 for i in range(8)]}, tmp_path / "t.png")
    assert path.stat().st_size > 1000


def test_to_numpy_takes_tensors_off_the_graph_and_the_device_and_arrays_as_they_are():
    from evf_rl.evaluation.video_grids import to_numpy

    x = torch.ones(2, 3, requires_grad=True) * 2
    a = to_numpy(x)
    assert isinstance(a, np.ndarray) and a.shape == (2, 3) and (a == 2).all()
    assert to_numpy([1.5, 2.5]).tolist() == [1.5, 2.5] and to_numpy(np.zeros(3)).dtype == np.float64
