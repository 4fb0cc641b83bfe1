"""Writing one shard atomically, and opening one with its checks."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from evf_rl.data.format import (
    _FRAME_SHAPES,
    _OLD_PREFIX,
    _SHARD_RE,
    _TMP_PREFIX,
    ARRAY_DTYPES,
    ARRAY_NAMES,
    FORMAT_NAME,
    FORMAT_VERSION,
    META_NAME,
    SHARD_FILES,
    SHARDS_SUBDIR,
    Shard,
    ShardError,
    ShardInfo,
    _check_format,
    _check_object_id,
    _fsync_dir,
    _read_json,
    _read_npy_header,
    _sha256_file,
    clean_stale_tmp,
    shard_dir,
)

logger = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------- writing


class _HashingWriter:
    """A write-only file wrapper that hashes what passes through (lets np.save hash in one pass)."""

    def __init__(self, f) -> None:
        self._f = f
        self.hash = hashlib.sha256()

    def write(self, data) -> int:
        mv = memoryview(data).cast("B")
        self.hash.update(mv)
        return self._f.write(mv)


def _check_arrays(arrays: Mapping[str, np.ndarray], image_size: int | None) -> tuple[int, int]:
    """Checks names, dtypes and shapes of arrays to write; returns (N, S)."""
    missing = [n for n in ARRAY_NAMES if n not in arrays]
    extra = [n for n in arrays if n not in ARRAY_DTYPES]
    if missing or extra:
        raise ValueError(
            f"write_shard: arrays must have exactly the keys {list(ARRAY_NAMES)}; "
            f"missing {missing}, unexpected {extra}"
        )
    n: int | None = None
    s: int | None = image_size
    for name in ARRAY_NAMES:
        arr = arrays[name]
        if not isinstance(arr, np.ndarray):
            raise TypeError(f"write_shard: {name!r} must be a numpy array, got {type(arr).__name__}")
        if arr.dtype != ARRAY_DTYPES[name]:
            raise TypeError(
                f"write_shard: {name!r} must have dtype {ARRAY_DTYPES[name]}, got {arr.dtype} "
                f"(convert explicitly, e.g. arr.astype(np.{ARRAY_DTYPES[name].name}))"
            )
        n, s = _check_shape(name, tuple(arr.shape), n, s, where="write_shard")
    assert n is not None and s is not None
    if n < 1:
        raise ValueError("write_shard: a shard needs at least one frame, got N=0")
    return n, s


def _check_shape(
    name: str, shape: tuple[int, ...], n: int | None, s: int | None, *, where: str
) -> tuple[int, int | None]:
    expected = _FRAME_SHAPES[name]
    names = iter("HW")
    pretty = "[" + ", ".join(["N"] + [str(d) if isinstance(d, int) else d if d != "S" else next(names)
                                      for d in expected]) + "]"
    if len(shape) != 1 + len(expected):
        raise ValueError(f"{where}: {name!r} must have shape {pretty}, got {list(shape)}")
    if n is not None and shape[0] != n:
        raise ValueError(
            f"{where}: {name!r} has {shape[0]} frames but {ARRAY_NAMES[0]!r} has {n}; all arrays must agree on N"
        )
    for got, want in zip(shape[1:], expected):
        if isinstance(want, int) and got != want:
            raise ValueError(f"{where}: {name!r} must have shape {pretty}, got {list(shape)}")
    square = {got for got, want in zip(shape[1:], expected) if want == "S"}
    if len(square) > 1:
        raise ValueError(f"{where}: {name!r} must have shape {pretty} with square frames (H = W), got {list(shape)}")
    if square:
        (size,) = square
        if s is not None and size != s:
            raise ValueError(
                f"{where}: {name!r} has {size}x{size} frames but other arrays have {s}x{s}, got shape {list(shape)}"
            )
        s = size
    return shape[0], s


def _checked_meta(object_id: int, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> tuple[dict, int]:
    """``meta`` checked against the arrays and completed (id, N, size, format); returns it and N."""
    meta = dict(meta)
    if "object_id" in meta and meta["object_id"] != object_id:
        raise ValueError(f"write_shard: meta['object_id']={meta['object_id']!r} but object_id={object_id}")
    image_size = meta.get("image_size")
    n, s = _check_arrays(arrays, None)
    if image_size is not None and image_size != s:
        raise ValueError(f"write_shard: meta['image_size']={image_size!r} but the arrays have H = W = {s}")
    if meta.get("num_pushes") is not None and meta.get("frames_per_push") is not None:
        if meta["num_pushes"] * meta["frames_per_push"] != n:
            raise ValueError(
                f"write_shard: meta says num_pushes={meta['num_pushes']} x frames_per_push={meta['frames_per_push']} "
                f"frames but the arrays have N={n}"
            )
    if not bool(arrays["segment_start"][0]):
        raise ValueError("write_shard: 'segment_start'[0] must be True (frame 0 starts a segment)")
    if "spec" in meta and not isinstance(meta["spec"], Mapping):
        raise TypeError(f"write_shard: meta['spec'] must be a dict (ObjectSpec.to_dict()), got {type(meta['spec']).__name__}")
    meta.update(
        object_id=object_id, num_frames=n, image_size=s, format=FORMAT_NAME, format_version=FORMAT_VERSION
    )
    try:
        json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise TypeError(f"write_shard: meta must be JSON-serialisable: {err}") from err

    return meta, n


def _write_files(tmp: Path, arrays: Mapping[str, np.ndarray], meta: dict) -> tuple[dict[str, str], int]:
    """Writes and fsyncs every ``.npy`` file and ``meta.json`` (with their SHA-256) into ``tmp``;
    returns the checksums and the bytes written."""
    sha: dict[str, str] = {}
    total = 0
    for name in ARRAY_NAMES:
        fname = f"{name}.npy"
        with open(tmp / fname, "wb") as f:
            w = _HashingWriter(f)
            np.lib.format.write_array(w, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            f.flush()
            os.fsync(f.fileno())
        sha[fname] = w.hash.hexdigest()
        total += (tmp / fname).stat().st_size
    meta["sha256"] = sha
    meta_bytes = (json.dumps(meta, indent=1, sort_keys=True) + "\n").encode()
    with open(tmp / META_NAME, "wb") as f:
        f.write(meta_bytes)
        f.flush()
        os.fsync(f.fileno())
    total += len(meta_bytes)
    return sha, total


def write_shard(
    root: str | os.PathLike,
    object_id: int,
    arrays: Mapping[str, np.ndarray],
    meta: Mapping[str, Any],
    *,
    overwrite: bool = True,
) -> ShardInfo:
    """Writes one object's shard atomically and returns what the manifest needs.

    The files go into ``root/shards/.tmp-<object_id:04d>-<pid>``, are fsynced, and the directory is
    renamed onto ``root/shards/<object_id:04d>`` with :func:`os.replace`. An exception anywhere
    before the rename removes the temporary directory and leaves any previous shard untouched.

    Args:
        root: the dataset directory (created if missing).
        object_id: catalogue index of the object.
        arrays: ``{name: array}`` for exactly the names of :data:`ARRAY_NAMES`, with the dtypes of
            :data:`ARRAY_DTYPES` (no implicit conversion) and a common frame count N.
        meta: JSON-serialisable metadata, by contract ``spec`` (``ObjectSpec.to_dict()``), ``split``
            ("seen"/"unseen"), ``num_pushes``, ``frames_per_push``, ``image_size``, ``seed``.
            ``object_id``, ``num_frames``, ``format``, ``format_version`` and ``sha256`` are filled
            in here; given values of ``object_id``/``image_size``/``num_pushes * frames_per_push``
            must agree with the arrays.
        overwrite: replace an existing shard of this object (the old one is moved aside and deleted
            after the new one is in place). If False an existing shard raises FileExistsError.

    Returns:
        A :class:`ShardInfo`; ``info.manifest_entry()`` is the manifest's entry for this shard.

    Raises:
        ValueError, TypeError: arrays or meta do not follow the contract.

    Examples:
        >>> import tempfile, numpy as np
        >>> from evf_rl.data.shards import write_shard, open_shard
        >>> n, s = 24, 16
        >>> arrays = {"pixels": np.zeros((n, 3, s, s), np.uint8), "action": np.zeros((n, 4), np.float32),
        ...           "object_pose": np.zeros((n, 3), np.float32), "pusher_pos": np.zeros((n, 2), np.float32),
        ...           "pusher_mask": np.zeros((n, 1, s, s), bool), "push_index": np.repeat(np.arange(2, dtype=np.int32), 12),
        ...           "segment_start": np.eye(1, n, dtype=bool)[0]}
        >>> root = tempfile.mkdtemp()
        >>> info = write_shard(root, 3, arrays, {"spec": {}, "split": "seen", "num_pushes": 2, "frames_per_push": 12})
        >>> info.num_frames, len(open_shard(root, 3, verify=True))
        (24, 24)

    """
    object_id = _check_object_id(object_id)
    meta, n = _checked_meta(object_id, arrays, meta)
    final = shard_dir(root, object_id)
    final.parent.mkdir(parents=True, exist_ok=True)
    if final.exists() and not overwrite:
        raise FileExistsError(f"{final}: shard already exists (pass overwrite=True to replace it)")
    clean_stale_tmp(root, object_id)
    tmp = final.parent / f"{_TMP_PREFIX}{object_id:04d}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        sha, total = _write_files(tmp, arrays, meta)
        _fsync_dir(tmp)
        if final.exists():
            # os.replace cannot move a directory onto a non-empty one: move the old shard aside first.
            old = final.parent / f"{_OLD_PREFIX}{object_id:04d}-{os.getpid()}"
            if old.exists():
                shutil.rmtree(old)
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        _fsync_dir(final.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ShardInfo(object_id=object_id, path=final, num_frames=n, bytes=total, sha256=sha)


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
    meta = _read_json(meta_path, "shard metadata")
    _check_format(meta_path, meta, "shard metadata")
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
        shape, dtype, offset = _read_npy_header(fpath)
        if dtype != ARRAY_DTYPES[name]:
            raise ShardError(fpath, f"dtype is {dtype}, expected {ARRAY_DTYPES[name]}")
        try:
            n, s = _check_shape(name, shape, n, s, where="header")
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
            digest = _sha256_file(path / fname)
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
        if _SHARD_RE.match(entry.name) and entry.is_dir() and f"{int(entry.name):04d}" == entry.name:
            ids.append(int(entry.name))
    return sorted(ids)


def existing_shard_entry(root: str | os.PathLike, object_id: int, expect: Mapping[str, Any], *,
                         spec: Mapping[str, Any] | None = None) -> dict | None:
    """The manifest entry of a valid existing shard made with the same settings, or None.

    A resuming writer keeps such a shard: it is present, its checksums verify, every ``expect`` item
    equals its ``meta.json``'s (and ``spec``, when given, its spec). Otherwise (missing, corrupt or
    made otherwise: logged) it is to be written again.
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


def video_shard_arrays(pixels: np.ndarray, video_index: np.ndarray, segment_start: np.ndarray) -> dict[str, np.ndarray]:
    """A shard's arrays for action-free video (KTH, walkers): ``pixels`` ``[N, 3, S, S]``, the video of
    each frame in ``push_index``, ``segment_start``; no actions (``[N, 0]``), and zero poses, pusher
    positions and pusher masks."""
    n, s = len(pixels), pixels.shape[-1]
    return {
        "pixels": pixels, "action": np.zeros((n, 0), np.float32), "object_pose": np.zeros((n, 3), np.float32),
        "pusher_pos": np.zeros((n, 2), np.float32), "pusher_mask": np.zeros((n, 1, s, s), bool),
        "push_index": np.asarray(video_index, np.int32), "segment_start": np.asarray(segment_start, bool),
    }
