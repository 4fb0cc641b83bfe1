"""Shard format: atomic writes, checksums, validated memory-mapped reads, manifest."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from evf_rl.data.shards import write as shards_mod
from evf_rl.data.shards import (
    ARRAY_DTYPES,
    ARRAY_NAMES,
    SHARD_FILES,
    ShardError,
    clean_stale_tmp,
    list_shards,
    open_shard,
    read_manifest,
    shard_dir,
    validate_dataset,
    write_manifest,
    write_shard,
)

META = {"spec": {"name": "box", "mass": 0.4}, "split": "seen", "num_pushes": 2, "frames_per_push": 12, "seed": 3}


@pytest.fixture()
def arrays(make_synthetic_arrays):
    return make_synthetic_arrays(4, num_pushes=2, segment_pushes=(0, 1))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_round_trip_memmap_and_checksums(tmp_path, arrays):
    info = write_shard(tmp_path, 4, arrays, META)
    assert info.path == shard_dir(tmp_path, 4) == tmp_path / "shards" / "0004"
    assert sorted(os.listdir(info.path)) == sorted(SHARD_FILES)
    assert info.num_frames == 24
    assert info.bytes == sum((info.path / f).stat().st_size for f in SHARD_FILES)
    for name in ARRAY_NAMES:
        digest = hashlib.sha256((info.path / f"{name}.npy").read_bytes()).hexdigest()
        assert info.sha256[f"{name}.npy"] == digest
    entry = info.manifest_entry()
    assert entry == {"object_id": 4, "num_frames": 24, "bytes": info.bytes, "sha256": info.sha256}

    shard = open_shard(tmp_path, 4, verify=True)
    assert len(shard) == 24 and shard.object_id == 4 and shard.image_size == 16
    assert shard.spec == META["spec"] and isinstance(shard.spec, dict)
    assert shard.split == "seen"
    assert shard.meta["sha256"] == info.sha256 and shard.meta["seed"] == 3
    for name in ARRAY_NAMES:
        arr = shard.arrays[name]
        assert isinstance(arr, np.memmap), name
        assert arr.dtype == ARRAY_DTYPES[name]
        assert not arr.flags.writeable
        np.testing.assert_array_equal(arr, arrays[name])
    assert list_shards(tmp_path) == [4]


def test_overwrite_replaces_shard(tmp_path, arrays):
    write_shard(tmp_path, 4, arrays, META)
    changed = dict(arrays, pixels=np.zeros_like(arrays["pixels"]))
    with pytest.raises(FileExistsError):
        write_shard(tmp_path, 4, changed, META, overwrite=False)
    write_shard(tmp_path, 4, changed, META)
    assert not open_shard(tmp_path, 4, verify=True).arrays["pixels"].any()
    assert os.listdir(tmp_path / "shards") == ["0004"]


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a: a.pop("pusher_mask"), "missing \\['pusher_mask'\\]"),
        (lambda a: a.update(push_index=a["push_index"].astype(np.int64)), "'push_index' must have dtype int32, got int64"),
        (lambda a: a.update(action=a["action"][:-1]), "'action' has 23 frames"),
        (lambda a: a.update(pixels=a["pixels"][:, :, :8]), "square frames \\(H = W\\)"),
        (lambda a: a.update(pusher_mask=a["pusher_mask"][:, :, :8, :8]), "'pusher_mask' has 8x8 frames but other arrays have 16x16"),
        (lambda a: a.update(object_pose=a["object_pose"][:, :2]), "'object_pose' must have shape \\[N, 3\\]"),
        (lambda a: a["segment_start"].__setitem__(0, False), "'segment_start'\\[0\\] must be True"),
    ],
)
def test_write_rejects_bad_arrays(tmp_path, arrays, change, match):
    arrays = {k: v.copy() for k, v in arrays.items()}
    change(arrays)
    with pytest.raises((TypeError, ValueError), match=match):
        write_shard(tmp_path, 4, arrays, META)
    assert list_shards(tmp_path) == []


def test_write_rejects_inconsistent_meta(tmp_path, arrays):
    with pytest.raises(ValueError, match="num_pushes=3"):
        write_shard(tmp_path, 4, arrays, dict(META, num_pushes=3))
    with pytest.raises(ValueError, match="object_id"):
        write_shard(tmp_path, 4, arrays, dict(META, object_id=5))
    with pytest.raises(TypeError, match="JSON"):
        write_shard(tmp_path, 4, arrays, dict(META, seed=np.int64(1)))


def _data_offset(path) -> int:
    with open(path, "rb") as f:
        np.lib.format.read_magic(f)
        np.lib.format.read_array_header_1_0(f)
        return f.tell()


def test_truncated_file(tmp_path, arrays):
    path = write_shard(tmp_path, 4, arrays, META).path / "pixels.npy"
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size - 100)
    with pytest.raises(ShardError, match="truncated") as err:
        open_shard(tmp_path, 4)
    assert str(err.value).startswith(str(path))
    assert err.value.path == path


def test_bad_checksum_found_only_with_verify(tmp_path, arrays):
    path = write_shard(tmp_path, 4, arrays, META).path / "action.npy"
    data = bytearray(path.read_bytes())
    data[_data_offset(path) + 5] ^= 0xFF
    path.write_bytes(bytes(data))
    open_shard(tmp_path, 4)  # sizes and headers are fine
    with pytest.raises(ShardError, match="checksum mismatch") as err:
        open_shard(tmp_path, 4, verify=True)
    assert str(err.value).startswith(str(path))


def test_missing_file(tmp_path, arrays):
    path = write_shard(tmp_path, 4, arrays, META).path / "pusher_pos.npy"
    path.unlink()
    with pytest.raises(ShardError, match="missing") as err:
        open_shard(tmp_path, 4)
    assert str(err.value).startswith(str(path))
    with pytest.raises(ShardError, match="missing") as err:
        open_shard(tmp_path, 9)
    assert str(err.value).startswith(str(shard_dir(tmp_path, 9)))


def test_wrong_dtype_and_length_on_disk(tmp_path, arrays):
    root = write_shard(tmp_path, 4, arrays, META).path
    np.save(root / "push_index.npy", arrays["push_index"].astype(np.int64))
    with pytest.raises(ShardError, match="dtype is int64, expected int32") as err:
        open_shard(tmp_path, 4)
    assert str(err.value).startswith(str(root / "push_index.npy"))
    np.save(root / "push_index.npy", arrays["push_index"])
    np.save(root / "pusher_pos.npy", arrays["pusher_pos"][:20])
    with pytest.raises(ShardError, match="agree on N") as err:
        open_shard(tmp_path, 4)
    assert str(err.value).startswith(str(root / "pusher_pos.npy"))


def test_corrupt_meta(tmp_path, arrays):
    meta = write_shard(tmp_path, 4, arrays, META).path / "meta.json"
    meta.write_text("{not json")
    with pytest.raises(ShardError, match="not valid JSON") as err:
        open_shard(tmp_path, 4)
    assert str(err.value).startswith(str(meta))


def test_interrupted_write_leaves_no_partial_dir(tmp_path, arrays, monkeypatch):
    real = np.lib.format.write_array
    calls = {"n": 0}

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt("killed mid-write")
        return real(*args, **kwargs)

    monkeypatch.setattr(np.lib.format, "write_array", failing)
    with pytest.raises(KeyboardInterrupt):
        write_shard(tmp_path, 4, arrays, META)
    assert os.listdir(tmp_path / "shards") == []
    assert list_shards(tmp_path) == []

    # A previous complete shard survives a failed rewrite untouched.
    monkeypatch.setattr(np.lib.format, "write_array", real)
    info = write_shard(tmp_path, 4, arrays, META)
    calls["n"] = 0
    monkeypatch.setattr(np.lib.format, "write_array", failing)
    with pytest.raises(KeyboardInterrupt):
        write_shard(tmp_path, 4, dict(arrays, pixels=np.zeros_like(arrays["pixels"])), META)
    assert os.listdir(tmp_path / "shards") == ["0004"]
    np.testing.assert_array_equal(open_shard(tmp_path, 4, verify=True).arrays["pixels"], arrays["pixels"])
    assert open_shard(tmp_path, 4).meta["sha256"] == info.sha256


def test_failure_at_rename_leaves_no_partial_dir(tmp_path, arrays, monkeypatch):
    def no_replace(src, dst):
        raise OSError("disk gone")

    monkeypatch.setattr(shards_mod.os, "replace", no_replace)
    with pytest.raises(OSError, match="disk gone"):
        write_shard(tmp_path, 4, arrays, META)
    assert os.listdir(tmp_path / "shards") == []


def test_stale_tmp_ignored_by_readers_cleaned_by_writers(tmp_path, arrays):
    write_shard(tmp_path, 1, arrays, META)
    dead = _dead_pid()
    stale = tmp_path / "shards" / f".tmp-0004-{dead}"
    stale.mkdir()
    (stale / "pixels.npy").write_bytes(b"partial")
    live = tmp_path / "shards" / f".tmp-0004-{os.getppid()}"  # a writer that is still running
    live.mkdir()
    assert list_shards(tmp_path) == [1]
    problems = validate_dataset(tmp_path, verify=False)
    assert problems == [f"{tmp_path / 'manifest.json'}: manifest is missing"]  # temporary dirs are not shards
    write_shard(tmp_path, 4, arrays, META)
    assert not stale.exists()
    assert live.exists()
    assert list_shards(tmp_path) == [1, 4]
    assert clean_stale_tmp(tmp_path) == []


def test_manifest_round_trip_and_format_checks(tmp_path, arrays):
    info = write_shard(tmp_path, 4, arrays, META)
    manifest = {
        "catalogue": "omnipush-sim",
        "split": "seen",
        "seed": 7,
        "image_size": 16,
        "frames_per_push": 12,
        "pushes_per_object": 2,
        "versions": {"numpy": np.__version__},
        "shards": {"0004": info.manifest_entry()},
    }
    path = write_manifest(tmp_path, manifest)
    assert path == tmp_path / "manifest.json"
    assert sorted(os.listdir(tmp_path)) == ["manifest.json", "shards"]  # no temporary file left
    back = read_manifest(tmp_path)
    assert back == {**manifest, "format": "evf-rl-shards", "format_version": 1}
    assert validate_dataset(tmp_path) == []

    path.write_text(json.dumps({**back, "format": "something-else"}))
    with pytest.raises(ShardError, match="format 'something-else', expected 'evf-rl-shards'") as err:
        read_manifest(tmp_path)
    assert str(err.value).startswith(str(path))
    path.write_text(json.dumps({**back, "format_version": 2}))
    with pytest.raises(ShardError, match="newer than the supported 1"):
        read_manifest(tmp_path)
    stale = tmp_path / f".tmp-manifest.json-{_dead_pid()}"
    stale.write_text("{")
    write_manifest(tmp_path, back)
    assert not stale.exists() and read_manifest(tmp_path) == back
    path.unlink()
    with pytest.raises(ShardError, match="manifest is missing"):
        read_manifest(tmp_path)
    with pytest.raises(ValueError, match="format_version"):
        write_manifest(tmp_path, {"format_version": 2})


def test_validate_dataset_reports_problems(fresh_dataset):
    assert validate_dataset(fresh_dataset) == []
    action = shard_dir(fresh_dataset, 1) / "action.npy"
    data = bytearray(action.read_bytes())
    data[-1] ^= 0x01
    action.write_bytes(bytes(data))
    assert validate_dataset(fresh_dataset, verify=False) == []
    problems = validate_dataset(fresh_dataset)
    assert len(problems) == 1 and problems[0].startswith(str(action))
    with pytest.raises(ShardError, match="1 problem"):
        validate_dataset(fresh_dataset, strict=True)

    manifest = read_manifest(fresh_dataset)
    del manifest["shards"]["0000"]
    manifest["shards"]["0003"] = {"object_id": 3, "num_frames": 24}
    write_manifest(fresh_dataset, manifest)
    problems = validate_dataset(fresh_dataset, verify=False)
    assert any("not listed" in p and p.startswith(str(shard_dir(fresh_dataset, 0))) for p in problems)
    assert any(p.startswith(str(shard_dir(fresh_dataset, 3))) and "missing" in p for p in problems)
