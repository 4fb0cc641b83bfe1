"""Tests for evf_rl.data.buffer (EpisodicStorage, EpisodicSampler in a TorchRL TensorDictReplayBuffer)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.data import TensorDictReplayBuffer

from evf_rl.data import EpisodicDataset, EpisodicSampler, EpisodicStorage


def _dataset(path, **kw):
    args = dict(split="seen", clip_length=5, support_size=2, support_length=4, with_actions=True)
    args.update(kw)
    return EpisodicDataset(path, **args)


def _buffer(ds, seed=0, start=0, batch_size=6):
    return TensorDictReplayBuffer(storage=EpisodicStorage(ds), sampler=EpisodicSampler(seed, start=start),
                                  collate_fn=EpisodicStorage.collate, batch_size=batch_size)


def test_batches_equal_the_datasets_for_the_same_seed(tiny_dataset):
    ds = _dataset(tiny_dataset, objects_per_batch=2)
    buffer = _buffer(ds, seed=3)
    for i in range(3):
        got = buffer.sample()
        ref = ds.sample(6, generator=np.random.default_rng([3, i]))
        assert (got.exclude("index") == ref).all()
        assert set(got.exclude("index").keys(True, True)) == set(ref.keys(True, True))
        torch.testing.assert_close(got["index"][:, 0], ref["object_id"])
        torch.testing.assert_close(got["index"][:, 1], ref["query", "start"])
        torch.testing.assert_close(got["index"][:, 2:], ref["support", "start"])


def test_sampler_invariants_same_object_disjoint_support_within_segments(tiny_dataset):
    ds = _dataset(tiny_dataset, objects_per_batch=2)
    storage, sampler = EpisodicStorage(ds), EpisodicSampler(seed=1)
    T, Ts = ds.clip_length, ds.support_length
    for _ in range(20):
        rows, _ = sampler.sample(storage, 8)
        assert rows.shape == (8, 2 + ds.support_size) and rows.dtype == torch.int64
        assert len(set(rows[:, 0].tolist())) == 2  # objects_per_batch objects per batch
        for oid, q, *support in rows.tolist():
            seg = np.asarray(ds._shard(oid).arrays["segment_start"])
            windows = [(q, q + T)] + [(s, s + Ts) for s in support]
            for a, b in windows:  # no clip crosses a segment start (except at its own first frame)
                assert b <= len(seg) and not seg[a + 1:b].any()
            for i, (a, b) in enumerate(windows):  # pairwise disjoint: support vs query and each other
                for c, d in windows[i + 1:]:
                    assert b <= c or d <= a


def test_resumed_sampler_continues_the_sequence_and_state_round_trips(tiny_dataset, tmp_path):
    ds = _dataset(tiny_dataset)
    straight = _buffer(ds, seed=5)
    batches = [straight.sample() for _ in range(3)]
    resumed = _buffer(ds, seed=5, start=2)
    assert (resumed.sample() == batches[2]).all()
    sampler = EpisodicSampler(7)
    sampler.sample(EpisodicStorage(ds), 2)
    other = EpisodicSampler(0)
    other.load_state_dict(sampler.state_dict())
    assert other.state_dict() == {"seed": 7, "step": 1}
    sampler.dumps(tmp_path / "sampler")  # what ReplayBuffer.dumps calls
    restored = EpisodicSampler(0)
    restored.loads(tmp_path / "sampler")
    assert restored.state_dict() == {"seed": 7, "step": 1}


def test_storage_writes_only_env_steps_and_checks_its_index(tiny_dataset):
    storage = EpisodicStorage(_dataset(tiny_dataset))
    with pytest.raises(TypeError, match="TensorDict of PushingEnv steps"):
        storage.set(0, None)
    with pytest.raises(RuntimeError, match="cannot be emptied"):
        _buffer(storage.dataset).empty()
    with pytest.raises(ValueError, match=r"\[B, 2 \+ M\]"):
        storage.get(torch.zeros(3, dtype=torch.int64))
    with pytest.raises(TypeError, match="EpisodicDataset"):
        EpisodicStorage("data")
    with pytest.raises(TypeError, match="EpisodicStorage"):
        EpisodicSampler(0).sample(object(), 2)
    assert len(storage) == sum(storage.dataset.num_frames(int(o)) for o in storage.dataset.object_ids)


def test_one_training_step_from_the_replay_buffer(tiny_dataset):
    from evf_rl.modules import make_world_model
    from evf_rl.objectives import SetELBOLoss

    ds = _dataset(tiny_dataset, with_actions=False)
    buffer = _buffer(ds, batch_size=4)
    torch.manual_seed(0)
    model = make_world_model("evf", action_dim=ds.action_dim, image_size=ds.image_size, ngf=4, nef=4, z_dim=2,
                             context_dim=3, encoder_conv_channels=(4, 4, 4, 4), encoder_feature_dim=8,
                             encoder_hidden_dim=8)
    loss = SetELBOLoss(model)
    optim = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = [p.detach().clone() for p in model.parameters()]
    terms = loss(buffer.sample())
    sum(v for k, v in terms.items() if k.startswith("loss_")).backward()
    optim.step()
    assert all(torch.isfinite(v).all() for v in terms.values())
    assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters()))


# Recorded from the read-only EpisodicStorage / EpisodicSampler / EpisodicDataset before the storage became
# writable (same dataset, same seeds): a writable storage must draw and load existing data bit for bit alike.
_GOLDEN_ROWS = [
    [[0, 31, 1, 37], [0, 41, 25, 29], [2, 42, 31, 67], [2, 49, 57, 62]],
    [[2, 63, 38, 49], [2, 59, 13, 50], [0, 62, 21, 25], [0, 16, 5, 38]],
    [[0, 25, 16, 68], [0, 67, 25, 30], [2, 41, 6, 21], [2, 23, 3, 60]],
]
_GOLDEN_DATASET_DRAWS = [
    ([1, 1, 2, 2], [17, 19, 2, 4], [[0, 10], [0, 30], [7, 14], [30, 67]]),
    ([1, 1, 0, 0], [50, 60, 4, 63], [[20, 30], [39, 44], [16, 44], [17, 55]]),
]
_GOLDEN_DIGESTS = ("28638901880148dd4bfd7c8cf7e531f01bc74837cc41b11e907e33a0cf0f6624",
                   "98a353e7542689ed8afa848a986b235ee239692a3c727955e3dbd114650aac7f")


def _update(digest, batch) -> None:
    for key in sorted(batch.keys(True, True), key=str):
        digest.update(str(key).encode())
        digest.update(batch[key].contiguous().numpy().tobytes())


def test_sampling_existing_data_is_bit_identical_to_the_read_only_implementation(make_synthetic_dataset, tmp_path):
    import hashlib

    root = make_synthetic_dataset(tmp_path / "ds")
    kw = dict(split="seen", clip_length=5, support_size=2, support_length=4, objects_per_batch=2, seed=0)
    ds = EpisodicDataset(root, **kw)
    rb = TensorDictReplayBuffer(storage=EpisodicStorage(ds), sampler=EpisodicSampler(11),
                                collate_fn=EpisodicStorage.collate, batch_size=4)
    digest = hashlib.sha256()
    for rows in _GOLDEN_ROWS:
        batch = rb.sample()
        assert batch["index"].tolist() == rows
        _update(digest, batch)
    assert digest.hexdigest() == _GOLDEN_DIGESTS[0]
    ds = EpisodicDataset(root, **kw)
    for oids, queries, supports in _GOLDEN_DATASET_DRAWS:
        batch = ds.sample(4)
        assert batch["object_id"].tolist() == oids and batch["query", "start"].tolist() == queries
        assert batch["support", "start"].tolist() == supports
        _update(digest, batch)
    assert digest.hexdigest() == _GOLDEN_DIGESTS[1]
