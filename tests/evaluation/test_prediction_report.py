"""Tests for evf_rl.evaluation.prediction_report: results.md / results.json written from a results dict, and
the pictures (end to end in test_prediction.py)."""

from __future__ import annotations

import json

import torch

from evf_rl.evaluation.prediction_report import draw_plots, markdown, write_results


def _results() -> dict:
    summary = {"mean": 20.0, "mean_se": 0.5, "last": 19.0, "last_se": 0.4, "per_step_mean": [21.0, 19.0],
               "per_step_se": [0.5, None]}
    entry = {"metrics": {"psnr": summary}, "single_sample": {"psnr": summary}, "mean_over_n": {"psnr": summary}}
    protocol = {"split": "unseen", "num_samples": 1, "clips": 2, "objects": 1, "context_frames": 2, "horizon": 2,
                "horizons": [2], "support_size": 1, "support_length": 4, "finetune_steps": 0, "finetune_lr": 5e-4,
                "seed": 0, "metrics": ["psnr"]}
    return {"protocol": protocol, "methods": {"copy-last-frame": entry}, "notes": ["a note"], "files": {}}


def test_the_results_are_written_as_json_and_as_the_markdown_table(tmp_path):
    results = _results()
    write_results(tmp_path, results)
    assert json.loads((tmp_path / "results.json").read_text()) == results
    table = (tmp_path / "results.md").read_text()
    assert table == markdown(results)
    assert "| copy-last-frame | 20.00 ± 0.50 | 19.00 ± 0.40 | n/a | n/a | n/a | n/a |" in table.splitlines()
    assert "| copy-last-frame | 2 + 2 | 20.00 ± 0.50 | 20.00 ± 0.50 |" in table.splitlines()
    assert table.endswith("Notes:\n- a note\n") and not list(tmp_path.glob("*.tmp*"))


def test_the_pictures_are_drawn_and_a_failing_one_is_noted(tmp_path):
    results = _results()
    notes: list[str] = []
    frames = torch.zeros(1, 4, 3, 16, 16, dtype=torch.uint8)
    files = draw_plots(results, results["methods"], {"ground truth": frames, "copy-last-frame": frames},
                       [("tsne", torch.zeros(1, 2), {"object": ["0"]}, tmp_path / "tsne.png")], out=tmp_path,
                       metrics=["psnr"], C=2, train_lengths={12}, samples=1, split="unseen", seed=0, notes=notes)
    assert files["curves"] == str(tmp_path / "curves.png") and (tmp_path / "curves.png").stat().st_size > 0
    assert files["predictions"] == str(tmp_path / "predictions.gif") and (tmp_path / "predictions.gif").exists()
    assert "tsne" not in files and len(notes) == 1 and notes[0].startswith("plot tsne.png failed: ")
