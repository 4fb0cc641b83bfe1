"""The shard format's names, dtypes and shapes, its errors and records, and the low-level checks."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import re
import shutil
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from evf_rl.utils.io import pid_alive

logger = logging.getLogger(__name__)

FORMAT_NAME = "evf-rl-shards"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
META_NAME = "meta.json"
SHARDS_SUBDIR = "shards"
_TMP_PREFIX = ".tmp-"
_OLD_PREFIX = ".old-"
_TMP_RE = re.compile(r"^\.(?:tmp|old)-(\d+)-(\d+)$")
_SHARD_RE = re.compile(r"^\d{4,}$")
_CHUNK = 1 << 22  # 4 MiB: hashing / writing granularity

#: Array name -> dtype stored on disk.
ARRAY_DTYPES: dict[str, np.dtype] = {
    "pixels": np.dtype(np.uint8),
    "action": np.dtype(np.float32),
    "object_pose": np.dtype(np.float32),
    "pusher_pos": np.dtype(np.float32),
    "pusher_mask": np.dtype(np.bool_),
    "push_index": np.dtype(np.int32),
    "segment_start": np.dtype(np.bool_),
}
#: Array names, in file order.
ARRAY_NAMES: tuple[str, ...] = tuple(ARRAY_DTYPES)
#: Every file of a shard directory.
SHARD_FILES: tuple[str, ...] = tuple(f"{name}.npy" for name in ARRAY_NAMES) + (META_NAME,)

# Per-frame shape of each array; "S" is the image size (H == W), checked to agree across arrays; "A"
# the action size, free per shard (4 for the pushing benchmark, 0 for action-free video like KTH).
_FRAME_SHAPES: dict[str, tuple[int | str, ...]] = {
    "pixels": (3, "S", "S"),
    "action": ("A",),
    "object_pose": (3,),
    "pusher_pos": (2,),
    "pusher_mask": (1, "S", "S"),
    "push_index": (),
    "segment_start": (),
}


class ShardError(RuntimeError):
    """A shard or manifest file is missing, truncated, corrupt or does not follow the format.

    The message starts with the offending path; the path is also available as :attr:`path`.
    """

    def __init__(self, path: str | os.PathLike, message: str) -> None:
        self.path = Path(path)
        super().__init__(f"{self.path}: {message}")


@dataclasses.dataclass(frozen=True)
class ShardInfo:
    """What :func:`write_shard` wrote: enough to fill the shard's manifest entry.

    Attributes:
        object_id: catalogue index of the object.
        path: the shard directory.
        num_frames: N.
        bytes: total size of the shard's files (``.npy`` files and ``meta.json``).
        sha256: ``{file name: hex digest}`` of every ``.npy`` file.
    """

    object_id: int
    path: Path
    num_frames: int
    bytes: int
    sha256: dict[str, str]

    def manifest_entry(self) -> dict[str, Any]:
        """The manifest's ``shards["<object_id:04d>"]`` entry for this shard."""
        return {
            "object_id": self.object_id,
            "num_frames": self.num_frames,
            "bytes": self.bytes,
            "sha256": dict(self.sha256),
        }


@dataclasses.dataclass
class Shard:
    """One object's frames, memory-mapped.

    Attributes:
        object_id: catalogue index of the object.
        spec: the object's spec as the plain dict stored in ``meta.json`` (build an ``ObjectSpec``
            with ``ObjectSpec.from_dict(shard.spec)`` if needed).
        arrays: ``{name: np.memmap}`` for every name of :data:`ARRAY_NAMES`.
        meta: the whole ``meta.json``.
        path: the shard directory.
    """

    object_id: int
    spec: dict
    arrays: dict[str, np.ndarray]
    meta: dict
    path: Path

    def __len__(self) -> int:
        return int(self.arrays["pixels"].shape[0])

    @property
    def image_size(self) -> int:
        """H (== W) of the stored frames."""
        return int(self.arrays["pixels"].shape[-1])

    @property
    def split(self) -> str | None:
        """``meta["split"]`` ("seen" / "unseen") or None if the writer did not record it."""
        return self.meta.get("split")


# --------------------------------------------------------------------------------------------- paths


def shard_dir(root: str | os.PathLike, object_id: int) -> Path:
    """The directory of object ``object_id``'s shard: ``root/shards/<object_id:04d>``."""
    return Path(root) / SHARDS_SUBDIR / f"{_check_object_id(object_id):04d}"


def _check_object_id(object_id: Any) -> int:
    if isinstance(object_id, bool) or not isinstance(object_id, (int, np.integer)) or object_id < 0:
        raise ValueError(f"object_id must be a non-negative int, got {object_id!r}")
    return int(object_id)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # some filesystems / platforms cannot open directories
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def clean_stale_tmp(root: str | os.PathLike, object_id: int | None = None) -> list[Path]:
    """Remove temporary shard directories left behind by writers that died.

    A directory ``shards/.tmp-<id>-<pid>`` (or ``.old-<id>-<pid>``) is removed when process ``pid``
    no longer exists. Directories of live processes (other writers) are left alone.

    Args:
        root: the dataset directory.
        object_id: only clean this object's temporary directories (all objects if None).

    Returns:
        The removed directories.
    """
    shards = Path(root) / SHARDS_SUBDIR
    removed: list[Path] = []
    if not shards.is_dir():
        return removed
    for entry in shards.iterdir():
        m = _TMP_RE.match(entry.name)
        if m is None:
            continue
        oid, pid = int(m.group(1)), int(m.group(2))
        if object_id is not None and oid != object_id:
            continue
        if pid != os.getpid() and pid_alive(pid):
            continue
        shutil.rmtree(entry, ignore_errors=True)
        logger.info("removed stale temporary shard directory %s", entry)
        removed.append(entry)
    return removed


def _read_npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype, int]:
    """(shape, dtype, data offset) of a .npy file, reading only its header."""
    try:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            else:
                raise ValueError(f"unsupported .npy format version {version}")
            offset = f.tell()
    except FileNotFoundError:
        raise ShardError(path, "file is missing") from None
    except (ValueError, OSError, SyntaxError, EOFError) as err:
        raise ShardError(path, f"not a valid .npy file ({err})") from err
    if fortran:
        raise ShardError(path, "array is stored in Fortran order; expected C order")
    if dtype.hasobject:
        raise ShardError(path, f"object dtype {dtype} is not allowed")
    return tuple(int(d) for d in shape), dtype, offset


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _read_json(path: Path, what: str) -> dict:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ShardError(path, f"{what} is missing") from None
    except OSError as err:
        raise ShardError(path, f"cannot read {what} ({err})") from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ShardError(path, f"{what} is not valid JSON ({err})") from err
    if not isinstance(data, dict):
        raise ShardError(path, f"{what} must hold a JSON object, got {type(data).__name__}")
    return data


def _check_format(path: Path, data: Mapping[str, Any], what: str) -> None:
    fmt, version = data.get("format"), data.get("format_version")
    if fmt != FORMAT_NAME:
        raise ShardError(path, f"{what} has format {fmt!r}, expected {FORMAT_NAME!r}")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ShardError(path, f"{what} has format_version {version!r}, expected an int")
    if version > FORMAT_VERSION:
        raise ShardError(
            path, f"{what} has format_version {version}, newer than the supported {FORMAT_VERSION}; upgrade evf-rl"
        )
    if version < 1:
        raise ShardError(path, f"{what} has invalid format_version {version}")


