"""The settings of ``evf-rl generate`` / :func:`~evf_rl.data.generate.generate_dataset`: one dataclass,
from which the command's options are derived (:mod:`evf_rl.settings`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

__all__ = ["GenerateSettings"]


@dataclass(kw_only=True)
class GenerateSettings:
    """Which objects to simulate, how many pushes, at which size, in how many parts."""

    out: Path
    """Dataset directory (created; rerun to resume)."""
    catalogue: str = "omnipush-sim"
    """Object catalogue name (omnipush-sim, omnipush-sim:N for N objects, or a registered one), or
    walkers: the procedural action-free KTH-like video benchmark (objects = the first N persons)."""
    split: Literal["seen", "unseen", "all"] = "all"
    """Objects to generate."""
    objects: int | tuple[int, ...] | None = field(default=None, metadata={"cli_type": int})
    """The first N objects of the split (an int; a tuple of ids from Python), or all."""
    object_ids: tuple[int, ...] | None = field(default=None, metadata={"nargs": "+"})
    """These objects of the split, by id (e.g. a few look-alike pairs); instead of objects. Each
    object's shard is the one a run over all objects writes (same seed: same checksums)."""
    pushes_per_object: int = 100
    """Stitched pushes per object (12 frames each)."""
    paired_twins: int = 0
    """Push look-alike twins alike: every N pushes each object is placed at rest at a pose drawn,
    with the next N pushes, from a stream its twin shares, so the twins' clips start alike and
    differ only by the hidden properties (EpisodicDataset(pair_twins=True) batches them together).
    0: every object's own stitched pushes."""
    frames_per_video: int = 40
    """walkers only: frames per video (4 videos, one per scenario, per (person, motion) group)."""
    workers: int = 2
    """Worker processes (spawned; 1 runs in this process). The results do not depend on it."""
    seed: int = 0
    """Dataset seed."""
    image_size: int = 64
    """Frame size S in pixels (frames are [3, S, S] uint8)."""
    num_shards: int = 1
    """Split the objects into this many parts (one per machine or job-array task)."""
    shard_index: int = 0
    """Which part this run generates (0-based); each object's shard depends only on the seed and the
    object, so merging the parts equals a single run, checksums included."""
    merge: tuple[Path, ...] | None = field(default=None, metadata={"metavar": "DIR"})
    """Merge these part datasets into out instead of generating (the command line; in Python call
    merge_datasets)."""
    progress: bool = True
    """Show a tqdm bar (objects done)."""
