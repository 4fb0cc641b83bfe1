"""Atomic writes keep the old file on failure; the demo runs end to end on a tiny budget."""

from __future__ import annotations

import json
import os
import stat

import pytest
import torch

from evf_rl.utils.io import atomic_torch_save, atomic_write, atomic_write_text


def test_atomic_write_replaces_whole_files_with_normal_permissions(tmp_path):
    path = atomic_write_text(tmp_path / "sub" / "a.txt", "first")
    atomic_write_text(path, "second")
    assert path.read_text() == "second"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    atomic_torch_save({"x": torch.arange(3)}, tmp_path / "t.pt")
    assert torch.equal(torch.load(tmp_path / "t.pt", weights_only=True)["x"], torch.arange(3))


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = atomic_write_text(tmp_path / "a.txt", "good")

    def boom(f):
        f.write("partial")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError, match="mid-write"):
        atomic_write(path, boom)
    assert path.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_demo_runs_end_to_end(tmp_path):
    from evf_rl.demo import run_demo

    summary = run_demo(out=tmp_path / "demo", objects=3, pushes_per_object=8, steps=2, seed=0)
    out = tmp_path / "demo"
    assert summary["data"]["objects"] == 3 and summary["data"]["unseen"] == 1
    for f in ("contact_sheet.png", "evaluation/results.md", "evaluation/curves.png", "evaluation/predictions.gif",
              "control/results.md", "summary.json"):
        assert (out / f).stat().st_size > 0, f
    assert summary["control"]["gifs"], "the re-positioning episode GIF"
    assert set(summary["evaluation"]["methods"]) >= {"EVF", "SAVP", "SAVP-F", "copy-last-frame"}
    assert json.loads((out / "summary.json").read_text())["total_seconds"] > 0
