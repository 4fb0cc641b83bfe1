"""PushingEnv experience in, shards out: evf_rl.data.write_rollouts and EpisodicStorage.set (rb.extend)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.data import TensorDictReplayBuffer

from evf_rl.data import (
    EpisodicDataset,
    EpisodicSampler,
    EpisodicStorage,
    list_shards,
    open_shard,
    read_manifest,
    validate_dataset,
    write_rollouts,
)
from evf_rl.data.shards import append as append_mod
from evf_rl.envs import VIEW_SIZE, PushingEnv, catalogue

S, F = 32, 12


@pytest.fixture(scope="module")
def rollout():
    """Two pushes of seen object 3: an ``env.rollout`` of batch ``[2]``."""
    env = PushingEnv(object_id=3, image_size=S, seed=0)
    torch.manual_seed(0)
    out = env.rollout(2)
    env.close()
    return out


@pytest.fixture(scope="module")
def collector_batches():
    """Two Collector batches ``[2, 2]`` from a SerialEnv of objects 0 and 1 (the second continues the first)."""
    from torchrl.collectors import Collector
    from torchrl.envs import SerialEnv

    def make(object_id):
        return lambda: PushingEnv(object_id=object_id, image_size=S, seed=object_id)

    torch.manual_seed(0)
    collector = Collector(SerialEnv(2, [make(0), make(1)]), policy=None, frames_per_batch=4, total_frames=8)
    batches = [batch.clone() for batch in collector]
    collector.shutdown()
    return batches


def _flat(td, key):
    value = td["next", "push", key]
    return value.reshape(-1, *value.shape[td.batch_dims + 1:]).numpy()


def test_a_rollout_round_trips_to_the_same_frames_actions_and_poses(rollout, tmp_path):
    manifest = write_rollouts(rollout, tmp_path, seed=0)
    shard = open_shard(tmp_path, 3, verify=True)
    for name in ("pixels", "object_pose", "pusher_pos", "pusher_mask"):
        np.testing.assert_array_equal(shard.arrays[name], _flat(rollout, name), err_msg=name)
    # the env's actions, but the first push's last interval moves the pusher to the second push's start
    # (as evf-rl generate records it); the env's own last row (the pusher at rest) stays on the last push
    expected = _flat(rollout, "action").copy()
    expected[F - 1] = [*np.clip(rollout["next", "push", "pusher_pos"][1, 0].numpy() / (VIEW_SIZE / 2), -1, 1), 0, 0]
    np.testing.assert_array_equal(shard.arrays["action"], expected)
    np.testing.assert_array_equal(shard.arrays["action"][F:], rollout["next", "push", "action"][1].numpy())
    np.testing.assert_array_equal(shard.arrays["push_index"], np.repeat([0, 1], F))
    assert np.flatnonzero(shard.arrays["segment_start"]).tolist() == [0]  # two stitched pushes, one segment
    spec = catalogue().objects[3].to_dict()
    assert shard.spec == spec and shard.split == "seen"
    assert {k: shard.meta[k] for k in ("num_pushes", "frames_per_push", "image_size", "seed", "num_recentres")} == \
        {"num_pushes": 2, "frames_per_push": F, "image_size": S, "seed": 0, "num_recentres": 0}
    assert manifest == read_manifest(tmp_path) and manifest["catalogue"] == "omnipush-sim"
    assert manifest["versions"]["mujoco"] != "unknown" and manifest["pushes_per_object"] == 2
    assert validate_dataset(tmp_path) == []
    ds = EpisodicDataset(tmp_path, clip_length=6, support_size=1)  # split "seen" by default
    batch = ds.load([3], [10], [[16]])
    np.testing.assert_array_equal(batch["query", "pixels"][0].numpy(), _flat(rollout, "pixels")[10:16])
    np.testing.assert_array_equal(batch["query", "action"][0].numpy(), expected[10:16])


def test_a_collector_batch_of_two_objects_yields_two_shards(collector_batches, tmp_path):
    batch = collector_batches[0]
    assert batch.batch_size == (2, 2) and ("collector", "traj_ids") in batch.keys(True)
    manifest = write_rollouts(batch, tmp_path)
    assert list_shards(tmp_path) == [0, 1] and manifest["object_ids"] == [0, 1]
    for row, oid in enumerate((0, 1)):
        shard = open_shard(tmp_path, oid, verify=True)
        assert shard.spec == catalogue().objects[oid].to_dict() and len(shard) == 2 * F
        np.testing.assert_array_equal(shard.arrays["pixels"], _flat(batch[row], "pixels"))
        np.testing.assert_array_equal(shard.arrays["object_pose"], _flat(batch[row], "object_pose"))
    assert validate_dataset(tmp_path) == []
    # the same batch flat ([frames], what rb.extend(batch.reshape(-1)) gets): the trajectory ids group it alike
    flat = write_rollouts(batch.reshape(-1), tmp_path / "flat")
    assert {k: e["sha256"] for k, e in flat["shards"].items()} == {k: e["sha256"] for k, e in manifest["shards"].items()}


def test_steps_are_split_into_segments_by_trajectory(rollout, tmp_path):
    two_rows = torch.stack([rollout, rollout])  # [B, T]: each row its own trajectory
    write_rollouts(two_rows, tmp_path / "rows")
    assert np.flatnonzero(open_shard(tmp_path / "rows", 3).arrays["segment_start"]).tolist() == [0, 2 * F]
    done = rollout.clone()
    done["next", "done"][0] = True  # a reset after the first step: the second push starts anew
    write_rollouts(done, tmp_path / "done")
    shard = open_shard(tmp_path / "done", 3)
    assert np.flatnonzero(shard.arrays["segment_start"]).tolist() == [0, F]
    np.testing.assert_array_equal(shard.arrays["action"], _flat(rollout, "action"))  # no stitching across it


def test_pushes_of_an_object_with_a_shard_are_appended(rollout, tmp_path):
    write_rollouts(rollout, tmp_path)
    first = {name: np.array(a) for name, a in open_shard(tmp_path, 3).arrays.items()}
    manifest = write_rollouts(rollout, tmp_path)
    shard = open_shard(tmp_path, 3, verify=True)
    assert len(shard) == 4 * F and shard.meta["num_pushes"] == 4 and manifest["pushes_per_object"] == 4
    for name, before in first.items():
        np.testing.assert_array_equal(shard.arrays[name][:2 * F], before, err_msg=name)
    np.testing.assert_array_equal(shard.arrays["push_index"], np.repeat(np.arange(4), F))
    assert np.flatnonzero(shard.arrays["segment_start"]).tolist() == [0, 2 * F]


def test_rollouts_that_do_not_fit_are_refused_naming_what(rollout, tmp_path):
    with pytest.raises(ValueError, match="'next', 'push', 'pusher_pos'"):
        write_rollouts(rollout.exclude(("next", "push", "pusher_pos")), tmp_path)
    bad = rollout.clone()
    bad["next", "push", "pusher_mask"] = bad["next", "push", "pusher_mask"].float()
    with pytest.raises(ValueError, match="'pusher_mask'.*torch.bool"):
        write_rollouts(bad, tmp_path)
    bad = rollout.clone()
    bad["next", "object_id"] = torch.full_like(bad["next", "object_id"], -1)
    with pytest.raises(ValueError, match="built from a spec"):
        write_rollouts(bad, tmp_path)
    write_rollouts(rollout, tmp_path)
    with pytest.raises(ValueError, match="made with another spec"):
        write_rollouts(rollout, tmp_path, specs={3: catalogue().objects[4]})
    with pytest.raises(ValueError, match="'catalogue'"):
        write_rollouts(rollout, tmp_path, catalogue="omnipush-sim:20")
    assert open_shard(tmp_path, 3).meta["num_pushes"] == 2


def test_validation_still_catches_truncation_and_corruption(rollout, tmp_path):
    write_rollouts(rollout, tmp_path)
    write_rollouts(rollout, tmp_path)  # a grown shard
    path = open_shard(tmp_path, 3).path / "pusher_mask.npy"
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x01
    path.write_bytes(bytes(data))
    assert [p for p in validate_dataset(tmp_path) if "checksum mismatch" in p and p.startswith(str(path))]
    path.write_bytes(bytes(data[:-100]))
    assert [p for p in validate_dataset(tmp_path, verify=False) if "truncated" in p]


def _buffer(ds, seed=0):
    return TensorDictReplayBuffer(storage=EpisodicStorage(ds), sampler=EpisodicSampler(seed),
                                  collate_fn=EpisodicStorage.collate, batch_size=4)


def test_rb_extend_appends_and_the_sampler_sees_it(collector_batches, tmp_path):
    write_rollouts(collector_batches[0], tmp_path)
    kw = dict(split="seen", clip_length=4, support_size=1, support_length=4)
    ds, other = EpisodicDataset(tmp_path, **kw), EpisodicDataset(tmp_path, **kw)
    rb = _buffer(ds)
    assert len(rb.storage) == 4 * F
    rb.extend(collector_batches[1])
    assert len(rb.storage) == 8 * F and ds.num_frames(0) == ds.num_frames(1) == 4 * F
    rows = torch.cat([rb.sample()["index"] for _ in range(15)])
    assert (rows[:, 1:] >= 2 * F).any()  # clips of the new pushes are drawn
    new = collector_batches[1]
    row = 0 if rows[0, 0] == 0 else 1
    batch = ds.load([int(rows[0, 0])], [2 * F], [[3 * F]])  # the first frames of each new push
    np.testing.assert_array_equal(batch["query", "pixels"][0].numpy(), _flat(new[row], "pixels")[:4])
    np.testing.assert_array_equal(batch["support", "pixels"][0, 0].numpy(), _flat(new[row], "pixels")[F:F + 4])
    assert other.num_frames(0) == 2 * F
    other.draw(2)  # another handle on the directory sees the new pushes on its next draw
    assert other.num_frames(0) == 4 * F and not other.refresh()


def test_a_killed_extend_leaves_the_old_shards_and_manifest(collector_batches, tmp_path, monkeypatch):
    write_rollouts(collector_batches[0], tmp_path)
    manifest_text = (tmp_path / "manifest.json").read_text()
    sha = {o: open_shard(tmp_path, o).meta["sha256"] for o in (0, 1)}
    ds = EpisodicDataset(tmp_path, split="seen", clip_length=4, support_size=1)
    rb = _buffer(ds, seed=2)

    def killed(*args, **kwargs):
        raise KeyboardInterrupt("killed before the manifest")

    monkeypatch.setattr(append_mod, "write_manifest", killed)
    with pytest.raises(KeyboardInterrupt):
        rb.extend(collector_batches[1])
    assert (tmp_path / "manifest.json").read_text() == manifest_text
    assert {o: open_shard(tmp_path, o, verify=True).meta["sha256"] for o in (0, 1)} == sha
    assert validate_dataset(tmp_path) == [] and not (tmp_path / ".lock").exists()
    assert sorted(p.name for p in (tmp_path / "shards").iterdir()) == ["0000", "0001"]
    assert len(rb.storage) == 4 * F and (rb.sample()["index"][:, 1:] < 2 * F).all()
