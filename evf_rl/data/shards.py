"""On-disk shard format of the pushing dataset: one directory of ``.npy`` files per object.

A dataset directory ``DIR`` holds::

    DIR/manifest.json                 dataset-level metadata and one entry per finished shard
    DIR/shards/<object_id:04d>/       one directory per object, written atomically
        pixels.npy        uint8   [N, 3, H, W]
        action.npy        float32 [N, 4]      action[t] moves frame t to frame t+1
        object_pose.npy   float32 [N, 3]      (x, y, yaw), metres / radians
        pusher_pos.npy    float32 [N, 2]      metres
        pusher_mask.npy   bool    [N, 1, H, W]
        push_index.npy    int32   [N]         which push each frame belongs to
        segment_start.npy bool    [N]         True at frame 0 and wherever the object was re-centred
        meta.json         {"object_id", "spec", "split", "num_pushes", "frames_per_push", "image_size",
                           "seed", "num_frames", "format", "format_version", "sha256": {file: hex}}

Dimensions: N frames of one object (pushes stitched one after another), H = W image size.

Reliability: a shard is written into a sibling temporary directory
``shards/.tmp-<object_id:04d>-<pid>``, every file is fsynced, and the directory is moved onto its final
name with :func:`os.replace`, so a reader sees either a complete shard or none. Readers ignore
temporary directories; writers remove the ones left behind by dead processes. Every ``.npy`` file's
SHA-256 is recorded in ``meta.json`` (and, through :class:`ShardInfo`, in the manifest). Opening a
shard checks that every file is present, that the ``.npy`` headers carry the expected dtypes and
shapes and agree on N, and that each file's size matches its header (a truncated file is caught
without reading it); ``verify=True`` also recomputes the checksums. Every problem raises
:class:`ShardError` whose message starts with the offending path.

Arrays are returned memory-mapped (``np.load(mmap_mode="r")``): nothing is read into RAM until a
caller indexes it.

Reference: paper §4 (Omnipush: stitched pushes of one object, 12 frames per push).
"""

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

from evf_rl._atomic import pid_alive

__all__ = [
    "ARRAY_DTYPES",
    "ARRAY_NAMES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "META_NAME",
    "SHARD_FILES",
    "Shard",
    "ShardError",
    "ShardInfo",
    "clean_stale_tmp",
    "list_shards",
    "open_shard",
    "read_manifest",
    "shard_dir",
    "validate_dataset",
    "write_manifest",
    "write_shard",
]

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

# Per-frame shape of each array; "S" is the image size (H == W), checked to agree across arrays.
_FRAME_SHAPES: dict[str, tuple[int | str, ...]] = {
    "pixels": (3, "S", "S"),
    "action": (4,),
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
    pretty = "[" + ", ".join(["N"] + [str(d) if isinstance(d, int) else next(names) for d in expected]) + "]"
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


# --------------------------------------------------------------------------------------------- reading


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


# --------------------------------------------------------------------------------------------- manifest


def read_manifest(root: str | os.PathLike) -> dict:
    """Reads ``root/manifest.json`` and checks its format name and version.

    Raises:
        ShardError: the manifest is missing, not JSON, of another format or a newer version.
    """
    path = Path(root) / MANIFEST_NAME
    manifest = _read_json(path, "manifest")
    _check_format(path, manifest, "manifest")
    shards = manifest.get("shards", {})
    if not isinstance(shards, dict):
        raise ShardError(path, f"'shards' must be a dict keyed by '<object_id:04d>', got {type(shards).__name__}")
    return manifest


def write_manifest(root: str | os.PathLike, manifest: Mapping[str, Any]) -> Path:
    """Writes ``root/manifest.json`` atomically (temporary file, fsync, :func:`os.replace`).

    ``format`` and ``format_version`` are filled in when absent and must be this format's otherwise.

    Args:
        root: the dataset directory (created if missing).
        manifest: JSON-serialisable dict; by contract ``catalogue``, ``split``, ``seed``,
            ``image_size``, ``frames_per_push``, ``pushes_per_object``, ``versions`` and ``shards``
            (``{"<object_id:04d>": ShardInfo.manifest_entry()}``).

    Returns:
        The manifest's path.

    Examples:
        >>> import tempfile
        >>> root = tempfile.mkdtemp()
        >>> _ = write_manifest(root, {"catalogue": "omnipush-sim", "shards": {}})
        >>> read_manifest(root)["format_version"]
        1
    """
    root = Path(root)
    data = dict(manifest)
    if data.setdefault("format", FORMAT_NAME) != FORMAT_NAME:
        raise ValueError(f"write_manifest: 'format' must be {FORMAT_NAME!r}, got {data['format']!r}")
    if data.setdefault("format_version", FORMAT_VERSION) != FORMAT_VERSION:
        raise ValueError(f"write_manifest: 'format_version' must be {FORMAT_VERSION}, got {data['format_version']!r}")
    data.setdefault("shards", {})
    try:
        text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n"
    except (TypeError, ValueError) as err:
        raise TypeError(f"write_manifest: manifest must be JSON-serialisable: {err}") from err
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(f"{_TMP_PREFIX}{MANIFEST_NAME}-*"):  # left by a killed writer
        pid = stale.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not pid_alive(int(pid)):
            stale.unlink(missing_ok=True)
    final = root / MANIFEST_NAME
    tmp = root / f"{_TMP_PREFIX}{MANIFEST_NAME}-{os.getpid()}"
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(root)
    return final


# --------------------------------------------------------------------------------------------- validation


def validate_dataset(root: str | os.PathLike, *, verify: bool = True, strict: bool = False) -> list[str]:
    """Checks a whole dataset directory: manifest, every shard, and that they agree.

    Args:
        root: the dataset directory.
        verify: recompute every checksum (reads every byte).
        strict: raise a :class:`ShardError` listing every problem instead of returning them.

    Returns:
        A list of problems, each a message starting with the offending path; empty if all is well.

    Raises:
        ShardError: ``strict=True`` and a problem was found.
    """
    problems: list[str] = []
    root = Path(root)
    try:
        manifest = read_manifest(root)
    except ShardError as err:
        problems.append(str(err))
        manifest = None
    on_disk = set(list_shards(root))
    listed: dict[int, Mapping] = {}
    if manifest is not None:
        for key, entry in manifest.get("shards", {}).items():
            if not isinstance(entry, Mapping) or not _SHARD_RE.match(str(key)):
                problems.append(f"{root / MANIFEST_NAME}: malformed shard entry {key!r}")
                continue
            listed[int(key)] = entry
    for oid in sorted(on_disk | set(listed)):
        try:
            shard = open_shard(root, oid, verify=verify)
        except ShardError as err:
            problems.append(str(err))
            continue
        if manifest is None:
            continue
        if oid not in listed:
            problems.append(f"{shard.path}: shard is not listed in {root / MANIFEST_NAME}")
            continue
        entry = listed[oid]
        if entry.get("num_frames") not in (None, len(shard)):
            problems.append(f"{root / MANIFEST_NAME}: shard {oid:04d} num_frames {entry.get('num_frames')} != {len(shard)}")
        if entry.get("sha256") not in (None, shard.meta["sha256"]):
            problems.append(f"{root / MANIFEST_NAME}: shard {oid:04d} checksums differ from {shard.path / META_NAME}")
    if strict and problems:
        raise ShardError(root, f"{len(problems)} problem(s):\n" + "\n".join(problems))
    return problems
