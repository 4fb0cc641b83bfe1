"""The synthetic sliding-squares dataset: valid shards, look-alike pairs, hidden gain drives motion."""

from __future__ import annotations

import numpy as np
import torch

from evf_rl.data import EpisodicDataset, open_shard, validate_dataset
from evf_rl.data.synthetic import write_synthetic_dataset
from evf_rl.data.twins import spec_appearance


def test_synthetic_dataset_is_valid_and_splits(tmp_path):
    root = write_synthetic_dataset(tmp_path, objects=4, unseen=1, pushes_per_object=3, image_size=16)
    assert validate_dataset(root, verify=True) == []
    seen = EpisodicDataset(root, split="seen", clip_length=4, support_size=2, support_length=4)
    unseen = EpisodicDataset(root, split="unseen", clip_length=4, support_size=2, support_length=4)
    assert seen.object_ids == [0, 1, 2] and unseen.object_ids == [3]
    batch = seen.sample(2, generator=0)
    assert batch["query", "pixels"].shape == (2, 4, 3, 16, 16)
    assert seen.action_dim == 4


def test_look_alike_pairs_differ_only_in_hidden_gain(tmp_path):
    root = write_synthetic_dataset(tmp_path, objects=2, unseen=0, pushes_per_object=2, image_size=32)
    a, b = open_shard(root, 0), open_shard(root, 1)
    assert a.spec["rgba"] == b.spec["rgba"] and a.spec["params"] == b.spec["params"]
    assert a.spec["gain"] != b.spec["gain"]
    # object displacement during the first push is proportional to the gain
    for shard in (a, b):
        pose = np.asarray(shard.arrays["object_pose"])
        pusher = np.asarray(shard.arrays["pusher_pos"])
        moved = np.linalg.norm(pose[11, :2] - pose[0, :2])
        pushed = np.linalg.norm(pusher[11] - pusher[0])
        assert np.isclose(moved / pushed, shard.spec["gain"], rtol=1e-3)


def test_actions_follow_the_contract(tmp_path):
    root = write_synthetic_dataset(tmp_path, objects=2, unseen=0, pushes_per_object=2, image_size=32)
    s = open_shard(root, 0)
    act, pusher = np.asarray(s.arrays["action"]), np.asarray(s.arrays["pusher_pos"])
    np.testing.assert_allclose(act[:-1, :2], pusher[1:] / 0.15, atol=1e-6)
    assert np.allclose(np.linalg.norm(act[:10, 2:], axis=1), 1.0)  # pushing: unit velocity
    assert np.allclose(act[11, 2:], 0.0)  # teleport to the next push start
    assert s.arrays["pusher_mask"][0].any()


def test_dataset_serves_downsampled_frames(tmp_path):
    root = write_synthetic_dataset(tmp_path, objects=2, unseen=0, pushes_per_object=2, image_size=32)
    full = EpisodicDataset(root, split="seen", clip_length=4, support_size=1, support_length=4)
    half = EpisodicDataset(root, split="seen", clip_length=4, support_size=1, support_length=4, image_size=16)
    a, b = full.sample(2, generator=3), half.sample(2, generator=3)
    assert half.image_size == 16 and half.stored_image_size == 32
    assert b["query", "pixels"].shape[-2:] == (16, 16) and b["support", "pixels"].shape[-2:] == (16, 16)
    assert b["query", "pixels"].dtype == a["query", "pixels"].dtype
    # area average of each 2x2 block, mask = any
    expect = a["query", "pixels"].float().reshape(2, 4, 3, 16, 2, 16, 2).mean((-1, -3))
    assert (b["query", "pixels"].float() - expect).abs().max() <= 0.5
    mask = a["query", "pusher_mask"].reshape(2, 4, 1, 16, 2, 16, 2).any(-1).any(-2)
    assert torch.equal(b["query", "pusher_mask"], mask)
    try:
        EpisodicDataset(root, split="seen", clip_length=4, support_size=1, image_size=12)
    except ValueError as err:
        assert "image_size=12" in str(err)
    else:
        raise AssertionError("a non-divisor image_size must be rejected")


def test_batches_carry_the_true_hidden_properties(tmp_path):
    root = write_synthetic_dataset(tmp_path / "syn", objects=4, unseen=1, pushes_per_object=3, image_size=16)
    ds = EpisodicDataset(root, split="all", clip_length=4, support_size=1, batch_size=3, seed=0)
    assert ds.properties_dim == 1
    td = ds.sample()
    for oid, props in zip(td["object_id"].tolist(), td["object_properties"]):
        np.testing.assert_allclose(props.numpy(), [ds.spec(oid)["gain"]], rtol=1e-6)
        np.testing.assert_array_equal(props.numpy(), ds.object_properties(oid))
    # the look-alike oracle control's input: the mean over the objects of the split that look alike
    look = {o: spec_appearance(ds.spec(o)) for o in ds.object_ids}
    for oid, mean in zip(td["object_id"].tolist(), td["look_alike_properties"]):
        group = [o for o in ds.object_ids if look[o] == look[oid]]
        np.testing.assert_allclose(mean.numpy(), np.mean([ds.object_properties(o) for o in group], axis=0), rtol=1e-6)
        np.testing.assert_array_equal(mean.numpy(), ds.look_alike_properties(oid))
    assert any(len([o for o in ds.object_ids if look[o] == look[oid]]) > 1 for oid in ds.object_ids)
    renamed = EpisodicDataset(root, split="all", clip_length=4, support_size=1, object_properties_key=("hidden", "p"))
    assert ("hidden", "p") in renamed.sample(2).keys(True)
