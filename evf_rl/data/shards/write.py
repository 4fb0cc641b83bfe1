"""Writing shards: one at a time (:func:`write_shard`), or staged and installed by a caller that commits
several at once (:func:`stage_shard`, :func:`install_shard`, :func:`restore_shard`: what
:func:`~evf_rl.data.shards.append.append_pushes` does); and removing what killed writers left behind
(:func:`clean_stale_tmp`). Dimensions: N frames, S = H = W the image size.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from evf_rl.data.shards.format import (
    ARRAY_NAMES,
    FORMAT_NAME,
    FORMAT_VERSION,
    META_NAME,
    OLD_PREFIX,
    SHARDS_SUBDIR,
    TMP_PATTERN,
    TMP_PREFIX,
    ShardError,
    ShardInfo,
    check_arrays,
    check_object_id,
    fsync_dir,
    read_json,
    shard_dir,
)
from evf_rl.data.shards.manifest import read_manifest
from evf_rl.utils.io import pid_alive

__all__ = ["StagedShard", "clean_stale_tmp", "install_shard", "restore_shard", "stage_shard", "video_shard_arrays",
           "write_shard"]

logger = logging.getLogger(__name__)


class _HashingWriter:
    """A write-only file wrapper that hashes what passes through (lets np.save hash in one pass)."""

    def __init__(self, f) -> None:
        self._f = f
        self.hash = hashlib.sha256()

    def write(self, data) -> int:
        mv = memoryview(data).cast("B")
        self.hash.update(mv)
        return self._f.write(mv)


def _checked_meta(object_id: int, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> tuple[dict, int]:
    """``meta`` checked against the arrays and completed (id, N, size, format); returns it and N."""
    meta = dict(meta)
    if "object_id" in meta and meta["object_id"] != object_id:
        raise ValueError(f"write_shard: meta['object_id']={meta['object_id']!r} but object_id={object_id}")
    image_size = meta.get("image_size")
    n, s = check_arrays(arrays, where="write_shard")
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


@dataclasses.dataclass(frozen=True)
class StagedShard:
    """A shard written completely into its temporary directory, not yet visible to readers.

    Attributes:
        info: what the shard will be once installed (``info.path`` is its final directory).
        tmp: the temporary directory ``shards/.tmp-<object_id:04d>-<pid>`` holding its files.
    """

    info: ShardInfo
    tmp: Path


def stage_shard(root: str | os.PathLike, object_id: int, arrays: Mapping[str, np.ndarray],
                meta: Mapping[str, Any]) -> StagedShard:
    """Checks a shard's arrays and metadata (as :func:`write_shard` does) and writes all its files,
    fsynced, into ``root/shards/.tmp-<object_id:04d>-<pid>``; :func:`install_shard` makes it visible.

    Args:
        root: the dataset directory (created if missing).
        object_id: catalogue index of the object.
        arrays: the shard's arrays (see :func:`write_shard`).
        meta: its metadata (see :func:`write_shard`).

    Returns:
        The :class:`StagedShard`; the caller removes ``staged.tmp`` if it does not install it.

    Raises:
        ValueError, TypeError: arrays or meta do not follow the contract.
    """
    object_id = check_object_id(object_id)
    meta, n = _checked_meta(object_id, arrays, meta)
    return _stage(root, object_id, arrays, meta, n)


def _stage(root: str | os.PathLike, object_id: int, arrays: Mapping[str, np.ndarray], meta: dict,
           n: int) -> StagedShard:
    final = shard_dir(root, object_id)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f"{TMP_PREFIX}{object_id:04d}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        sha, total = _write_files(tmp, arrays, meta)
        fsync_dir(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return StagedShard(ShardInfo(object_id=object_id, path=final, num_frames=n, bytes=total, sha256=sha), tmp)


def install_shard(staged: StagedShard, *, keep_old: bool = False) -> Path | None:
    """Renames a staged shard onto its final directory with :func:`os.replace`.

    An existing shard is first renamed aside to ``shards/.old-<object_id:04d>-<pid>`` (a directory
    cannot be replaced by another while it holds files); if the second rename fails it is put back.

    Args:
        staged: what :func:`stage_shard` returned.
        keep_old: keep the shard renamed aside, for a caller that commits a manifest next and
            calls :func:`restore_shard` if that fails; otherwise it is deleted at once.

    Returns:
        The renamed-aside directory with ``keep_old`` when a shard existed, else None.
    """
    final = staged.info.path
    old = None
    if final.exists():
        old = final.parent / f"{OLD_PREFIX}{staged.info.object_id:04d}-{os.getpid()}"
        if old.exists():
            shutil.rmtree(old)
        os.replace(final, old)
    try:
        os.replace(staged.tmp, final)
    except BaseException:
        if old is not None:
            os.replace(old, final)
        raise
    fsync_dir(final.parent)
    if old is not None and not keep_old:
        shutil.rmtree(old, ignore_errors=True)
        return None
    return old


def restore_shard(final: Path, old: Path | None) -> None:
    """Undoes :func:`install_shard` (``keep_old=True``): the installed shard goes, its predecessor returns.

    Args:
        final: the shard directory ``shards/<object_id:04d>`` (removed if present).
        old: the predecessor renamed aside by :func:`install_shard` (None: there was none).
    """
    trash = final.parent / f"{TMP_PREFIX}{final.name}-{os.getpid()}"  # a temporary name: cleaned if we die
    if final.exists():
        if trash.exists():
            shutil.rmtree(trash)
        os.replace(final, trash)
    if old is not None:
        os.replace(old, final)
    fsync_dir(final.parent)
    shutil.rmtree(trash, ignore_errors=True)


def clean_stale_tmp(root: str | os.PathLike, object_id: int | None = None) -> list[Path]:
    """Removes what writers that died left in ``root/shards``, and puts back what they had not committed.

    A ``.tmp-<id>-<pid>`` directory (a shard being written) of a process ``pid`` that no longer
    exists is removed. A ``.old-<id>-<pid>`` directory (a shard renamed aside by :func:`install_shard`)
    of such a process is renamed back onto its shard when the manifest records it and not the shard
    now in its place: its writer died after installing a replacement and before committing the
    manifest (:func:`~evf_rl.data.shards.append.append_pushes`); otherwise it is removed.
    Directories of live processes (other writers) are left alone.

    Args:
        root: the dataset directory.
        object_id: only clean this object's temporary directories (all objects if None).

    Returns:
        The directories removed or renamed back.
    """
    shards = Path(root) / SHARDS_SUBDIR
    removed: list[Path] = []
    if not shards.is_dir():
        return removed
    for entry in sorted(shards.iterdir()):
        m = TMP_PATTERN.match(entry.name)
        if m is None:
            continue
        oid, pid = int(m.group(1)), int(m.group(2))
        if (object_id is not None and oid != object_id) or (pid != os.getpid() and pid_alive(pid)):
            continue
        if entry.name.startswith(OLD_PREFIX) and _recorded_instead(root, oid, entry):
            restore_shard(shard_dir(root, oid), entry)
            logger.warning("put back %s: its writer died before committing the shard that replaced it", entry)
        else:
            shutil.rmtree(entry, ignore_errors=True)
            logger.info("removed stale temporary shard directory %s", entry)
        removed.append(entry)
    return removed


def _recorded_instead(root: str | os.PathLike, object_id: int, old: Path) -> bool:
    """Whether the manifest records the shard renamed aside to ``old``, not the one now in its place."""
    try:
        entry = read_manifest(root)["shards"].get(f"{object_id:04d}")
    except ShardError:
        return False
    recorded = entry.get("sha256") if isinstance(entry, Mapping) else None

    def checksums(path: Path) -> Any:
        try:
            return read_json(path / META_NAME, "shard metadata").get("sha256")
        except ShardError:
            return None

    return recorded is not None and checksums(old) == recorded and checksums(shard_dir(root, object_id)) != recorded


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
    renamed onto ``root/shards/<object_id:04d>`` with :func:`os.replace` (:func:`stage_shard`, then
    :func:`install_shard`). An exception anywhere before the rename removes the temporary directory
    and leaves any previous shard untouched.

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
        FileExistsError: the shard exists and ``overwrite`` is False.

    Examples:
        >>> import tempfile, numpy as np
        >>> from evf_rl.data.shards import open_shard, write_shard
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
    object_id = check_object_id(object_id)
    meta, n = _checked_meta(object_id, arrays, meta)
    final = shard_dir(root, object_id)
    if final.exists() and not overwrite:
        raise FileExistsError(f"{final}: shard already exists (pass overwrite=True to replace it)")
    clean_stale_tmp(root, object_id)
    staged = _stage(root, object_id, arrays, meta, n)
    try:
        install_shard(staged)
    finally:
        shutil.rmtree(staged.tmp, ignore_errors=True)  # gone after a successful install
    return staged.info


def video_shard_arrays(pixels: np.ndarray, video_index: np.ndarray, segment_start: np.ndarray) -> dict[str, np.ndarray]:
    """A shard's arrays for action-free video (KTH, walkers).

    Args:
        pixels: uint8 ``[N, 3, S, S]``.
        video_index: ``[N]`` the video of each frame (stored as ``push_index``).
        segment_start: bool ``[N]``, True at each video's first frame.

    Returns:
        The arrays of :data:`~evf_rl.data.shards.format.ARRAY_NAMES`: no actions (``[N, 0]``), and zero
        poses, pusher positions and pusher masks.
    """
    n, s = len(pixels), pixels.shape[-1]
    return {
        "pixels": pixels, "action": np.zeros((n, 0), np.float32), "object_pose": np.zeros((n, 3), np.float32),
        "pusher_pos": np.zeros((n, 2), np.float32), "pusher_mask": np.zeros((n, 1, s, s), bool),
        "push_index": np.asarray(video_index, np.int32), "segment_start": np.asarray(segment_start, bool),
    }
