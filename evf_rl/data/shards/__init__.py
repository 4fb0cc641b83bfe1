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

Growing a dataset: :func:`append_pushes` appends new pushes to their objects' shards (or writes new
shards) and commits the manifest last, as one transaction; a writer that dies part-way leaves the
previous shards and manifest (see its docstring for the one short window a SIGKILL can hit, and how
the next writer recovers from it). :func:`evf_rl.data.write_rollouts` feeds it ``PushingEnv``
rollouts and collector batches.

Modules (each imports only the others' public names; no torch, only numpy and ``filelock``:
generator worker processes import this package):

- :mod:`~evf_rl.data.shards.format`: names, dtypes and shapes, :class:`ShardError`, the
  :class:`Shard` / :class:`ShardInfo` records, paths and low-level checks;
- :mod:`~evf_rl.data.shards.read`: :func:`open_shard`, :func:`list_shards`, :func:`existing_shard_entry`;
- :mod:`~evf_rl.data.shards.write`: :func:`write_shard`, staging and installing shards,
  :func:`clean_stale_tmp`;
- :mod:`~evf_rl.data.shards.manifest`: :func:`read_manifest`, :func:`write_manifest`, the settings
  that make a dataset (:data:`COMPAT_KEYS`, :func:`manifest_clashes`);
- :mod:`~evf_rl.data.shards.validate`: :func:`validate_dataset`;
- :mod:`~evf_rl.data.shards.append`: :func:`append_pushes`.

Reference: paper §4 (Omnipush: stitched pushes of one object, 12 frames per push).
"""

from __future__ import annotations

from evf_rl.data.shards.append import NewPushes, append_pushes
from evf_rl.data.shards.format import (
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
    shard_dir,
)
from evf_rl.data.shards.manifest import (
    COMPAT_KEYS,
    SIMULATOR_PACKAGES,
    dataset_versions,
    manifest_clashes,
    manifest_stamp,
    read_manifest,
    write_manifest,
)
from evf_rl.data.shards.read import existing_shard_entry, list_shards, open_shard
from evf_rl.data.shards.validate import validate_dataset
from evf_rl.data.shards.write import clean_stale_tmp, video_shard_arrays, write_shard

__all__ = [
    "ARRAY_DTYPES",
    "ARRAY_NAMES",
    "COMPAT_KEYS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "META_NAME",
    "NewPushes",
    "SHARD_FILES",
    "SIMULATOR_PACKAGES",
    "Shard",
    "ShardError",
    "ShardInfo",
    "append_pushes",
    "clean_stale_tmp",
    "dataset_versions",
    "existing_shard_entry",
    "list_shards",
    "manifest_clashes",
    "manifest_stamp",
    "open_shard",
    "read_manifest",
    "shard_dir",
    "validate_dataset",
    "video_shard_arrays",
    "write_manifest",
    "write_shard",
]
