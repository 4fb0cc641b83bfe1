"""Adding pushes to a dataset as one transaction: each object's new pushes appended to its shard (or a
new shard for a new object), every shard staged and installed, then the manifest, written last,
commits them all.

Dimensions: N frames, P pushes, F frames per push, S = H = W the image size, A the action size.
"""

from __future__ import annotations

import copy
import dataclasses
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
    MANIFEST_NAME,
    META_NAME,
    Shard,
    ShardError,
    check_arrays,
    check_object_id,
    shard_dir,
)
from evf_rl.data.shards.manifest import SIMULATOR_PACKAGES, read_manifest, write_manifest
from evf_rl.data.shards.read import open_shard
from evf_rl.data.shards.write import StagedShard, clean_stale_tmp, install_shard, restore_shard, stage_shard
from evf_rl.utils.io import directory_lock

__all__ = ["NewPushes", "append_pushes"]

logger = logging.getLogger(__name__)

# manifest settings that new pushes must share with the dataset they join
_SHARED_SETTINGS = ("catalogue", "image_size", "frames_per_push")
# meta.json items a shard writer derives from the arrays (recomputed for the grown shard)
_DERIVED_META = ("object_id", "num_frames", "image_size", "format", "format_version", "sha256")


@dataclasses.dataclass(frozen=True)
class NewPushes:
    """One object's pushes to add to a dataset.

    Attributes:
        arrays: the shard arrays of the new pushes (:data:`~evf_rl.data.shards.format.ARRAY_NAMES`,
            their dtypes, N = P x F frames); ``push_index`` numbers them 0..P-1 (shifted past the
            shard's own when appended) and ``segment_start`` is True at frame 0 (appended pushes
            start a segment: they never continue the shard's last push).
        spec: the object's spec dict (``ObjectSpec.to_dict()``): needed for a new shard; for an
            existing one, when given, it must equal the shard's.
        split: ``"seen"`` / ``"unseen"``, needed for a new shard (an existing one keeps its own).
    """

    arrays: Mapping[str, np.ndarray]
    spec: Mapping[str, Any] | None = None
    split: str | None = None


def append_pushes(root: str | os.PathLike, pushes: Mapping[int, NewPushes], *, frames_per_push: int,
                  settings: Mapping[str, Any] | None = None, seed: int | None = None,
                  purpose: str = "evf_rl.data.append_pushes", wait_s: float = 60.0) -> dict:
    """Appends each object's new pushes to its shard (a new shard for a new object), atomically.

    Under ``root``'s directory lock (:func:`evf_rl.utils.io.directory_lock`): what a writer that died
    left uncommitted is put back first (:func:`~evf_rl.data.shards.write.clean_stale_tmp`); each
    grown shard is written whole (the shard's frames, then the new ones; its checksums verified
    first) into a temporary directory; all are installed; the manifest, written last, commits them.
    An exception before the manifest is replaced puts every previous shard back: the dataset stays
    the previous one, shards and manifest. A process killed between the first install and the
    manifest's replacement (a few renames) leaves the previous shards renamed aside, and the next
    writer of ``root`` puts them back. The base of an append is the shard the manifest lists: a
    shard directory the manifest does not list (left by a writer that died) is replaced.

    Rewriting a shard whole costs its size in reads and writes; the price of atomicity with the
    fixed shard layout.

    Args:
        root: the dataset directory (created, with a new manifest, if it holds none).
        pushes: ``{object_id: NewPushes}``.
        frames_per_push: F of every shard (checked against the manifest and the shards).
        settings: manifest items of the new pushes' data (e.g. ``catalogue``, ``versions``): they
            start a new manifest and must agree with an existing one's (``catalogue``, ``image_size``
            and ``frames_per_push``, and the releases of the simulator packages).
        seed: recorded as the seed of new shards (and of a new manifest).
        purpose: what is writing, for the lock's message.
        wait_s: how long to wait for another writer of ``root``.

    Returns:
        The committed manifest.

    Raises:
        ValueError: no pushes, pushes that are no whole pushes of F frames, a new object without a
            spec or split, or data that differ from the dataset's (settings, spec, sizes).
        TypeError: arrays of the wrong dtype.
        ShardError: an existing shard is corrupt or differs from the manifest's record of it.
        FileExistsError: another writer holds ``root``'s lock past ``wait_s``.
    """
    root = Path(root)
    if not pushes:
        raise ValueError("append_pushes: no pushes to add")
    sizes = {oid: _checked_pushes(oid, new, frames_per_push) for oid, new in pushes.items()}
    if len({s for _, s in sizes.values()}) != 1:
        raise ValueError(f"append_pushes: the new pushes have different image sizes {sizes}")
    settings = {**(settings or {}), "frames_per_push": frames_per_push,
                "image_size": next(iter(sizes.values()))[1]}
    with directory_lock(root, purpose=purpose, wait_s=wait_s):
        clean_stale_tmp(root)
        manifest = _dataset_manifest(root, settings, seed)
        staged: list[StagedShard] = []
        counts: dict[int, int] = {}
        try:
            for oid in sorted(pushes):
                arrays, meta = _grown_shard(root, manifest, check_object_id(oid), pushes[oid], seed)
                counts[oid] = meta["num_pushes"]
                staged.append(stage_shard(root, oid, arrays, meta))
            return _commit(root, manifest, staged, counts)
        finally:
            for s in staged:  # installed ones are gone already
                shutil.rmtree(s.tmp, ignore_errors=True)


def _checked_pushes(object_id: int, new: NewPushes, frames_per_push: int) -> tuple[int, int]:
    """``(P, S)`` of one object's new pushes, after checking their arrays."""
    where = f"append_pushes: object {object_id}"
    if not isinstance(new, NewPushes):
        raise TypeError(f"{where}: expected NewPushes, got {type(new).__name__}")
    n, s = check_arrays(new.arrays, where=where)
    if frames_per_push < 1 or n % frames_per_push:
        raise ValueError(f"{where}: {n} frames are no whole pushes of frames_per_push={frames_per_push}")
    if not bool(new.arrays["segment_start"][0]):
        raise ValueError(f"{where}: 'segment_start'[0] must be True (new pushes start a segment)")
    return n // frames_per_push, s


def _dataset_manifest(root: Path, settings: dict[str, Any], seed: int | None) -> dict:
    """``root``'s manifest, checked against the new pushes' settings, or a new one."""
    if not (root / MANIFEST_NAME).exists():
        return {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "split": "all", "seed": seed,
                "pushes_per_object": None, **settings, "shards": {}, "object_ids": []}
    manifest = read_manifest(root)
    clash = {k: (manifest[k], settings[k]) for k in _SHARED_SETTINGS
             if manifest.get(k) is not None and settings.get(k) is not None and manifest[k] != settings[k]}
    have, new = manifest.get("versions", {}), settings.get("versions", {})
    clash.update({f"versions.{p}": (have[p], new[p]) for p in SIMULATOR_PACKAGES
                  if have.get(p, "unknown") != "unknown" and new.get(p, "unknown") not in ("unknown", have[p])})
    if clash:
        raise ValueError(f"append_pushes: {root} holds data made otherwise than the new pushes "
                         f"(key: (dataset's, new pushes')) {clash}")
    for key, value in settings.items():
        if manifest.get(key) is None:
            manifest[key] = value
    return manifest


def _grown_shard(root: Path, manifest: dict, object_id: int, new: NewPushes,
                 seed: int | None) -> tuple[dict[str, np.ndarray], dict]:
    """Arrays and ``meta.json`` of the object's shard with the new pushes after its listed ones."""
    f, s = manifest["frames_per_push"], manifest["image_size"]
    p = len(new.arrays["pixels"]) // f
    entry = manifest["shards"].get(f"{object_id:04d}")
    if entry is None:
        if shard_dir(root, object_id).exists():
            logger.warning("replacing %s: the manifest does not list it (left by a writer that died)",
                           shard_dir(root, object_id))
        if new.spec is None or new.split not in ("seen", "unseen"):
            raise ValueError(f"append_pushes: object {object_id} has no shard in {root}, so its pushes need a "
                             f"spec and a split 'seen'/'unseen'; got spec={'given' if new.spec else None}, "
                             f"split={new.split!r}")
        arrays = dict(new.arrays)
        meta = {"spec": dict(new.spec), "split": new.split, "num_pushes": p, "frames_per_push": f,
                "image_size": s, "seed": seed}
    else:
        shard = open_shard(root, object_id, verify=True)
        if entry.get("sha256") != shard.meta["sha256"]:
            raise ShardError(shard.path / META_NAME, f"checksums differ from {root / MANIFEST_NAME}'s record of "
                                                     f"the shard; run validate_dataset")
        _check_compatible(shard, new, f)
        offset = int(np.max(shard.arrays["push_index"])) + 1
        added = dict(new.arrays, push_index=(new.arrays["push_index"] + offset).astype(np.int32))
        arrays = {name: np.concatenate([np.asarray(shard.arrays[name]), added[name]]) for name in ARRAY_NAMES}
        meta = {k: v for k, v in shard.meta.items() if k not in _DERIVED_META}
        meta["num_pushes"] = shard.meta["num_pushes"] + p
    meta["num_recentres"] = int(arrays["segment_start"].sum()) - 1
    return arrays, meta


def _check_compatible(shard: Shard, new: NewPushes, frames_per_push: int) -> None:
    """Refuses new pushes that cannot continue ``shard`` (its pushes, sizes or spec differ)."""
    where = f"append_pushes: object {shard.object_id}"
    fpp, pushes = shard.meta.get("frames_per_push"), shard.meta.get("num_pushes")
    if fpp != frames_per_push or not isinstance(pushes, int) or pushes * fpp != len(shard):
        raise ValueError(f"{where}: its shard {shard.path} holds {len(shard)} frames as num_pushes={pushes!r} x "
                         f"frames_per_push={fpp!r}; the new pushes have {frames_per_push} frames each")
    a_old, a_new = shard.arrays["action"].shape[-1], new.arrays["action"].shape[-1]
    if a_old != a_new or shard.image_size != new.arrays["pixels"].shape[-1]:
        raise ValueError(f"{where}: its shard has {shard.image_size}px frames and {a_old}-d actions, the new "
                         f"pushes {new.arrays['pixels'].shape[-1]}px and {a_new}-d")
    if new.spec is not None and dict(new.spec) != shard.spec:
        keys = sorted(k for k in set(shard.spec) | set(new.spec) if shard.spec.get(k) != new.spec.get(k))
        raise ValueError(f"{where}: its shard {shard.path} was made with another spec (differing keys {keys})")


def _commit(root: Path, manifest: dict, staged: list[StagedShard], counts: dict[int, int]) -> dict:
    """Installs the staged shards and writes the manifest; puts every previous shard back on failure."""
    manifest = copy.deepcopy(manifest)
    untouched = set(manifest["shards"]) - {f"{oid:04d}" for oid in counts}
    installed: list[tuple[StagedShard, Path | None]] = []
    try:
        for s in staged:
            installed.append((s, install_shard(s, keep_old=True)))
            manifest["shards"][f"{s.info.object_id:04d}"] = s.info.manifest_entry()
        manifest["object_ids"] = sorted(set(manifest.get("object_ids", [])) | {int(k) for k in manifest["shards"]})
        # kept while every shard it lists has that many pushes (the generator's promise), else None
        common = manifest.get("pushes_per_object") if untouched else next(iter(counts.values()))
        manifest["pushes_per_object"] = common if all(c == common for c in counts.values()) else None
        write_manifest(root, manifest)  # the commit
    except BaseException:
        for s, old in reversed(installed):
            restore_shard(s.info.path, old)
        raise
    for _, old in installed:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    return manifest
