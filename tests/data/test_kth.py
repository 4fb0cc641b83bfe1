"""evf-rl prepare-kth on a synthetic KTH folder in the real naming scheme (tiny AVIs written here)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from evf_rl.data import EpisodicDataset, read_manifest  # noqa: E402
from evf_rl.data.kth import KTH_ACTIONS, KTHError, find_kth_videos, prepare_kth, read_sequences  # noqa: E402

# (person, action, scenario) -> frames; person 17 is a test person
VIDEOS = {(1, "boxing", 1): 14, (1, "boxing", 2): 12, (1, "walking", 1): 20, (17, "boxing", 1): 11,
          (17, "boxing", 3): 13}
SEQUENCES = "person01_boxing_d1\t\tframes\t1-6, 7-14\n\nperson17_boxing_d3\t\tframes\t2-12\n"


def _write_avi(path, frames: int, level: int) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (160, 120))
    assert writer.isOpened()
    for i in range(frames):
        frame = np.full((120, 160, 3), level, np.uint8)
        frame[40:80, 20 + 4 * i:50 + 4 * i] = 230  # a bright block moving right
        writer.write(frame)
    writer.release()


@pytest.fixture(scope="module")
def kth_src(tmp_path_factory):
    src = tmp_path_factory.mktemp("kth")
    for (person, action, scenario), n in VIDEOS.items():
        folder = src / action
        folder.mkdir(exist_ok=True)
        _write_avi(folder / f"person{person:02d}_{action}_d{scenario}_uncomp.avi", n, level=20 + 10 * scenario)
    (src / "00sequences.txt").write_text(SEQUENCES)
    return src


def test_sequences_file_parses_ranges_and_refuses_bad_ones(tmp_path):
    path = tmp_path / "00sequences.txt"
    path.write_text(SEQUENCES)
    assert read_sequences(path) == {"person01_boxing_d1": ((1, 6), (7, 14)), "person17_boxing_d3": ((2, 12),)}
    path.write_text("person01_boxing_d1\t\tframes\t1-x\n")
    with pytest.raises(KTHError, match="00sequences.txt:1"):
        read_sequences(path)


def test_converter_groups_splits_and_frame_ranges_match_the_folder(kth_src, tmp_path):
    out = tmp_path / "kth"
    manifest = prepare_kth(kth_src, out, image_size=16, progress=False)
    boxing, walking = KTH_ACTIONS.index("boxing"), KTH_ACTIONS.index("walking")
    groups = {int(k): v for k, v in manifest["groups"].items()}
    assert set(groups) == {0 * 6 + boxing, 0 * 6 + walking, 16 * 6 + boxing}  # one group per (person, action)
    assert groups[boxing]["split"] == "seen" and groups[16 * 6 + boxing]["split"] == "unseen"
    assert groups[boxing]["videos"] == ["person01_boxing_d1_uncomp.avi", "person01_boxing_d2_uncomp.avi"]

    from evf_rl.data.shards import open_shard

    shard = open_shard(out, boxing, verify=True)
    assert shard.arrays["pixels"].shape == (14 + 12, 3, 16, 16) and shard.arrays["action"].shape == (26, 0)
    # d1 in its two listed sequences, d2 whole: segments start at 0, 6 and 14
    assert np.flatnonzero(shard.arrays["segment_start"]).tolist() == [0, 6, 14]
    assert shard.arrays["push_index"].tolist() == [0] * 14 + [1] * 12  # the video index
    assert [(v["scenario"], v["start"], v["frames"]) for v in shard.meta["videos"]] == [(1, 0, 14), (2, 14, 12)]
    assert (shard.arrays["pixels"][:, 0] == shard.arrays["pixels"][:, 2]).all()  # gray repeated to 3 channels
    test = open_shard(out, 16 * 6 + boxing)
    assert len(test) == 11 + 11  # d3 keeps frames 2-12 only
    assert [v["ranges"] for v in test.meta["videos"]] == [[[1, 11]], [[2, 12]]]

    ds = EpisodicDataset(out, split="seen", clip_length=3, support_size=1, support_length=3, image_size=8)
    batch = ds.sample(3, generator=0)
    assert ds.action_dim == 0 and batch["query", "action"].shape == (3, 3, 0)
    assert batch["query", "pixels"].shape == (3, 3, 3, 8, 8) and "object_properties" not in batch.keys()


def test_converter_resumes_and_names_an_unreadable_file(kth_src, tmp_path):
    out = tmp_path / "kth"
    prepare_kth(kth_src, out, image_size=16, progress=False)
    before = read_manifest(out)["shards"]
    assert prepare_kth(kth_src, out, image_size=16, progress=False)["shards"] == before  # kept, not rewritten
    with pytest.raises(ValueError, match="another dataset"):
        prepare_kth(kth_src, out, image_size=32, progress=False)
    broken = tmp_path / "broken" / "boxing"
    broken.mkdir(parents=True)
    (broken / "person02_boxing_d1_uncomp.avi").write_bytes(b"not a video")
    with pytest.raises(KTHError, match="person02_boxing_d1_uncomp.avi"):
        prepare_kth(broken.parent, tmp_path / "out2", image_size=16, progress=False)
    with pytest.raises(KTHError, match="no AVI"):
        find_kth_videos(tmp_path / "kth")  # a folder without KTH videos


def test_cli_prepare_kth_then_train_and_evaluate_action_free_models(kth_src, tmp_path):
    out = tmp_path / "kth"
    run = [sys.executable, "-m", "evf_rl.cli"]
    done = subprocess.run([*run, "prepare-kth", "--src", str(kth_src), "--out", str(out), "--image-size", "32",
                           "--no-progress"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "3 (person, action) groups (2 train, 1 test)" in done.stdout
    bad = subprocess.run([*run, "prepare-kth", "--src", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "nowhere" in bad.stderr
    for kind in ("savp", "evf"):  # action_dim = 0 through the normal commands
        done = subprocess.run([*run, "train", "--data", str(out), "--model", kind, "--preset", "debug", "--steps", "2",
                               "--threads", "1", "--out", str(tmp_path / kind)], capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr
    done = subprocess.run([*run, "evaluate", "--data", str(out), "--runs", str(tmp_path / "savp"), str(tmp_path / "evf"),
                           "--split", "unseen", "--samples", "2", "--horizon", "3", "--clips-per-object", "1",
                           "--support-size", "1", "--support-length", "5", "--finetune-steps", "1", "--threads", "1",
                           "--no-progress", "--out", str(tmp_path / "eval")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    import json

    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert {"EVF", "SAVP", "SAVP-F", "copy-last-frame"} <= set(results["methods"])


def test_support_from_the_groups_other_videos(kth_src, tmp_path):
    out = tmp_path / "kth"
    prepare_kth(kth_src, out, image_size=16, progress=False)
    from evf_rl.data.shards import open_shard

    ds = EpisodicDataset(out, split="seen", clip_length=4, support_size=1, support_length=4, seed=0,
                         support_exclude="video")
    video = {oid: np.asarray(open_shard(out, oid).arrays["push_index"]) for oid in ds.object_ids}
    multi = [oid for oid in ds.object_ids if len(set(video[oid])) > 1]
    ds_multi = EpisodicDataset(out, split="seen", clip_length=4, support_size=1, support_length=4, seed=0,
                               support_exclude="video")
    ds_multi.object_ids = multi  # the one-video group cannot serve another video's support
    for _ in range(20):
        oids, qs, ss = ds_multi.draw(2)
        for oid, q, s in zip(oids, qs, ss):
            assert set(video[oid][q:q + 4]).isdisjoint(video[oid][s[0]:s[0] + 4])  # never the query's video
    with pytest.raises(ValueError, match="support_exclude"):
        EpisodicDataset(out, split="seen", clip_length=4, support_size=1, support_exclude="person")


def test_kth_preset_is_the_papers_action_free_setting():
    from evf_rl.config import preset

    cfg = preset("kth", model="evf")
    assert (cfg.model.context_frames, cfg.data.clip_length, cfg.model.image_size) == (10, 20, 64)
    assert cfg.data.support_exclude == "video" and cfg.data.support_size == 3


def test_evaluation_queries_avoid_the_support_sets_videos(kth_src, tmp_path):
    from evf_rl.data.shards import open_shard
    from evf_rl.evaluation.clips import select_clips

    out = tmp_path / "kth"
    prepare_kth(kth_src, out, image_size=16, progress=False)
    boxing = KTH_ACTIONS.index("boxing")
    video = np.asarray(open_shard(out, boxing).arrays["push_index"])
    for exclude, may_share in (("query", True), ("video", False)):
        ds = EpisodicDataset(out, split="seen", clip_length=3, support_size=0, support_exclude=exclude)
        shared = False
        for seed in range(10):
            support, queries, _ = select_clips(ds, clip_length=3, support_size=1, support_length=3,
                                               clips_per_object=2, seed=seed)
            s_videos = {int(v) for s in support[boxing] for v in video[s:s + 3]}
            q_videos = {int(v) for q in queries[boxing] for v in video[q:q + 3]}
            shared |= bool(s_videos & q_videos)
        assert shared == may_share  # with "video", never a query in a video the support set touches
