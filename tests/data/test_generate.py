"""Dataset generation: contents, determinism, resume, workers, CLI."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from evf_rl.data.generate import generate_dataset, simulate_object, simulate_objects
from evf_rl.data.shards import ARRAY_NAMES, open_shard, read_manifest, shard_dir
from evf_rl.envs.objects import ObjectSpec, catalogue
from evf_rl.envs.pushing import FRAMES_PER_PUSH, VIEW_SIZE, pusher_mask_from_xy

KW = dict(objects=2, pushes_per_object=3, image_size=16, seed=5, progress=False)


def load(root) -> dict[int, dict[str, np.ndarray]]:
    return {oid: {k: np.array(v) for k, v in open_shard(root, oid, verify=True).arrays.items()}
            for oid in sorted(int(k) for k in read_manifest(root)["shards"])}


def assert_same(a, b) -> None:
    assert a.keys() == b.keys()
    for oid in a:
        for name in ARRAY_NAMES:
            np.testing.assert_array_equal(a[oid][name], b[oid][name], err_msg=f"object {oid} {name}")


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    root = tmp_path_factory.mktemp("base")
    generate_dataset(root, workers=1, **KW)
    return root, load(root)


def test_end_to_end_contents(baseline):
    root, data = baseline
    manifest = read_manifest(root)
    assert manifest["seed"] == 5 and manifest["pushes_per_object"] == 3 and manifest["frames_per_push"] == 12
    assert sorted(manifest["shards"]) == ["0000", "0001"] and "mujoco" in manifest["versions"]
    for oid, a in data.items():
        shard = open_shard(root, oid)
        assert ObjectSpec.from_dict(shard.spec) == catalogue().objects[oid]
        assert shard.meta["split"] == "seen"
        n = 3 * FRAMES_PER_PUSH
        assert a["pixels"].shape == (n, 3, 16, 16) and a["pixels"].dtype == np.uint8
        assert a["segment_start"][0] and a["segment_start"].sum() == 1 + shard.meta["num_recentres"]
        np.testing.assert_array_equal(a["push_index"], np.repeat(np.arange(3), FRAMES_PER_PUSH))
        assert np.all(np.abs(a["action"]) <= 1.0)
        np.testing.assert_array_equal(a["pusher_mask"], pusher_mask_from_xy(torch.from_numpy(a["pusher_pos"]), 16))
        # action[t][:2] is the pusher position at t+1 (nominal; the servo lags a few mm)
        inside = np.arange(n - 1) % FRAMES_PER_PUSH != FRAMES_PER_PUSH - 1
        err = a["action"][:-1, :2] * VIEW_SIZE / 2 - a["pusher_pos"][1:]
        assert np.abs(err[inside]).max() < 5e-3
        # the pusher teleports between pushes: action[11] points to the next push's start
        np.testing.assert_allclose(a["action"][11, :2] * VIEW_SIZE / 2, a["pusher_pos"][12], atol=1e-5)
        assert np.all(a["action"][11, 2:] == 0)
        for p in range(3):  # every push moves the object and changes the picture
            f = slice(p * FRAMES_PER_PUSH, (p + 1) * FRAMES_PER_PUSH)
            pose = a["object_pose"][f]
            assert np.hypot(*(pose[-1, :2] - pose[0, :2])) > 0.003
            assert (a["pixels"][f][0] != a["pixels"][f][-1]).any()


def test_same_seed_same_shards_other_seed_differs(baseline, tmp_path):
    _, data = baseline
    generate_dataset(tmp_path / "again", workers=1, **KW)
    assert_same(data, load(tmp_path / "again"))
    generate_dataset(tmp_path / "other", workers=1, **{**KW, "seed": 6})
    assert not np.array_equal(load(tmp_path / "other")[0]["object_pose"], data[0]["object_pose"])


def test_resume_completes_missing_and_replaces_corrupt_shards(baseline, tmp_path):
    root0, data = baseline
    root = tmp_path / "resumed"
    shutil.copytree(root0, root)
    shutil.rmtree(shard_dir(root, 1))  # killed before object 1 was written ...
    stale = root / "shards" / ".tmp-0001-999999"  # ... while writing it (pid 999999 is not alive)
    stale.mkdir()
    (stale / "pixels.npy").write_bytes(b"partial")
    with open(shard_dir(root, 0) / "pusher_pos.npy", "r+b") as f:  # and a bit flip in object 0
        f.seek(-3, os.SEEK_END)
        f.write(b"\x00\x01\x02")
    generate_dataset(root, workers=1, **KW)
    assert not stale.exists()
    assert_same(data, load(root))
    assert read_manifest(root)["shards"] == read_manifest(root0)["shards"]


def test_rerun_with_other_settings_is_refused(baseline):
    root, _ = baseline
    with pytest.raises(ValueError, match="image_size"):
        generate_dataset(root, workers=1, **{**KW, "image_size": 32})


def test_a_dataset_is_never_completed_or_merged_across_simulator_releases(baseline, tmp_path):
    """Another MuJoCo release simulates the same seed's pushes differently: its shards are other data."""
    import json
    from importlib.metadata import version

    import mujoco

    from evf_rl.data.generate import merge_datasets

    root, _ = baseline
    versions = read_manifest(root)["versions"]
    assert versions["mujoco"] == mujoco.__version__ and versions["dm_control"] == version("dm-control")
    older = tmp_path / "older"
    shutil.copytree(root, older)
    manifest = json.loads((older / "manifest.json").read_text())
    manifest["versions"]["mujoco"] = "0.0.1"  # as written by another install
    (older / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"versions\.mujoco.*0\.0\.1"):
        generate_dataset(older, workers=1, **KW)
    with pytest.raises(ValueError, match="versions.mujoco"):
        merge_datasets(tmp_path / "merged", [root, older])
    manifest["versions"]["mujoco"] = "unknown"  # not recorded: nothing to compare
    (older / "manifest.json").write_text(json.dumps(manifest))
    generate_dataset(older, workers=1, **KW)
    assert read_manifest(older)["versions"]["mujoco"] == mujoco.__version__


def test_simulate_object_is_the_physics_stage_of_a_shard(baseline):
    _, data = baseline
    spec = catalogue().objects[1]
    arrays, poses, pusher = simulate_object(spec, rng=np.random.default_rng(np.random.SeedSequence([5, 1])),
                                            num_pushes=3, image_size=16)
    assert sorted(arrays) == sorted(set(ARRAY_NAMES) - {"pixels", "pusher_mask"})
    for name, value in arrays.items():
        np.testing.assert_array_equal(value, data[1][name], err_msg=name)
    assert poses.dtype == pusher.dtype == np.float64 and poses.shape == (3 * FRAMES_PER_PUSH, 3)
    np.testing.assert_array_equal(poses.astype(np.float32), data[1]["object_pose"])
    np.testing.assert_array_equal(pusher.astype(np.float32), data[1]["pusher_pos"])
    drawn = simulate_objects([(1, spec)], num_pushes=3, seed=5, image_size=16)[1]
    np.testing.assert_array_equal(drawn["pixels"], data[1]["pixels"])


def test_workers_do_not_change_the_data(baseline, tmp_path):
    _, data = baseline
    generate_dataset(tmp_path / "w2", workers=2, **KW)
    assert_same(data, load(tmp_path / "w2"))


def test_cli_module(tmp_path):
    out = tmp_path / "cli"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    cmd = [sys.executable, "-m", "evf_rl.data.generate", "--out", str(out), "--split", "unseen", "--objects", "1",
           "--pushes-per-object", "2", "--image-size", "16", "--workers", "1", "--seed", "1", "--no-progress"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=Path(__file__).parents[2])
    assert proc.returncode == 0, proc.stderr[-2000:]
    first_unseen = catalogue().split("unseen")[0]
    shard = open_shard(out, first_unseen, verify=True)
    assert len(shard) == 2 * FRAMES_PER_PUSH and shard.meta["split"] == "unseen"


def test_jobs_are_handed_out_most_expensive_first():
    from evf_rl.data.generate import _physics_cost, _schedule

    cat = catalogue()
    ids = list(range(70))
    costs = [_physics_cost(cat.objects[i]) for i in ids]
    assert max(costs) > 1.5 * min(costs)  # omni objects cost about twice a box
    order = _schedule(ids, costs)
    assert sorted(order) == ids
    ordered = [costs[o] for o in order]
    assert ordered == sorted(ordered, reverse=True) and cat.objects[order[0]].family == "omni"
    assert _schedule([], []) == []


def test_parts_generated_apart_merge_into_the_single_run(baseline, tmp_path):
    from evf_rl.cli import main as cli_main
    from evf_rl.data.generate import merge_datasets

    root, data = baseline
    parts = [tmp_path / f"part{i}" for i in range(2)]
    for i, part in enumerate(parts):
        generate_dataset(part, workers=1, num_shards=2, shard_index=i, **KW)
        assert len(read_manifest(part)["shards"]) == 1  # disjoint halves of the 2 objects
    assert set(read_manifest(parts[0])["shards"]).isdisjoint(read_manifest(parts[1])["shards"])
    rc = cli_main(["generate", "--out", str(tmp_path / "merged"), "--merge", *map(str, parts)])
    assert rc == 0
    merged, single = read_manifest(tmp_path / "merged"), read_manifest(root)
    assert {k: e["sha256"] for k, e in merged["shards"].items()} == {k: e["sha256"] for k, e in single["shards"].items()}
    assert merged["object_ids"] == single["object_ids"]
    assert_same(data, load(tmp_path / "merged"))
    merge_datasets(tmp_path / "merged", parts)  # a rerun (e.g. after a kill) keeps the complete shards
    other = tmp_path / "other-seed"
    generate_dataset(other, workers=1, **{**KW, "seed": 6, "objects": 1})
    with pytest.raises(ValueError, match="other settings"):
        merge_datasets(tmp_path / "bad", [parts[0], other])
    with pytest.raises(ValueError, match="shard_index"):
        generate_dataset(tmp_path / "x", num_shards=2, shard_index=2, **KW)


def test_objects_chosen_by_id_are_the_shards_of_the_whole_run(baseline, tmp_path):
    from evf_rl.cli import main as cli_main

    root, data = baseline
    one = catalogue().split("all")[1]
    assert cli_main(["generate", "--out", str(tmp_path / "one"), "--object-ids", str(one), "--pushes-per-object", "3",
                     "--image-size", "16", "--seed", "5", "--workers", "1", "--no-progress"]) == 0
    chosen = read_manifest(tmp_path / "one")
    assert chosen["object_ids"] == [one]
    assert {k: e["sha256"] for k, e in chosen["shards"].items()} == \
        {k: e["sha256"] for k, e in read_manifest(root)["shards"].items() if e["object_id"] == one}
    with pytest.raises(ValueError, match="not both"):
        generate_dataset(tmp_path / "x", object_ids=(one,), **KW)
    with pytest.raises(ValueError, match=r"object ids \[999\]"):
        generate_dataset(tmp_path / "x", object_ids=(999,), **{**KW, "objects": None})


@pytest.fixture(scope="module")
def paired(paired_twins_dataset):
    root, pairs = paired_twins_dataset
    return root, pairs, load(root)


def test_paired_twins_start_every_segment_alike_and_then_diverge(paired):
    root, pairs, data = paired
    f = FRAMES_PER_PUSH
    assert read_manifest(root)["paired_twins"] == 2
    for a, b in pairs:
        assert open_shard(root, a).meta["paired_twins"] == 2
        for x in (a, b):
            np.testing.assert_array_equal(np.flatnonzero(data[x]["segment_start"]), [0, 2 * f])
        for first in (0, 2 * f):  # the same pose and the same first push, from the stream the twins share
            np.testing.assert_array_equal(data[a]["object_pose"][first], data[b]["object_pose"][first])
            np.testing.assert_array_equal(data[a]["pixels"][first], data[b]["pixels"][first])
            np.testing.assert_array_equal(data[a]["action"][first:first + f - 1], data[b]["action"][first:first + f - 1])
        # ... and the hidden properties move them apart within the push
        gap = np.abs(data[a]["object_pose"][f - 1, :2] - data[b]["object_pose"][f - 1, :2]).max()
        assert gap > 1e-3, (a, b, gap)
    (a, _), (c, _) = pairs  # other shapes draw from other streams
    assert not np.array_equal(data[a]["object_pose"][0], data[c]["object_pose"][0])


def test_paired_twins_is_a_setting_of_the_dataset(paired, tmp_path):
    root, pairs, _ = paired
    with pytest.raises(ValueError, match="paired_twins"):
        generate_dataset(root, objects=[o for pair in pairs for o in pair], pushes_per_object=4, image_size=32,
                         seed=5, progress=False, workers=1)
    with pytest.raises(ValueError, match="paired_twins must be >= 0"):
        generate_dataset(tmp_path / "bad", objects=1, paired_twins=-1, progress=False)


def test_pair_twins_batches_look_alike_pairs_under_the_same_pushes(paired, baseline):
    from evf_rl.data import EpisodicDataset

    root, pairs, data = paired
    ds = EpisodicDataset(root, split="all", clip_length=6, support_size=1, objects_per_batch=2, pair_twins=True,
                         batch_size=8, seed=0)
    drawn = set()
    for _ in range(10):
        td = ds.sample()
        oid, start = td["object_id"].numpy(), td["query", "start"].numpy()
        assert tuple(sorted(set(oid))) in pairs and list(oid[:4]) == [oid[0]] * 4 and list(oid[4:]) == [oid[4]] * 4
        np.testing.assert_array_equal(start[:4], start[4:])  # the twins' clips start at the same frames
        # within a segment's first push (frames 0-10 of its 24) the twins are pushed exactly alike
        first_push = start[:4] % (2 * FRAMES_PER_PUSH) + 6 <= FRAMES_PER_PUSH - 1
        np.testing.assert_array_equal(td["query", "action"][:4][first_push], td["query", "action"][4:][first_push])
        np.testing.assert_array_equal(td["twin_index"], [4, 5, 6, 7, 0, 1, 2, 3])  # for SetELBOLoss(twin_weight=)
        # the look-alike oracle control's input: the pair's mean properties, equal for both twins
        props, mean = td["object_properties"], td["look_alike_properties"]
        torch.testing.assert_close(mean, ((props + props[[4, 5, 6, 7, 0, 1, 2, 3]]) / 2).expand_as(mean))
        assert not torch.equal(props[0], props[4])
        drawn.add(tuple(sorted(set(oid))))
    assert drawn == set(pairs)
    with pytest.raises(ValueError, match="objects_per_batch must be even"):
        EpisodicDataset(root, split="all", clip_length=6, support_size=1, objects_per_batch=1, pair_twins=True)
    with pytest.raises(ValueError, match="even number of items"):
        ds.sample(7)
    # objects 0 and 1 look alike, but the baseline pushed each its own way
    with pytest.raises(ValueError, match="were not pushed alike"):
        EpisodicDataset(baseline[0], split="all", clip_length=6, support_size=1, objects_per_batch=2, pair_twins=True)
