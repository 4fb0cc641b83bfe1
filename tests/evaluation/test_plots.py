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
