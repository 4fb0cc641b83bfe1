"""A small synthetic dataset written through the shard API (no MuJoCo needed).

Every frame carries its identity in pixel (0, 0): channel 0 = object id, channel 1 = frame % 256,
channel 2 = frame // 256, so tests can check that a sampled crop holds the frames it claims.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evf_rl.data.shards import write_manifest, write_shard

FRAMES_PER_PUSH = 12
IMAGE_SIZE = 16
VIEW_HALF = 0.15


def make_arrays(
    object_id: int,
    *,
    num_pushes: int = 6,
    segment_pushes: tuple[int, ...] = (0, 3),
    image_size: int = IMAGE_SIZE,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Arrays of one object's shard: ``num_pushes`` pushes of 12 frames, teleports at ``segment_pushes``."""
    rng = np.random.default_rng([seed, object_id])
    n = num_pushes * FRAMES_PER_PUSH
    frames = np.arange(n)
    pixels = rng.integers(0, 256, size=(n, 3, image_size, image_size), dtype=np.uint8)
    pixels[:, 0, 0, 0] = object_id
    pixels[:, 1, 0, 0] = frames % 256
    pixels[:, 2, 0, 0] = frames // 256
    push_index = np.repeat(np.arange(num_pushes, dtype=np.int32), FRAMES_PER_PUSH)
    angle = rng.uniform(-np.pi, np.pi, size=num_pushes)
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=1)[push_index]
    step = (frames % FRAMES_PER_PUSH).astype(np.float64)
    pusher = rng.uniform(-0.05, 0.05, size=(num_pushes, 2))[push_index] + direction * step[:, None] * 0.0045
    action = np.zeros((n, 4), np.float32)
    action[:-1, :2] = pusher[1:] / VIEW_HALF
    moving = (step < FRAMES_PER_PUSH - 1)[:, None]
    action[:, 2:] = np.where(moving, direction, 0.0)
    pose = np.concatenate([pusher + 0.03 * direction, angle[push_index][:, None]], axis=1)
    mask = np.zeros((n, 1, image_size, image_size), bool)
    cols = np.clip(((pusher[:, 0] / 0.3 + 0.5) * image_size).astype(int), 0, image_size - 1)
    rows = np.clip(((0.5 - pusher[:, 1] / 0.3) * image_size).astype(int), 0, image_size - 1)
    mask[frames, 0, rows, cols] = True
    segment_start = np.zeros(n, bool)
    segment_start[[p * FRAMES_PER_PUSH for p in segment_pushes]] = True
    return {
        "pixels": pixels,
        "action": action.clip(-1, 1).astype(np.float32),
        "object_pose": pose.astype(np.float32),
        "pusher_pos": pusher.astype(np.float32),
        "pusher_mask": mask,
        "push_index": push_index,
        "segment_start": segment_start,
    }


def make_dataset(
    root: Path,
    *,
    splits: dict[int, str] | None = None,
    num_pushes: int = 6,
    segment_pushes: tuple[int, ...] = (0, 3),
    image_size: int = IMAGE_SIZE,
    seed: int = 0,
) -> Path:
    """Writes a dataset of objects ``splits`` (id -> "seen"/"unseen") with a manifest; returns root."""
    splits = {0: "seen", 1: "seen", 2: "seen", 5: "unseen", 6: "unseen"} if splits is None else splits
    entries = {}
    for oid, split in splits.items():
        info = write_shard(
            root,
            oid,
            make_arrays(oid, num_pushes=num_pushes, segment_pushes=segment_pushes, image_size=image_size, seed=seed),
            {
                "spec": {"name": f"obj{oid}", "family": "box", "mass": 0.5 + 0.1 * oid},
                "split": split,
                "num_pushes": num_pushes,
                "frames_per_push": FRAMES_PER_PUSH,
                "image_size": image_size,
                "seed": seed,
            },
        )
        entries[f"{oid:04d}"] = info.manifest_entry()
    write_manifest(
        root,
        {
            "catalogue": "synthetic",
            "split": "all",
            "seed": seed,
            "image_size": image_size,
            "frames_per_push": FRAMES_PER_PUSH,
            "pushes_per_object": num_pushes,
            "versions": {"numpy": np.__version__},
            "shards": entries,
        },
    )
    return root


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    """A read-only dataset: objects 0, 1, 2 seen and 5, 6 unseen; 6 pushes each, a teleport at push 3."""
    return make_dataset(tmp_path_factory.mktemp("synthetic"))


@pytest.fixture()
def fresh_dataset(tmp_path) -> Path:
    """A dataset of two seen objects that a test may damage."""
    return make_dataset(tmp_path / "ds", splits={0: "seen", 1: "seen"}, num_pushes=2, segment_pushes=(0,))


@pytest.fixture()
def make_synthetic_dataset():
    """The :func:`make_dataset` factory, for tests that need a custom layout."""
    return make_dataset


@pytest.fixture()
def make_synthetic_arrays():
    """The :func:`make_arrays` factory (one object's arrays, not written)."""
    return make_arrays
