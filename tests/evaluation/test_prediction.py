"""Tests for evf_rl.evaluation.prediction (``evf-rl evaluate``): tiny real runs, end to end."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch
from PIL import Image

from evf_rl.evaluation.prediction import (
    _methods_from_runs,
    add_arguments,
    evaluate_prediction,
    main,
    select_clips,
)

KW = dict(samples=3, horizon=6, clips_per_object=1, support_size=2, finetune_steps=2, progress=False)
ALL = ["EVF", "SAVP", "SAVP-F", "SAVP-MAML", "copy-last-frame"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from evf_rl.config import preset
    from evf_rl.data.synthetic import write_synthetic_dataset
    from evf_rl.training import train

    root = tmp_path_factory.mktemp("prediction")
    data = write_synthetic_dataset(root / "data", objects=5, unseen=2, pushes_per_object=4, image_size=32)
    runs = {}
    for kind in ("evf", "savp"):
        cfg = preset("debug", model=kind)
        cfg.log.gif_every = 0
        train(cfg, data=data, out=root / kind, steps=2, progress=False)
        runs[kind] = root / kind
    # A SAVP-MAML run: the SAVP checkpoint re-labelled as first-order-MAML meta-trained (the label
    # and the finetuning path depend only on the checkpoint's config; MAML training is tested elsewhere).
    state = torch.load(runs["savp"] / "checkpoint.pt", weights_only=True)
    state["config"]["meta"]["algorithm"] = "fomaml"
    (root / "maml").mkdir()
    torch.save(state, root / "maml" / "checkpoint.pt")
    runs["maml"] = root / "maml"
    res = evaluate_prediction(data, [runs["evf"], runs["savp"], runs["maml"]], out=root / "out", **KW)
    return {"root": root, "data": data, "runs": runs, "res": res}


def test_outputs_exist_and_parse(setup):
    out = setup["root"] / "out"
    res = json.loads((out / "results.json").read_text())
    assert list(res["methods"]) == ALL
    p = res["protocol"]
    assert (p["num_samples"], p["horizon"], p["context_frames"], p["clip_length"]) == (3, 6, 2, 8)
    assert (p["objects"], p["clips"], p["support_size"], p["support_length"], p["seed"]) == (2, 2, 2, 5, 0)
    assert res["wall_time_s"] > 0
    for label, e in res["methods"].items():
        assert e["wall_time_s"] > 0
        assert e["num_samples"] == (1 if label == "copy-last-frame" else 3)
        for k in ("psnr", "ssim", "lpips"):
            m = e["metrics"][k]
            assert len(m["per_step_mean"]) == len(m["per_step_se"]) == 6
            assert m["mean"] == pytest.approx(np.mean(m["per_step_mean"]))
            assert m["last"] == m["per_step_mean"][-1]
            assert m["mean_se"] is not None and m["last_se"] is not None
    assert res["methods"]["SAVP-F"]["finetune_time_s"] > 0 and res["methods"]["SAVP"]["finetune_time_s"] == 0
    table = (out / "results.md").read_text()
    assert "| method | PSNR mean | PSNR last | SSIM mean | SSIM last | LPIPS mean | LPIPS last |" in table
    for label in ALL:
        assert f"| {label} |" in table
    assert "±" in table
    for name in ("curves.png", "tsne.png"):
        with Image.open(out / name) as im:
            assert im.format == "PNG" and im.size[0] > 100
    with Image.open(out / "predictions.gif") as im:
        assert im.n_frames == 8  # the whole clip: 2 context + 6 predicted frames
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_clips_disjoint_and_shared(setup):
    res = setup["res"]
    length = res["protocol"]["clip_length"]
    for clip in res["clips"]:
        s_starts = res["support"][str(clip["object_id"])]
        windows = [(s, s + 5) for s in s_starts] + [(clip["start"], clip["start"] + length)]
        frames = np.concatenate([np.arange(a, b) for a, b in windows])
        assert len(set(frames.tolist())) == len(frames), "support and query clips must be disjoint"
        assert clip["start"] + length <= 48
    for e in res["methods"].values():
        for k in ("psnr", "ssim", "lpips"):
            assert len(e["per_clip"][k]["best"]) == len(res["clips"])


def test_copy_last_frame_matches_direct_computation(setup):
    from evf_rl.data import EpisodicDataset
    from evf_rl.evaluation.metrics import psnr

    res = setup["res"]
    ds = EpisodicDataset(setup["data"], split="unseen", clip_length=8, support_size=0)
    oids = [c["object_id"] for c in res["clips"]]
    td = ds.load(oids, [c["start"] for c in res["clips"]], clip_length=8)
    px = td["query", "pixels"].float() / 255
    pred = px[:, 1:2].expand(-1, 6, -1, -1, -1)  # last context frame (index 1) repeated
    direct = psnr(pred, px[:, 2:], max_db=100.0).double().mean(1)
    got = torch.tensor(res["methods"]["copy-last-frame"]["per_clip"]["psnr"]["best"], dtype=torch.float64)
    torch.testing.assert_close(got, direct, rtol=1e-5, atol=1e-4)


def test_best_of_n_at_least_single_sample(setup):
    # The first sample is among the N, so best >= single up to float32 jitter (the metrics are
    # computed in batches of different composition).
    tol = 1e-6
    for label, e in setup["res"]["methods"].items():
        pc = e["per_clip"]
        for k in ("psnr", "ssim"):
            assert all(b >= s - tol for b, s in zip(pc[k]["best"], pc[k]["single"])), (label, k)
        assert all(b <= s + tol for b, s in zip(pc["lpips"]["best"], pc["lpips"]["single"])), (label, pc["lpips"])
        if label == "copy-last-frame":
            assert pc["psnr"]["best"] == pc["psnr"]["single"]


def test_retrieval_keys(setup):
    r = setup["res"]["retrieval"]["EVF"]
    for key in ("same_object", "same_family", "chance_same_object", "chance_same_family", "num_queries"):
        assert key in r
    assert 0.0 <= r["same_object"] <= 1.0
    assert r["num_embeddings"] == 8  # 2 objects x 4 disjoint support sets of 2 x 5 frames
    assert r["chance_same_object"] == pytest.approx(3 / 7)


def test_cli_main_repeats_identically(setup, tmp_path):
    """A second run through the CLI entry point: same clips, identical numbers; no EVF -> noted skip."""
    parser = add_arguments(argparse.ArgumentParser())
    args = parser.parse_args([
        "--data", str(setup["data"]), "--runs", str(setup["runs"]["evf"]), str(setup["runs"]["savp"]),
        "--out", str(tmp_path / "cli"), "--samples", "3", "--horizon", "6", "--clips-per-object", "1",
        "--support-size", "2", "--finetune-steps", "2", "--methods", "SAVP-F", "copy-last-frame",
        "--no-progress",
    ])
    res = main(args)
    assert isinstance(res, dict) and list(res["methods"]) == ["SAVP-F", "copy-last-frame"]
    first = setup["res"]
    assert res["clips"] == first["clips"] and res["support"] == first["support"]
    for label in ("SAVP-F", "copy-last-frame"):
        assert res["methods"][label]["per_clip"] == first["methods"][label]["per_clip"]
        assert res["methods"][label]["metrics"] == first["methods"][label]["metrics"]
    assert "note" in res["retrieval"] and any("no EVF" in n for n in res["notes"])
    assert not (tmp_path / "cli" / "tsne.png").exists()
    assert json.loads((tmp_path / "cli" / "results.json").read_text())["methods"].keys() == res["methods"].keys()


def test_labels_and_method_filter(setup):
    runs = setup["runs"]
    methods = _methods_from_runs([runs["savp"], runs["evf"], runs["maml"]], device=torch.device("cpu"))
    assert [m.label for m in methods] == ["SAVP", "SAVP-F", "EVF", "SAVP-MAML"]
    twice = _methods_from_runs([runs["savp"], runs["maml"], runs["savp"]], device=torch.device("cpu"))
    assert [m.label for m in twice] == ["SAVP (savp)", "SAVP-F (savp)", "SAVP-MAML", "SAVP (savp) #2",
                                        "SAVP-F (savp) #2"]
    with pytest.raises(ValueError, match="unknown"):
        evaluate_prediction(setup["data"], [runs["savp"]], out=setup["root"] / "bad", methods=["EVF"], **KW)


def test_select_clips_deterministic_and_disjoint(tiny_dataset):
    from evf_rl.data import EpisodicDataset

    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=10, support_size=0)
    kw = dict(clip_length=8, support_size=3, support_length=6, clips_per_object=3)
    s1, q1, skipped = select_clips(ds, seed=3, **kw)
    s2, q2, _ = select_clips(ds, seed=3, **kw)
    _, q3, _ = select_clips(ds, seed=4, **kw)
    assert not skipped and sorted(q1) == ds.object_ids
    assert all(np.array_equal(q1[o], q2[o]) and np.array_equal(s1[o], s2[o]) for o in q1)
    assert any(not np.array_equal(q1[o], q3[o]) for o in q1)
    for o in q1:
        assert s1[o].tolist() == [0, 6, 12] and len(q1[o]) == 3
        frames = [f for s in s1[o] for f in range(s, s + 6)] + [f for q in q1[o] for f in range(q, q + 8)]
        assert len(frames) == len(set(frames)) and max(frames) < ds.num_frames(o)
    _, q_big, skipped_big = select_clips(ds, clip_length=40, support_size=3, support_length=6, clips_per_object=1)
    assert not q_big and set(skipped_big) == set(ds.object_ids)  # 18 + 40 frames do not fit in 48


def test_spec_labels_objectspec_and_dict_fallback():
    from evf_rl.envs.objects import ObjectSpec
    from evf_rl.evaluation.prediction import _spec_labels

    spec = ObjectSpec(name="b", family="box", params={"width": 0.08, "length": 0.05},
                      rgba=(0.8, 0.2, 0.2, 1.0), weights=[(0.02, 0.0, 0.1)])
    square = {"name": "s", "family": "square", "params": {"side": 0.05}, "gain": 0.7, "weights": [],
              "mass": 0.7, "friction": 0.0}

    class Fake:
        def spec(self, oid):
            return spec.to_dict() if oid == 0 else square

    box = _spec_labels(Fake(), 0)
    assert box["family"] == "box"
    assert box["centre-of-mass offset (mm)"] == pytest.approx(5.0)  # 0.1 kg at 2 cm on a 0.3 kg body
    assert box["extra mass (kg)"] == pytest.approx(0.1)
    sq = _spec_labels(Fake(), 1)
    assert sq["family"] == "square" and sq["gain"] == 0.7 and sq["extra mass (kg)"] == 0.0
