"""Appending pushes to a dataset (evf_rl.data.shards.append_pushes): one transaction over shards and manifest."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from evf_rl.data import EpisodicDataset
from evf_rl.data.shards import (
    NewPushes,
    ShardError,
    append_pushes,
    clean_stale_tmp,
    list_shards,
    open_shard,
    read_manifest,
    validate_dataset,
)
from evf_rl.data.shards import append as append_mod
from evf_rl.data.shards import write as write_mod

SPEC = {"name": "obj0", "family": "box", "mass": 0.5}  # the spec tests/data/conftest.py gives object 0


def _new(make_arrays, object_id: int, *, pushes: int = 2, seed: int = 9, spec=None, split=None) -> NewPushes:
    return NewPushes(make_arrays(object_id, num_pushes=pushes, segment_pushes=(0,), seed=seed), spec=spec, split=split)


def _leftovers(root) -> list[str]:
    return sorted(p.name for p in (root / "shards").iterdir() if p.name.startswith((".tmp-", ".old-")))


@pytest.fixture()
def dataset(make_synthetic_dataset, tmp_path):
    """Objects 0 and 1 (seen), 2 pushes each, catalogue "synthetic"."""
    return make_synthetic_dataset(tmp_path / "ds", splits={0: "seen", 1: "seen"}, num_pushes=2, segment_pushes=(0,))


def test_new_pushes_are_appended_after_the_shards_frames(dataset, make_synthetic_arrays):
    before = {name: np.array(a) for name, a in open_shard(dataset, 0).arrays.items()}
    new = _new(make_synthetic_arrays, 0, pushes=3)
    manifest = append_pushes(dataset, {0: new}, frames_per_push=12, settings={"catalogue": "synthetic"})
    shard = open_shard(dataset, 0, verify=True)
    assert len(shard) == 24 + 36 and shard.meta["num_pushes"] == 5 and shard.meta["num_recentres"] == 1
    for name in ("pixels", "action", "object_pose", "pusher_pos", "pusher_mask"):
        np.testing.assert_array_equal(shard.arrays[name][:24], before[name])
        np.testing.assert_array_equal(shard.arrays[name][24:], new.arrays[name])
    np.testing.assert_array_equal(shard.arrays["push_index"], np.repeat(np.arange(5), 12))
    assert np.flatnonzero(shard.arrays["segment_start"]).tolist() == [0, 24]  # the new pushes start a segment
    assert shard.spec == SPEC and shard.split == "seen"  # the shard keeps its own spec and split
    assert manifest == read_manifest(dataset)
    assert manifest["shards"]["0000"]["sha256"] == shard.meta["sha256"]
    assert manifest["pushes_per_object"] is None  # object 1 still has 2 pushes
    assert validate_dataset(dataset) == [] and _leftovers(dataset) == []
    assert not (dataset / ".lock").exists()


def test_a_new_object_gets_a_new_shard_and_needs_a_spec_and_split(dataset, make_synthetic_arrays):
    with pytest.raises(ValueError, match="object 7 has no shard .* need a spec and a split"):
        append_pushes(dataset, {7: _new(make_synthetic_arrays, 7)}, frames_per_push=12)
    manifest = append_pushes(dataset, {7: _new(make_synthetic_arrays, 7, spec={"name": "obj7"}, split="unseen")},
                             frames_per_push=12, seed=4)
    assert list_shards(dataset) == [0, 1, 7] and manifest["object_ids"] == [0, 1, 7]
    shard = open_shard(dataset, 7, verify=True)
    assert shard.meta["num_pushes"] == 2 and shard.meta["seed"] == 4 and shard.split == "unseen"
    assert manifest["pushes_per_object"] == 2  # every shard still has 2 pushes
    assert EpisodicDataset(dataset, split="unseen", clip_length=4, support_size=1).object_ids == [7]


def test_pushes_that_do_not_fit_the_dataset_are_refused(dataset, make_synthetic_arrays):
    with pytest.raises(ValueError, match="made with another spec"):
        append_pushes(dataset, {0: _new(make_synthetic_arrays, 0, spec={"name": "other"})}, frames_per_push=12)
    with pytest.raises(ValueError, match="'catalogue': \\('synthetic', 'omnipush-sim'\\)"):
        append_pushes(dataset, {0: _new(make_synthetic_arrays, 0)}, frames_per_push=12,
                      settings={"catalogue": "omnipush-sim"})
    with pytest.raises(ValueError, match="image_size"):
        small = NewPushes(make_synthetic_arrays(0, num_pushes=2, segment_pushes=(0,), image_size=8))
        append_pushes(dataset, {0: small}, frames_per_push=12)
    with pytest.raises(ValueError, match="no whole pushes"):
        append_pushes(dataset, {0: _new(make_synthetic_arrays, 0)}, frames_per_push=10)
    with pytest.raises(TypeError, match="'action' must have dtype float32"):
        bad = make_synthetic_arrays(0, num_pushes=2, segment_pushes=(0,))
        append_pushes(dataset, {0: NewPushes(dict(bad, action=bad["action"].astype(np.float64)))}, frames_per_push=12)
    assert validate_dataset(dataset) == [] and open_shard(dataset, 0).meta["num_pushes"] == 2


def test_a_corrupt_shard_is_not_grown(dataset, make_synthetic_arrays):
    path = open_shard(dataset, 0).path / "action.npy"
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ShardError, match="checksum mismatch"):
        append_pushes(dataset, {0: _new(make_synthetic_arrays, 0)}, frames_per_push=12)


def test_a_failed_commit_puts_every_previous_shard_back(dataset, make_synthetic_arrays, monkeypatch):
    manifest_text = (dataset / "manifest.json").read_text()
    sha = {o: open_shard(dataset, o).meta["sha256"] for o in (0, 1)}

    def killed(*args, **kwargs):
        raise KeyboardInterrupt("killed before the manifest")

    monkeypatch.setattr(append_mod, "write_manifest", killed)
    pushes = {0: _new(make_synthetic_arrays, 0), 1: _new(make_synthetic_arrays, 1),
              5: _new(make_synthetic_arrays, 5, spec={"name": "obj5"}, split="seen")}
    with pytest.raises(KeyboardInterrupt):
        append_pushes(dataset, pushes, frames_per_push=12)
    assert (dataset / "manifest.json").read_text() == manifest_text
    assert {o: open_shard(dataset, o, verify=True).meta["sha256"] for o in (0, 1)} == sha
    assert list_shards(dataset) == [0, 1] and _leftovers(dataset) == [] and validate_dataset(dataset) == []


def test_a_failed_install_of_the_second_shard_puts_the_first_back(dataset, make_synthetic_arrays, monkeypatch):
    manifest_text = (dataset / "manifest.json").read_text()
    sha = {o: open_shard(dataset, o).meta["sha256"] for o in (0, 1)}
    real, installs = os.replace, []

    def replace(src, dst):
        if os.path.basename(src).startswith(".tmp-"):  # a staged shard moving onto its name
            installs.append(src)
            if len(installs) == 2:
                raise OSError("disk gone")
        return real(src, dst)

    monkeypatch.setattr(write_mod.os, "replace", replace)
    with pytest.raises(OSError, match="disk gone"):
        append_pushes(dataset, {0: _new(make_synthetic_arrays, 0), 1: _new(make_synthetic_arrays, 1)},
                      frames_per_push=12)
    monkeypatch.setattr(write_mod.os, "replace", real)
    assert len(installs) == 2
    assert (dataset / "manifest.json").read_text() == manifest_text
    assert {o: open_shard(dataset, o, verify=True).meta["sha256"] for o in (0, 1)} == sha
    assert _leftovers(dataset) == [] and validate_dataset(dataset) == []


def test_a_writer_killed_before_its_commit_is_rolled_back_by_the_next(dataset, make_synthetic_arrays, tmp_path):
    """SIGKILL after the shard is installed, before the manifest: the next writer puts the old one back."""
    manifest_text = (dataset / "manifest.json").read_text()
    old = open_shard(dataset, 0).meta["sha256"]
    np.savez(tmp_path / "new.npz", **make_synthetic_arrays(0, num_pushes=1, segment_pushes=(0,), seed=3))
    code = ("import os, signal, sys, numpy as np\n"
            "from evf_rl.data.shards import NewPushes, append_pushes, append\n"
            "append.write_manifest = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)\n"
            "arrays = dict(np.load(sys.argv[2]))\n"
            "append_pushes(sys.argv[1], {0: NewPushes(arrays)}, frames_per_push=12)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(dataset), str(tmp_path / "new.npz")], timeout=120)
    assert proc.returncode == -9
    assert (dataset / "manifest.json").read_text() == manifest_text
    assert [name.split("-")[1] for name in _leftovers(dataset)] == ["0000"]  # the old shard, renamed aside
    assert any("checksums differ" in p for p in validate_dataset(dataset))  # caught, never silently read
    assert clean_stale_tmp(dataset)  # what the next writer does first
    assert open_shard(dataset, 0, verify=True).meta["sha256"] == old
    assert _leftovers(dataset) == [] and validate_dataset(dataset) == []
    assert json.loads(manifest_text)["shards"]["0000"]["sha256"] == old
