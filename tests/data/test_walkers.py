"""The procedural action-free benchmark (evf-rl generate --catalogue walkers)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from evf_rl.data import EpisodicDataset, generate_dataset
from evf_rl.data.shards import open_shard
from evf_rl.data.walkers import WALKER_MOTIONS, WalkerStyle, person_styles, render_video


def test_style_is_hidden_in_a_frame_but_changes_the_motion():
    slow, fast = WalkerStyle(0.7, 1.0, 1.0, 1.0), WalkerStyle(1.3, 1.0, 1.0, 1.0)  # differ in frequency only
    va = render_video(slow, "boxing", 1, frames=30, image_size=32, rng=np.random.default_rng(3))
    vb = render_video(fast, "boxing", 1, frames=30, image_size=32, rng=np.random.default_rng(3))
    assert va.shape == (30, 3, 32, 32) and va.dtype == np.uint8
    assert np.array_equal(va[0], vb[0]) and not np.array_equal(va[1:], vb[1:])  # one frame cannot tell them apart
    energy = [np.abs(np.diff(v.astype(int), axis=0)).mean() for v in (va, vb)]
    assert energy[1] > energy[0]  # the faster gesture moves more between frames
    again = render_video(slow, "boxing", 1, frames=30, image_size=32, rng=np.random.default_rng(3))
    assert np.array_equal(va, again)  # seeded: the same bytes
    assert len(person_styles(0)) == 25 and person_styles(0) == person_styles(0) != person_styles(1)
    with pytest.raises(ValueError, match="motion"):
        render_video(slow, "juggling", 1)


def test_scenarios_differ_visibly():
    style = person_styles(0)[0]
    means = [render_video(style, "boxing", k, frames=2, image_size=32).mean() for k in (1, 2, 3, 4)]
    assert means[3] < 100 < means[0]  # d4 is the dark scene


def test_dataset_layout_split_and_resume(tmp_path):
    out = tmp_path / "walkers"
    manifest = generate_dataset(out, catalogue="walkers", objects=17, frames_per_video=6, image_size=16,
                                progress=False)
    assert len(manifest["shards"]) == 17 * len(WALKER_MOTIONS)
    oid = 16 * len(WALKER_MOTIONS) + WALKER_MOTIONS.index("running")  # person 17: a test person
    shard = open_shard(out, oid, verify=True)
    assert shard.split == "unseen" and shard.spec["action"] == "running" and shard.spec["person"] == 17
    assert shard.arrays["action"].shape == (24, 0)
    assert np.flatnonzero(shard.arrays["segment_start"]).tolist() == [0, 6, 12, 18]  # 4 videos (scenarios)
    assert len(shard.spec["hidden_properties"]) == 4
    assert generate_dataset(out, catalogue="walkers", objects=17, frames_per_video=6, image_size=16,
                            progress=False)["shards"] == manifest["shards"]
    with pytest.raises(ValueError, match="other settings"):
        generate_dataset(out, catalogue="walkers", objects=17, frames_per_video=8, image_size=16, progress=False)
    ds = EpisodicDataset(out, split="unseen", clip_length=4, support_size=2, support_length=4,
                         support_exclude="video", seed=0)
    batch = ds.sample(2)
    assert batch["object_properties"].shape == (2, 4) and batch["query", "action"].shape == (2, 4, 0)


def test_cli_generate_walkers(tmp_path):
    done = subprocess.run([sys.executable, "-m", "evf_rl.cli", "generate", "--catalogue", "walkers", "--objects", "2",
                           "--frames-per-video", "4", "--image-size", "16", "--no-progress", "--out",
                           str(tmp_path / "w")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "12 objects" in done.stdout


def test_the_swap_partner_of_a_video_group_is_another_persons(tmp_path):
    from evf_rl.evaluation.clips import swap_partners

    out = tmp_path / "walkers"
    generate_dataset(out, catalogue="walkers", objects=19, frames_per_video=6, image_size=16, progress=False)
    ds = EpisodicDataset(out, split="unseen", clip_length=4, support_size=0)
    twin_of, random_of = swap_partners(ds, support_size=1, support_length=4, seed=0, objects=ds.object_ids)
    assert all(t is None for t in twin_of.values())  # no look-alikes among video groups
    for o, r in random_of.items():
        assert r is not None and ds.spec(r)["person"] != ds.spec(o)["person"]


def test_cli_trains_and_evaluates_action_free_evf_and_the_style_oracle(tmp_path):
    """walkers through the normal commands: EVF and the oracle (c = the person's true style), no actions."""
    import json

    data = tmp_path / "walkers"
    generate_dataset(data, catalogue="walkers", objects=18, frames_per_video=12, image_size=32, progress=False)
    run = [sys.executable, "-m", "evf_rl.cli"]
    for kind, extra in (("evf", []), ("oracle", ["--oracle-frame", "object"])):
        done = subprocess.run([*run, "train", "--data", str(data), "--model", kind, "--preset", "debug", "--steps", "2",
                               "--threads", "1", *extra, "--out", str(tmp_path / kind)], capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]
    config = json.loads((tmp_path / "oracle" / "config.json").read_text())
    assert config["model"]["kind"] == "oracle" and config["model"]["oracle_frame"] == "object"
    done = subprocess.run([*run, "evaluate", "--data", str(data), "--runs", str(tmp_path / "evf"), str(tmp_path / "oracle"),
                           "--split", "unseen", "--samples", "2", "--horizon", "3", "--clips-per-object", "1",
                           "--support-size", "1", "--support-length", "5", "--finetune-steps", "0", "--threads", "1",
                           "--no-progress", "--out", str(tmp_path / "eval")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert {"EVF", "oracle", "copy-last-frame"} <= set(results["methods"])
    # the 2 test persons' 12 groups; the swap gives each one the other person's context (videos or style)
    assert len(results["clips"]) == 12
    assert {"EVF", "oracle"} <= set(results["swap"]["methods"])
    assert len(results["swap"]["random_of"]) == 12 and all(v is not None for v in results["swap"]["random_of"].values())
