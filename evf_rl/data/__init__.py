"""Dataset of the pushing benchmark: shard format on disk and the episodic (support/query) dataset.

The package :mod:`evf_rl.data.shards` (format, reading, writing, the manifest, validation, appending
pushes) is imported eagerly: it needs only numpy, so generator worker processes stay light.
:class:`EpisodicDataset`, the replay-buffer storage and :func:`write_rollouts` (torch, tensordict)
are imported on first access.

Reference: paper §4 (Omnipush data; support sets of the same object).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from evf_rl.utils.lazy import lazy_names
from evf_rl.data.shards import (
    ARRAY_DTYPES,
    ARRAY_NAMES,
    FORMAT_NAME,
    FORMAT_VERSION,
    SHARD_FILES,
    NewPushes,
    Shard,
    ShardError,
    ShardInfo,
    append_pushes,
    clean_stale_tmp,
    list_shards,
    open_shard,
    read_manifest,
    shard_dir,
    validate_dataset,
    write_manifest,
    write_shard,
)

if TYPE_CHECKING:
    from evf_rl.data.buffer import EpisodicSampler, EpisodicStorage
    from evf_rl.data.episodic import SPLITS, EpisodicDataset
    from evf_rl.data.rollouts import write_rollouts

_LAZY = {
    "EpisodicDataset": "evf_rl.data.episodic",
    "SPLITS": "evf_rl.data.episodic",
    "write_synthetic_dataset": "evf_rl.data.synthetic",
    "generate_dataset": "evf_rl.data.generate",
    "GenerateSettings": "evf_rl.data.generate_settings",
    "EpisodicSampler": "evf_rl.data.buffer",
    "EpisodicStorage": "evf_rl.data.buffer",
    "write_rollouts": "evf_rl.data.rollouts",
}

__all__ = [
    "ARRAY_DTYPES",
    "ARRAY_NAMES",
    "EpisodicDataset",
    "EpisodicSampler",
    "EpisodicStorage",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "NewPushes",
    "SHARD_FILES",
    "SPLITS",
    "Shard",
    "ShardError",
    "ShardInfo",
    "append_pushes",
    "clean_stale_tmp",
    "list_shards",
    "open_shard",
    "read_manifest",
    "shard_dir",
    "validate_dataset",
    "write_manifest",
    "write_rollouts",
    "write_shard",
    "write_synthetic_dataset",
    "generate_dataset",
    "GenerateSettings",
]

lazy_names(globals(), _LAZY)
