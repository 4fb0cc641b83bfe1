"""Checking a whole dataset directory: every shard against the manifest, checksums optionally."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Mapping

from evf_rl.data.shards.format import MANIFEST_NAME, META_NAME, SHARD_PATTERN, ShardError
from evf_rl.data.shards.manifest import read_manifest
from evf_rl.data.shards.read import list_shards, open_shard

__all__ = ["validate_dataset"]

logger = logging.getLogger(__name__)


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
            if not isinstance(entry, Mapping) or not SHARD_PATTERN.match(str(key)):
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
