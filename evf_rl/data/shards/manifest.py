"""The dataset manifest (``DIR/manifest.json``): reading it with its format checks, writing it atomically,
a cheap stamp of its version, and the settings two datasets must share to be merged or completed."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

from evf_rl.data.shards.format import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_NAME,
    TMP_PREFIX,
    ShardError,
    check_format,
    fsync_dir,
    read_json,
)
from evf_rl.utils.io import pid_alive

__all__ = ["COMPAT_KEYS", "SIMULATOR_PACKAGES", "dataset_versions", "manifest_clashes", "manifest_stamp",
           "read_manifest", "write_manifest"]


def read_manifest(root: str | os.PathLike) -> dict:
    """Reads ``root/manifest.json`` and checks its format name and version.

    Raises:
        ShardError: the manifest is missing, not JSON, of another format or a newer version.
    """
    path = Path(root) / MANIFEST_NAME
    manifest = read_json(path, "manifest")
    check_format(path, manifest, "manifest")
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
    for stale in root.glob(f"{TMP_PREFIX}{MANIFEST_NAME}-*"):  # left by a killed writer
        pid = stale.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not pid_alive(int(pid)):
            stale.unlink(missing_ok=True)
    final = root / MANIFEST_NAME
    tmp = root / f"{TMP_PREFIX}{MANIFEST_NAME}-{os.getpid()}"
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(root)
    return final


def manifest_stamp(root: str | os.PathLike) -> tuple[int, int, int] | None:
    """A cheap version stamp of ``root/manifest.json`` (one ``os.stat``).

    :func:`write_manifest` replaces the file (a new inode), so a changed stamp means a new manifest;
    readers compare stamps to notice that a dataset grew (:meth:`evf_rl.data.EpisodicDataset.refresh`).

    Args:
        root: the dataset directory.

    Returns:
        ``(inode, mtime_ns, size)``, or None if there is no manifest.
    """
    try:
        st = os.stat(Path(root) / MANIFEST_NAME)
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


# ------------------------------------------------------------------------------------ compatibility

# the settings that make a dataset: a rerun or a merge with another value is refused
COMPAT_KEYS = ("catalogue", "split", "seed", "image_size", "frames_per_push", "pushes_per_object", "paired_twins")
# what a manifest or shard written before a setting existed means by its absence
_DEFAULTS = {"paired_twins": 0}
# the packages whose release changes the simulated data (the same seed gives other pushes, e.g. mujoco 4.1.0
# against 4.2.0): recorded in every manifest, and a dataset is never completed or merged across them
SIMULATOR_PACKAGES = ("mujoco", "dm_control")


def manifest_clashes(a: dict, b: dict) -> dict[str, tuple[Any, Any]]:
    """``{key: (a's, b's)}`` for the settings of :data:`COMPAT_KEYS` in which two manifests differ,
    and for the simulator's versions (:data:`SIMULATOR_PACKAGES`) where both manifests record them: another
    MuJoCo release simulates the same command's pushes differently, so its shards are other data."""
    values = {k: (a.get(k, _DEFAULTS.get(k)), b.get(k, _DEFAULTS.get(k))) for k in COMPAT_KEYS}
    va, vb = a.get("versions", {}), b.get("versions", {})
    for name in SIMULATOR_PACKAGES:
        if va.get(name, "unknown") != "unknown" and vb.get(name, "unknown") != "unknown":
            values[f"versions.{name}"] = (va[name], vb[name])
    return {k: v for k, v in values.items() if v[0] != v[1]}


def dataset_versions() -> dict[str, str]:
    """The releases a dataset is generated with (recorded in its manifest under ``"versions"``)."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    import mujoco
    import numpy as np

    import evf_rl

    try:
        dm_control = version("dm-control")  # the module has no __version__
    except PackageNotFoundError:
        dm_control = "unknown"
    return {"evf_rl": evf_rl.__version__, "mujoco": mujoco.__version__, "dm_control": dm_control,
            "numpy": np.__version__, "python": platform.python_version()}
