"""The shard format's names, dtypes and per-frame shapes, its error and records, and the low-level
checks every reader and writer of :mod:`evf_rl.data.shards` shares.

Dimensions: N frames of one object, S = H = W the image size, A the action size.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = [
    "ARRAY_DTYPES", "ARRAY_NAMES", "FORMAT_NAME", "FORMAT_VERSION", "FRAME_SHAPES", "MANIFEST_NAME", "META_NAME",
    "OLD_PREFIX", "SHARDS_SUBDIR", "SHARD_FILES", "SHARD_PATTERN", "TMP_PATTERN", "TMP_PREFIX", "Shard", "ShardError",
    "ShardInfo", "check_arrays", "check_format", "check_object_id", "check_shape", "fsync_dir", "read_json", "read_npy_header",
    "sha256_file", "shard_dir",
]

FORMAT_NAME = "evf-rl-shards"
FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
META_NAME = "meta.json"
SHARDS_SUBDIR = "shards"
#: A shard being written: ``shards/.tmp-<object_id:04d>-<pid>``.
TMP_PREFIX = ".tmp-"
#: A shard moved aside while its replacement goes in: ``shards/.old-<object_id:04d>-<pid>``.
OLD_PREFIX = ".old-"
#: Matches the temporary directory names, groups (object id, pid).
TMP_PATTERN = re.compile(r"^\.(?:tmp|old)-(\d+)-(\d+)$")
#: Matches a finished shard's directory name (``<object_id:04d>``).
SHARD_PATTERN = re.compile(r"^\d{4,}$")
_CHUNK = 1 << 22  # 4 MiB: hashing granularity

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

#: Per-frame shape of each array; ``"S"`` is the image size (H == W), checked to agree across arrays; ``"A"``
#: the action size, free per shard (4 for the pushing benchmark, 0 for action-free video like KTH).
FRAME_SHAPES: dict[str, tuple[int | str, ...]] = {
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
    """What a shard writer wrote: enough to fill the shard's manifest entry.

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


def shard_dir(root: str | os.PathLike, object_id: int) -> Path:
    """The directory of object ``object_id``'s shard: ``root/shards/<object_id:04d>``."""
    return Path(root) / SHARDS_SUBDIR / f"{check_object_id(object_id):04d}"


def check_object_id(object_id: Any) -> int:
    """``object_id`` as an int, refused (ValueError) unless it is a non-negative int."""
    if isinstance(object_id, bool) or not isinstance(object_id, (int, np.integer)) or object_id < 0:
        raise ValueError(f"object_id must be a non-negative int, got {object_id!r}")
    return int(object_id)


def check_shape(name: str, shape: tuple[int, ...], n: int | None, s: int | None, *,
                where: str) -> tuple[int, int | None]:
    """Checks array ``name``'s ``shape`` against :data:`FRAME_SHAPES`, the frame count ``n`` and the
    image size ``s`` of the arrays checked before it (None: not known yet).

    Returns:
        ``(N, S)``: this array's frame count and the image size (still None if no array so far has one).

    Raises:
        ValueError: the shape breaks the contract; the message starts with ``where``.
    """
    expected = FRAME_SHAPES[name]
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


def check_arrays(arrays: Mapping[str, np.ndarray], *, where: str) -> tuple[int, int]:
    """Checks the names, dtypes and shapes of a shard's arrays (no implicit conversion).

    Args:
        arrays: ``{name: array}``, exactly the names of :data:`ARRAY_NAMES`.
        where: what is checking, the start of every message (e.g. ``"write_shard"``).

    Returns:
        ``(N, S)``: the frame count (>= 1) and the image size.

    Raises:
        ValueError, TypeError: a name is missing or unexpected, a dtype or a shape is wrong, N = 0.
    """
    missing = [n for n in ARRAY_NAMES if n not in arrays]
    extra = [n for n in arrays if n not in ARRAY_DTYPES]
    if missing or extra:
        raise ValueError(f"{where}: arrays must have exactly the keys {list(ARRAY_NAMES)}; "
                         f"missing {missing}, unexpected {extra}")
    n: int | None = None
    s: int | None = None
    for name in ARRAY_NAMES:
        arr = arrays[name]
        if not isinstance(arr, np.ndarray):
            raise TypeError(f"{where}: {name!r} must be a numpy array, got {type(arr).__name__}")
        if arr.dtype != ARRAY_DTYPES[name]:
            raise TypeError(f"{where}: {name!r} must have dtype {ARRAY_DTYPES[name]}, got {arr.dtype} "
                            f"(convert explicitly, e.g. arr.astype(np.{ARRAY_DTYPES[name].name}))")
        n, s = check_shape(name, tuple(arr.shape), n, s, where=where)
    assert n is not None and s is not None
    if n < 1:
        raise ValueError(f"{where}: a shard needs at least one frame, got N=0")
    return n, s


def fsync_dir(path: Path) -> None:
    """fsyncs a directory (a rename inside it is then durable); a no-op where directories cannot be opened."""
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


def read_npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype, int]:
    """``(shape, dtype, data offset)`` of a ``.npy`` file, reading only its header.

    Raises:
        ShardError: the file is missing, no ``.npy`` file, Fortran-ordered or of an object dtype.
    """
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


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file, read in 4 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def read_json(path: Path, what: str) -> dict:
    """The JSON object in ``path`` (``what`` names the file in errors).

    Raises:
        ShardError: the file is missing, unreadable, not JSON or not a JSON object.
    """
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


def check_format(path: Path, data: Mapping[str, Any], what: str) -> None:
    """Checks ``data["format"]`` / ``data["format_version"]`` (a manifest or a ``meta.json``).

    Raises:
        ShardError: another format, a version that is not an int, newer than supported, or < 1.
    """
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
