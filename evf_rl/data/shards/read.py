"""Opening a shard with its checks, listing a dataset's shards, and keeping a valid one on resume."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from evf_rl.data.shards.format import (
    ARRAY_DTYPES,
    ARRAY_NAMES,
    META_NAME,
    SHARD_FILES,
    SHARD_PATTERN,
    SHARDS_SUBDIR,
    Shard,
    ShardError,
    check_format,
    check_shape,
    read_json,
    read_npy_header,
    sha256_file,
    shard_dir,
)

__all__ = ["existing_shard_entry", "list_shards", "open_shard"]

logger = logging.getLogger(__name__)


def open_shard(root: str | os.PathLike, object_id: int, *, verify: bool = False) -> Shard:
    """Opens one object's shard, memory-mapped, after checking it.

    Checks, in order: ``meta.json`` is present, valid, of this format and this object; every
    ``.npy`` file is present with the dtype and per-frame shape of the contract, the same N and the
    same image size (also ``meta["image_size"]`` / ``meta["num_frames"]``); each file's size equals
    its header's promise (a truncated or padded file is caught without reading it). With
    ``verify=True`` the SHA-256 of every ``.npy`` file is recomputed and compared with ``meta.json``.

    Args:
        root: the dataset directory.
        object_id: catalogue index of the object.
        verify: also check the checksums (reads every byte).

    Returns:
        A :class:`Shard` whose arrays are read-only ``np.memmap``.

    Raises:
        ShardError: anything is missing or wrong; the message starts with the offending path.

    """
    path = shard_dir(root, object_id)
    if not path.is_dir():
        raise ShardError(path, f"shard directory of object {object_id} is missing")
    meta_path = path / META_NAME
    meta = read_json(meta_path, "shard metadata")
    check_format(meta_path, meta, "shard metadata")
    if meta.get("object_id") != object_id:
        raise ShardError(meta_path, f"object_id is {meta.get('object_id')!r}, expected {object_id}")
    sha = meta.get("sha256")
    if not isinstance(sha, dict) or any(f"{n}.npy" not in sha for n in ARRAY_NAMES):
        raise ShardError(meta_path, f"'sha256' must map every file of {list(SHARD_FILES[:-1])} to a hex digest")
    spec = meta.get("spec", {})
    if not isinstance(spec, dict):
        raise ShardError(meta_path, f"'spec' must be a dict, got {type(spec).__name__}")

    n: int | None = None
    s: int | None = None
    headers = {}
    for name in ARRAY_NAMES:
        fpath = path / f"{name}.npy"
        shape, dtype, offset = read_npy_header(fpath)
        if dtype != ARRAY_DTYPES[name]:
            raise ShardError(fpath, f"dtype is {dtype}, expected {ARRAY_DTYPES[name]}")
        try:
            n, s = check_shape(name, shape, n, s, where="header")
        except ValueError as err:
            raise ShardError(fpath, str(err)) from None
        expected_size = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        size = fpath.stat().st_size
        if size != expected_size:
            state = "truncated" if size < expected_size else "longer than its header says"
            raise ShardError(fpath, f"file is {state}: {size} bytes, header implies {expected_size}")
        headers[name] = shape
    if n != meta.get("num_frames", n):
        raise ShardError(meta_path, f"num_frames is {meta.get('num_frames')!r} but the arrays hold {n} frames")
    if s != meta.get("image_size", s):
        raise ShardError(meta_path, f"image_size is {meta.get('image_size')!r} but the frames are {s}x{s}")
    if n == 0:
        raise ShardError(path / "pixels.npy", "shard holds no frames")

    if verify:
        for name in ARRAY_NAMES:
            fname = f"{name}.npy"
            digest = sha256_file(path / fname)
            if digest != sha[fname]:
                raise ShardError(path / fname, f"checksum mismatch: sha256 {digest}, meta.json records {sha[fname]}")

    arrays: dict[str, np.ndarray] = {}
    for name in ARRAY_NAMES:
        fpath = path / f"{name}.npy"
        try:
            arrays[name] = np.load(fpath, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError) as err:
            raise ShardError(fpath, f"cannot memory-map ({err})") from err
    if not bool(arrays["segment_start"][0]):
        raise ShardError(path / "segment_start.npy", "segment_start[0] must be True")
    return Shard(object_id=int(object_id), spec=spec, arrays=arrays, meta=meta, path=path)


def list_shards(root: str | os.PathLike) -> list[int]:
    """Object ids of the finished shards under ``root/shards`` (temporary directories ignored), sorted."""
    shards = Path(root) / SHARDS_SUBDIR
    if not shards.is_dir():
        return []
    ids = []
    for entry in shards.iterdir():
        if SHARD_PATTERN.match(entry.name) and entry.is_dir() and f"{int(entry.name):04d}" == entry.name:
            ids.append(int(entry.name))
    return sorted(ids)


def existing_shard_entry(root: str | os.PathLike, object_id: int, expect: Mapping[str, Any], *,
                         spec: Mapping[str, Any] | None = None) -> dict | None:
    """The manifest entry of a valid existing shard made with the same settings, or None.

    A resuming writer keeps such a shard: it is present, its checksums verify, every ``expect`` item
    equals its ``meta.json``'s (and ``spec``, when given, its spec). Otherwise (missing, corrupt or
    made otherwise: logged) it is to be written again.

    Args:
        root: the dataset directory.
        object_id: catalogue index of the object.
        expect: ``meta.json`` items the shard must have (e.g. ``seed``, ``num_pushes``).
        spec: the spec the shard must record (None: not checked).

    Returns:
        ``ShardInfo.manifest_entry()`` of the shard as it is on disk, or None (write it again).
    """
    if not shard_dir(root, object_id).exists():
        return None
    try:
        shard = open_shard(root, object_id, verify=True)
    except ShardError as err:
        logger.warning("rewriting invalid shard: %s", err)
        return None
    bad = [key for key, value in expect.items() if shard.meta.get(key) != value]
    if spec is not None and shard.spec != dict(spec):
        bad.append("spec")
    if bad:
        logger.warning("rewriting shard %s: its %s differ from this run's", shard.path, bad)
        return None
    size = sum(p.stat().st_size for p in shard.path.iterdir())
    return {"object_id": object_id, "num_frames": len(shard), "bytes": size, "sha256": dict(shard.meta["sha256"])}
