"""On-disk shard format of the pushing dataset: one directory of ``.npy`` files per object.

A dataset directory ``DIR`` holds::

    DIR/manifest.json                 dataset-level metadata and one entry per finished shard
    DIR/shards/<object_id:04d>/       one directory per object, written atomically
        pixels.npy        uint8   [N, 3, H, W]
        action.npy        float32 [N, A]      action[t] moves frame t to frame t+1 (A = 4 pushing, 0 video)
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

The code lives in :mod:`evf_rl.data.format` (names, dtypes, records, low-level checks),
:mod:`evf_rl.data.shard_io` (writing and opening a shard), :mod:`evf_rl.data.manifest` and
:mod:`evf_rl.data.validate`; this module gathers their public names.

Reference: paper §4 (Omnipush: stitched pushes of one object, 12 frames per push).
"""

from __future__ import annotations

from evf_rl.data.format import (
    ARRAY_DTYPES,
    ARRAY_NAMES,
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_NAME,
    META_NAME,
    SHARD_FILES,
    Shard,
    ShardError,
    ShardInfo,
    clean_stale_tmp,
    shard_dir,
)
from evf_rl.data.manifest import read_manifest, write_manifest
from evf_rl.data.shard_io import list_shards, open_shard, write_shard
from evf_rl.data.validate import validate_dataset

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

