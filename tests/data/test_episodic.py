"""EpisodicDataset: support/query invariants, determinism, workers, memory maps, corrupt shards."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from evf_rl.data import intervals as intervals_mod
from evf_rl.data.episodic import EpisodicDataset
from evf_rl.data.shards import ShardError, shard_dir

SEGMENT_STARTS = (0, 36)  # the synthetic objects are teleported at push 3 (frame 36) of 6 pushes
S = 16


def _frame_ids(pixels: torch.Tensor) -> torch.Tensor:
    """Frame index stamped in pixel (0, 0) by the synthetic dataset: [..., 3, H, W] -> [...]."""
    return pixels[..., 1, 0, 0].long() + 256 * pixels[..., 2, 0, 0].long()


def _crosses_segment(start: int, length: int) -> bool:
    return any(start < s < start + length for s in SEGMENT_STARTS)


def test_shapes_and_dtypes(synthetic_dataset):
    ds = EpisodicDataset(synthetic_dataset, split="seen", clip_length=4, support_size=3, support_length=5, seed=0)
    td = ds.sample(2)
    assert isinstance(td, TensorDict) and td.batch_size == torch.Size([2])
    expected = {
        "object_id": ((2,), torch.int64),
        "dataset_size": ((2,), torch.float32),
        ("query", "pixels"): ((2, 4, 3, S, S), torch.uint8),
        ("query", "action"): ((2, 4, 4), torch.float32),
        ("query", "object_pose"): ((2, 4, 3), torch.float32),
        ("query", "pusher_mask"): ((2, 4, 1, S, S), torch.bool),
        ("query", "start"): ((2,), torch.int64),
        ("support", "pixels"): ((2, 3, 5, 3, S, S), torch.uint8),
        ("support", "action"): ((2, 3, 5, 4), torch.float32),
        ("support", "start"): ((2, 3), torch.int64),
    }
    got = {k: (tuple(v.shape), v.dtype) for k, v in td.items(include_nested=True, leaves_only=True)}
    assert got == expected
    assert ds.image_size == S and ds.num_objects == 3 and ds.object_ids == [0, 1, 2]
    assert ds.spec(1) == {"name": "obj1", "family": "box", "mass": 0.6}

    no_act = EpisodicDataset(synthetic_dataset, clip_length=4, support_size=2, with_actions=False, seed=0).sample(2)
    assert ("support", "action") not in no_act.keys(True)
    assert ("query", "action") in no_act.keys(True)
    pose = EpisodicDataset(synthetic_dataset, clip_length=4, support_size=2, with_support_pose=True, seed=0).sample(2)
    assert pose["support", "object_pose"].shape == (2, 2, 4, 3)


def test_custom_keys(synthetic_dataset):
    ds = EpisodicDataset(
        synthetic_dataset, clip_length=3, support_size=1, seed=0,
        query_key=("data", "q"), support_key="exp", object_id_key="oid", dataset_size_key="n",
    )
    td = ds.sample(2)
    assert {("data", "q", "pixels"), ("exp", "pixels"), "oid", "n"} <= set(td.keys(True))
    assert "query" not in td.keys()


@pytest.mark.parametrize("clip_length, support_size, support_length", [(4, 3, 4), (12, 4, 12), (5, 2, 3)])
def test_sampling_invariants(synthetic_dataset, clip_length, support_size, support_length):
    ds = EpisodicDataset(
        synthetic_dataset, split="all", clip_length=clip_length, support_size=support_size,
        support_length=support_length, seed=1,
    )
    seen_objects = set()
    for _ in range(25):
        td = ds.sample(8)
        oid = td["object_id"]
        assert (oid == oid[0]).all(), "objects_per_batch=1 draws the whole batch from one object"
        seen_objects.add(int(oid[0]))
        # Same object in query and support (object id stamped in channel 0 of pixel (0, 0)).
        assert (td["query", "pixels"][..., 0, 0, 0].long() == oid[:, None]).all()
        assert (td["support", "pixels"][..., 0, 0, 0].long() == oid[:, None, None]).all()
        q_start = td["query", "start"]
        s_start = td["support", "start"]
        # Crops hold the frames they claim, consecutively.
        torch.testing.assert_close(_frame_ids(td["query", "pixels"]), q_start[:, None] + torch.arange(clip_length))
        torch.testing.assert_close(
            _frame_ids(td["support", "pixels"]), s_start[..., None] + torch.arange(support_length)
        )
        for i in range(8):
            q = int(q_start[i])
            assert not _crosses_segment(q, clip_length)
            windows = sorted((int(s), int(s) + support_length) for s in s_start[i])
            for a, b in windows:
                assert not _crosses_segment(a, support_length)
                assert b <= q or a >= q + clip_length, "support overlaps the query window"
            for (a0, b0), (a1, b1) in zip(windows, windows[1:]):
                assert b0 <= a1, "support clips overlap each other"
        assert (td["dataset_size"] == 6).all(), "|D| is the object's 6 pushes, whatever the clip length"
    assert seen_objects == {0, 1, 2, 5, 6}


def test_data_matches_shard(synthetic_dataset, make_synthetic_arrays):
    ds = EpisodicDataset(synthetic_dataset, split="unseen", clip_length=4, support_size=2, seed=3)
    td = ds.sample(3)
    oid = int(td["object_id"][0])
    arrays = make_synthetic_arrays(oid)
    for i in range(3):
        q = int(td["query", "start"][i])
        np.testing.assert_array_equal(td["query", "action"][i].numpy(), arrays["action"][q : q + 4])
        np.testing.assert_array_equal(td["query", "object_pose"][i].numpy(), arrays["object_pose"][q : q + 4])
        np.testing.assert_array_equal(td["query", "pusher_mask"][i].numpy(), arrays["pusher_mask"][q : q + 4])
        np.testing.assert_array_equal(td["query", "pixels"][i].numpy(), arrays["pixels"][q : q + 4])
        for j, s in enumerate(td["support", "start"][i].tolist()):
            np.testing.assert_array_equal(td["support", "action"][i, j].numpy(), arrays["action"][s : s + 4])


def test_determinism(synthetic_dataset):
    def batches(seed):
        ds = EpisodicDataset(synthetic_dataset, clip_length=4, support_size=3, seed=seed)
        return [ds.sample(4) for _ in range(3)]

    a, b, c = batches(0), batches(0), batches(1)
    for x, y in zip(a, b):
        assert (x == y).all()
    assert not all((x["query", "start"] == z["query", "start"]).all() for x, z in zip(a, c))
    ds = EpisodicDataset(synthetic_dataset, clip_length=4, support_size=3)
    assert (ds.sample(4, generator=5) == ds.sample(4, generator=np.random.default_rng(5))).all()


def test_objects_per_batch(synthetic_dataset):
    ds = EpisodicDataset(synthetic_dataset, split="all", clip_length=4, support_size=2, objects_per_batch=2, seed=0)
    for _ in range(5):
        oid = ds.sample(5)["object_id"].tolist()
        assert oid[0] == oid[1] == oid[2] and oid[3] == oid[4] and oid[0] != oid[3]
    with pytest.raises(ValueError, match="smaller than objects_per_batch"):
        ds.sample(1)
    with pytest.raises(ValueError, match="objects_per_batch=4 exceeds the 3 objects"):
        EpisodicDataset(synthetic_dataset, split="seen", clip_length=4, support_size=2, objects_per_batch=4)


def test_splits_and_argument_errors(synthetic_dataset, make_synthetic_dataset, tmp_path):
    kw = dict(clip_length=4, support_size=2)
    assert EpisodicDataset(synthetic_dataset, split="unseen", **kw).object_ids == [5, 6]
    assert EpisodicDataset(synthetic_dataset, split="all", **kw).num_objects == 5
    with pytest.raises(ValueError, match="split must be one of"):
        EpisodicDataset(synthetic_dataset, split="train", **kw)
    only_seen = make_synthetic_dataset(tmp_path / "seen_only", splits={0: "seen"}, num_pushes=2, segment_pushes=(0,))
    with pytest.raises(ValueError, match="no objects in split 'unseen'"):
        EpisodicDataset(only_seen, split="unseen", **kw)
    with pytest.raises(ValueError, match="clip_length=37 is longer than every segment of object 0"):
        EpisodicDataset(synthetic_dataset, clip_length=37, support_size=0)
    # Segments of 36 frames, clips of 12: a query in the middle of a segment leaves 1 + 3 clips.
    EpisodicDataset(synthetic_dataset, clip_length=12, support_size=4)
    with pytest.raises(ValueError, match="support_size=5 is more than object 0 can provide.*as few as 4"):
        EpisodicDataset(synthetic_dataset, clip_length=12, support_size=5)
    with pytest.raises(ValueError, match="clip_length must be >= 2"):
        EpisodicDataset(synthetic_dataset, clip_length=1)
    with pytest.raises(TypeError, match="support_size must be an int"):
        EpisodicDataset(synthetic_dataset, clip_length=4, support_size=2.5)
    with pytest.raises(KeyError, match="object 5 is not in split 'seen'"):
        EpisodicDataset(synthetic_dataset, **kw).spec(5)


def test_clips_support_for_and_load(synthetic_dataset):
    ds = EpisodicDataset(synthetic_dataset, clip_length=12, support_size=3, seed=0)
    np.testing.assert_array_equal(ds.clips(0), [0, 12, 24, 36, 48, 60])
    np.testing.assert_array_equal(ds.clips(0, clip_length=30, stride=5), [0, 5, 36, 41])
    assert ds.dataset_size(0) == 6 and ds.dataset_size(0, clip_length=5) == 14 and ds.num_frames(0) == 72

    rng = np.random.default_rng(0)
    for _ in range(50):
        starts = ds.support_for(0, exclude=(30, 42), size=3, length=12, generator=rng)
        assert len(starts) == 3 and (np.diff(starts) >= 12).all()
        for s in starts:
            assert s + 12 <= 30 or s >= 42
            assert not _crosses_segment(int(s), 12)
    np.testing.assert_array_equal(
        ds.support_for(1, exclude=(0, 12), generator=7), ds.support_for(1, exclude=(0, 12), generator=7)
    )
    with pytest.raises(ValueError, match="only 2 non-overlapping clips of 12 frames"):
        ds.support_for(0, exclude=(12, 60), size=3, length=12)
    # Every placement is reachable (no bias towards the start of the free intervals).
    hits = {int(ds.support_for(0, size=1, length=30, generator=rng)[0]) for _ in range(400)}
    assert hits == set(range(0, 7)) | set(range(36, 43))

    # Evaluation path: identical query clips from clips(), support from support_for(), longer queries.
    q = ds.clips(2, clip_length=20)
    sup = np.stack([ds.support_for(2, exclude=(s, s + 20), size=2, length=12, generator=1) for s in q])
    td = ds.load(np.full(len(q), 2), q, sup, clip_length=20)
    assert td["query", "pixels"].shape == (len(q), 20, 3, S, S)
    torch.testing.assert_close(_frame_ids(td["query", "pixels"]), torch.as_tensor(q)[:, None] + torch.arange(20))
    with pytest.raises(ValueError, match="crosses a segment start"):
        ds.load([0], [30], None)


def test_support_videos_are_the_drawn_support_clips(synthetic_dataset):
    ds = EpisodicDataset(synthetic_dataset, clip_length=12, support_size=3, seed=0)
    pixels, actions = ds.support_videos(1, size=2, length=12, generator=5)
    starts = ds.support_for(1, size=2, length=12, generator=5)  # the same draw
    assert pixels.shape == (2, 12, 3, S, S) and pixels.dtype == torch.uint8 and actions.shape[:2] == (2, 12)
    torch.testing.assert_close(_frame_ids(pixels), torch.as_tensor(starts)[:, None] + torch.arange(12))
    frameless = EpisodicDataset(synthetic_dataset, clip_length=12, support_size=3, with_actions=False)
    assert frameless.support_videos(1, size=1, length=12, generator=5)[1] is None
    assert ds.support_videos(1, size=0, length=12)[0].shape[0] == 0


def test_exact_path_when_capacity_is_tight(synthetic_dataset, monkeypatch):
    ds = EpisodicDataset(synthetic_dataset, clip_length=12, support_size=3, seed=0)
    # Two segments of 36 frames hold exactly six clips of 12: the only placement.
    np.testing.assert_array_equal(ds.support_for(0, size=6, length=12, generator=0), [0, 12, 24, 36, 48, 60])
    monkeypatch.setattr(intervals_mod, "_REJECTION_ROUNDS", 0)  # force the counting sampler
    rng = np.random.default_rng(1)
    hits = set()
    for _ in range(300):
        starts = ds.support_for(0, exclude=(20, 30), size=2, length=10, generator=rng)
        assert (np.diff(starts) >= 10).all()
        for s in starts:
            assert (s + 10 <= 20 or s >= 30) and not _crosses_segment(int(s), 10)
        hits.update(starts.tolist())
    assert hits == set(range(0, 11)) | set(range(36, 63))  # [30, 36) is too short for a clip


def test_dataloader_two_workers(synthetic_dataset):
    ds = EpisodicDataset(synthetic_dataset, clip_length=4, support_size=2, batch_size=2, seed=0)

    def first(n):
        it = iter(ds.dataloader(num_workers=2))
        return [next(it) for _ in range(n)]

    a = first(4)
    for td in a:
        assert td.batch_size == torch.Size([2]) and td["support", "pixels"].shape == (2, 2, 4, 3, S, S)
        assert (td["support", "pixels"][..., 0, 0, 0].long() == td["object_id"][:, None, None]).all()
        assert (_frame_ids(td["query", "pixels"]) == td["query", "start"][:, None] + torch.arange(4)).all()
    # Batches alternate between workers 0 and 1; per-worker seeds make their streams differ.
    assert not (a[0] == a[1]).all() and not (a[2] == a[3]).all()
    b = first(4)
    for x, y in zip(a, b):
        assert (x == y).all(), "a seeded loader is reproducible"


def test_memory_maps_are_lazy_and_never_pickled(synthetic_dataset):
    ds = EpisodicDataset(synthetic_dataset, clip_length=4, support_size=2, seed=0)
    arrays = ds._shard(0).arrays
    assert all(isinstance(a, np.memmap) for a in arrays.values())
    td = ds.sample(2)
    assert not np.shares_memory(td["query", "pixels"].numpy(), arrays["pixels"])
    pixel_bytes = sum(ds._shard(o).arrays["pixels"].nbytes for o in ds.object_ids)
    blob = pickle.dumps(ds)
    assert len(blob) < pixel_bytes / 4, "pickling must not copy the memory-mapped data"
    clone = pickle.loads(blob)
    assert (clone.sample(2, generator=0) == ds.sample(2, generator=0)).all()


def test_corrupt_shard_names_file(fresh_dataset):
    kw = dict(clip_length=4, support_size=1)
    EpisodicDataset(fresh_dataset, verify=True, **kw)
    pixels = shard_dir(fresh_dataset, 1) / "pixels.npy"
    data = bytearray(pixels.read_bytes())
    data[-3] ^= 0xFF
    pixels.write_bytes(bytes(data))
    with pytest.raises(ShardError, match="checksum mismatch") as err:
        EpisodicDataset(fresh_dataset, verify=True, **kw)
    assert str(err.value).startswith(str(pixels))
    with open(pixels, "r+b") as f:
        f.truncate(len(data) // 2)
    with pytest.raises(ShardError, match="truncated") as err:
        EpisodicDataset(fresh_dataset, **kw)
    assert str(err.value).startswith(str(pixels))


@pytest.mark.parametrize("clip_length", [4, 5, 10, 12])
def test_dataset_size_counts_the_pushes_of_the_shard(synthetic_dataset, tmp_path, make_synthetic_arrays, clip_length):
    from evf_rl.data.shards import write_manifest, write_shard

    # frames_per_push = 12 in meta.json: |D| = 6 pushes (3 per segment), not the clips of length T.
    ds = EpisodicDataset(synthetic_dataset, clip_length=clip_length, support_size=1, seed=0)
    assert [ds.dataset_size(o) for o in ds.object_ids] == [6, 6, 6]
    assert ds.dataset_size(0, clip_length=clip_length) == 2 * (36 // clip_length)  # explicit: clips of that length
    # A shard that records no frames_per_push falls back to non-overlapping clips of T.
    meta = {"spec": {"name": "obj0"}, "split": "seen", "num_pushes": 6}
    write_shard(tmp_path, 0, make_synthetic_arrays(0), meta)
    write_manifest(tmp_path, {"shards": {"0000": {"object_id": 0}}})
    bare = EpisodicDataset(tmp_path, clip_length=clip_length, support_size=1, seed=0)
    assert bare.dataset_size(0) == 2 * (36 // clip_length)
    assert int(bare.sample(2, generator=0)["dataset_size"][0]) == 2 * (36 // clip_length)
