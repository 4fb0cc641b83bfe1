"""Tests for evf_rl.evaluation.prediction (``evf-rl evaluate``): tiny real runs, end to end."""

from __future__ import annotations

import argparse
import json
import logging

import numpy as np
import pytest
import torch
from PIL import Image

from evf_rl.evaluation import clips, prediction, sampling
from evf_rl.evaluation.prediction import (
    _Method,
    _methods_from_runs,
    add_arguments,
    evaluate_prediction,
    main,
    select_clips,
)

KW = dict(samples=3, horizon=[3, 6], clips_per_object=2, support_size=2, finetune_steps=2, progress=False,
          bootstrap_resamples=200)
METRICS = ("psnr", "ssim", "lpips")
TWINS = {"4": 5, "5": 4, "6": 7, "7": 6}  # the synthetic squares come in look-alike pairs (2k, 2k + 1)


def _oracle_available() -> bool:
    """Whether ``make_world_model("oracle", ...)`` exists (the oracle model may not be in place yet)."""
    from evf_rl.modules import make_world_model

    try:
        make_world_model("oracle", action_dim=4, image_size=16, ngf=4, nef=4, context_dim=1, oracle_frame="object")
    except ValueError as err:
        if "kind" in str(err):
            return False
        raise
    return True


ORACLE = _oracle_available()
needs_oracle = pytest.mark.skipif(not ORACLE, reason="make_world_model('oracle', ...) is not available yet")
ALL = ["EVF", "SAVP", "SAVP-F", "SAVP-MAML"] + (["oracle"] if ORACLE else []) + ["copy-last-frame"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from evf_rl.config import preset
    from evf_rl.data import EpisodicDataset
    from evf_rl.data.synthetic import write_synthetic_dataset
    from evf_rl.training import train

    root = tmp_path_factory.mktemp("prediction")
    # 8 objects: 4 seen, 4 unseen (two look-alike pairs, so each unseen object has a twin and a
    # random non-twin partner in its split)
    data = write_synthetic_dataset(root / "data", objects=8, unseen=4, pushes_per_object=4, image_size=32)
    runs = {}
    for kind in ("evf", "savp") + (("oracle",) if ORACLE else ()):
        cfg = preset("debug", model=kind)
        cfg.log.gif_every = 0
        cfg.seed = 1  # seed 0 happens to initialise the debug-size experience encoder with all features dead
        if kind == "oracle" and EpisodicDataset(data, split="all", clip_length=5).properties_dim < 2:
            cfg.model.oracle_frame = "object"  # the synthetic squares have one hidden property (the gain)
        train(cfg, data=data, out=root / kind, steps=2, progress=False)
        runs[kind] = root / kind
    # A SAVP-MAML run: the SAVP checkpoint re-labelled as first-order-MAML meta-trained (the label
    # and the finetuning path depend only on the checkpoint's config; MAML training is tested elsewhere).
    state = torch.load(runs["savp"] / "checkpoint.pt", weights_only=True)
    state["config"]["meta"]["algorithm"] = "fomaml"
    (root / "maml").mkdir()
    torch.save(state, root / "maml" / "checkpoint.pt")
    runs["maml"] = root / "maml"
    order = [runs["evf"], runs["savp"], runs["maml"]] + ([runs["oracle"]] if ORACLE else [])
    res = evaluate_prediction(data=data, runs=order, out=root / "out", **KW)
    return {"root": root, "data": data, "runs": runs, "res": res, "order": order}


def test_outputs_exist_and_parse(setup):
    out = setup["root"] / "out"
    res = json.loads((out / "results.json").read_text())
    assert list(res["methods"]) == ALL
    p = res["protocol"]
    assert (p["num_samples"], p["horizon"], p["horizons"]) == (3, 6, [3, 6])
    assert (p["context_frames"], p["clip_length"]) == (2, 8)
    assert (p["objects"], p["clips"], p["support_size"], p["support_length"], p["seed"]) == (4, 8, 2, 5, 0)
    assert p["swap"] is True and p["bootstrap"] == {"num_resamples": 200, "confidence": 0.95, "seed": 0}
    assert res["wall_time_s"] > 0
    for label, e in res["methods"].items():
        assert e["wall_time_s"] > 0
        assert e["num_samples"] == (1 if label == "copy-last-frame" else 3)
        for group in ("metrics", "single_sample", "mean_over_n"):
            for k in METRICS:
                m = e[group][k]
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
    for heading in ("## Without selection by the ground truth", "## Paired differences to SAVP (single sample)",
                    "## Support swap"):
        assert heading in table
    assert "| EVF - SAVP | 2 + 6 | 8 |" in table and "| EVF - SAVP | 2 + 3 | 8 |" in table
    assert "| EVF - SAVP | PSNR | " in table and "| frame 1 | frames 2-3 | frames 4-6 |" in table
    for name in ("curves.png", "tsne.png", "paired_per_frame.png"):
        with Image.open(out / name) as im:
            assert im.format == "PNG" and im.size[0] > 100
    with Image.open(out / "predictions.gif") as im:
        assert im.n_frames == 8  # the whole clip: 2 context + 6 predicted frames
    assert set(res["files"]) >= {"results", "table", "curves", "predictions", "tsne", "paired_per_frame"}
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
    for o in {c["object_id"] for c in res["clips"]}:  # query clips of one object are disjoint too
        starts = sorted(c["start"] for c in res["clips"] if c["object_id"] == o)
        assert all(b - a >= length for a, b in zip(starts, starts[1:]))
    for e in res["methods"].values():
        for k in METRICS:
            for v in ("best", "single", "mean_over_n", "best_index"):
                assert len(e["per_clip"][k][v]) == len(res["clips"])
                for h in ("3", "6"):
                    assert len(e["horizons"][h]["per_clip"][k][v]) == len(res["clips"])


def test_copy_last_frame_matches_direct_computation(setup):
    from evf_rl.data import EpisodicDataset
    from evf_rl.evaluation.metrics import psnr

    res = setup["res"]
    ds = EpisodicDataset(setup["data"], split="unseen", clip_length=8, support_size=0)
    oids = [c["object_id"] for c in res["clips"]]
    td = ds.load(oids, [c["start"] for c in res["clips"]], clip_length=8)
    px = td["query", "pixels"].float() / 255
    pred = px[:, 1:2].expand(-1, 6, -1, -1, -1)  # last context frame (index 1) repeated
    direct = psnr(pred, px[:, 2:], max_db=100.0).double()
    pc = res["methods"]["copy-last-frame"]
    for variant in ("best", "single", "mean_over_n"):
        got = torch.tensor(pc["per_clip"]["psnr"][variant], dtype=torch.float64)
        torch.testing.assert_close(got, direct.mean(1), rtol=1e-5, atol=1e-4)
        got3 = torch.tensor(pc["horizons"]["3"]["per_clip"]["psnr"][variant], dtype=torch.float64)
        torch.testing.assert_close(got3, direct[:, :3].mean(1), rtol=1e-5, atol=1e-4)


def test_best_single_and_mean_over_n_are_ordered(setup):
    # The first sample is among the N and the mean lies between the worst and the best sample, so
    # best >= mean over N and best >= single (LPIPS: <=) up to float jitter.
    tol = 1e-9
    for label, e in setup["res"]["methods"].items():
        for h, block in [("6", e)] + list(e["horizons"].items()):
            pc = block["per_clip"]
            for k in METRICS:
                best, single, mean_n = (np.array(pc[k][v]) for v in ("best", "single", "mean_over_n"))
                sign = -1.0 if k == "lpips" else 1.0
                assert np.all(sign * (best - single) >= -tol), (label, h, k)
                assert np.all(sign * (best - mean_n) >= -tol), (label, h, k)
                assert all(0 <= i < e["num_samples"] for i in pc[k]["best_index"])
            if label == "copy-last-frame":
                assert pc["psnr"]["best"] == pc["psnr"]["single"] == pc["psnr"]["mean_over_n"]
    # the 3-frame single sample is the first 3 frames of the 6-frame one (the same predictions)
    for e in setup["res"]["methods"].values():
        six, three = e["single_sample"]["psnr"], e["horizons"]["3"]["single_sample"]["psnr"]
        assert three["per_step_mean"] == pytest.approx(six["per_step_mean"][:3])
        assert e["horizons"]["6"]["per_clip"] == e["per_clip"]


def test_paired_differences_to_savp(setup):
    res = setup["res"]
    paired = res["paired"]
    assert paired["reference"] == "SAVP" and paired["num_resamples"] == 200
    others = [lbl for lbl in ALL if lbl != "SAVP"]
    for h in ("3", "6"):
        for variant in ("single", "mean_over_n", "best"):
            for k in METRICS:
                block = paired["horizons"][h][variant][k]
                assert sorted(block) == sorted(f"{lbl} - SAVP" for lbl in others)
                for lbl in others:
                    d = block[f"{lbl} - SAVP"]
                    a = np.array(res["methods"][lbl]["horizons"][h]["per_clip"][k][variant])
                    b = np.array(res["methods"]["SAVP"]["horizons"][h]["per_clip"][k][variant])
                    assert d["n"] == 8 and d["confidence"] == 0.95
                    assert d["mean"] == pytest.approx(np.mean(a - b))
                    assert d["se"] == pytest.approx(np.std(a - b, ddof=1) / np.sqrt(8))
                    assert d["ci_low"] <= d["mean"] <= d["ci_high"]
    if ORACLE:
        share = paired["share_of_oracle_gain"]["6"]["single"]["psnr"]["EVF / oracle"]
        assert {"share", "ci_low", "ci_high", "gain", "oracle_gain", "stable", "n"} <= set(share)
        assert share["gain"] == pytest.approx(paired["horizons"]["6"]["single"]["psnr"]["EVF - SAVP"]["mean"])
    else:
        assert "note" in paired["share_of_oracle_gain"]


def test_paired_differences_by_predicted_frame(setup):
    """The single sample's value at every frame is kept per clip, and paired over clips frame by frame."""
    from evf_rl.evaluation.results_file import frame_windows

    assert frame_windows((3, 6)) == [(1, 1), (2, 3), (4, 6)] and frame_windows((1, 4)) == [(1, 1), (2, 4)]
    res = setup["res"]
    per_step = {lbl: {k: np.array(e["per_clip"][k]["single_per_step"]) for k in METRICS}
                for lbl, e in res["methods"].items()}
    for lbl, e in res["methods"].items():
        assert per_step[lbl]["psnr"].shape == (8, 6)  # clips x predicted frames, at the longest horizon
        assert per_step[lbl]["psnr"].mean(1) == pytest.approx(np.array(e["per_clip"]["psnr"]["single"]))
        assert "single_per_step" not in e["horizons"]["3"]["per_clip"]["psnr"]
    paired = res["paired"]
    for k in METRICS:
        for lbl in (lbl for lbl in ALL if lbl != "SAVP"):
            diff = per_step[lbl][k] - per_step["SAVP"][k]
            frames = paired["per_frame"][k][f"{lbl} - SAVP"]
            assert [d["mean"] for d in frames] == pytest.approx(diff.mean(0).tolist())
            assert all(d["n"] == 8 and d["ci_low"] <= d["mean"] <= d["ci_high"] for d in frames)
            windows = {w: paired["frame_windows"][w][k][f"{lbl} - SAVP"]["mean"] for w in ("1", "2-3", "4-6")}
            assert windows == pytest.approx({"1": diff[:, 0].mean(), "2-3": diff[:, 1:3].mean(),
                                             "4-6": diff[:, 3:].mean()})


def test_support_swap(setup):
    swap = setup["res"]["swap"]
    assert swap["twin_of"] == TWINS
    for o, r in swap["random_of"].items():
        assert r is not None and r not in (int(o), TWINS[o])  # another unseen object, not the twin
        assert r in (4, 5, 6, 7)
    expected = ["EVF"] + (["oracle"] if ORACLE else []) + ["SAVP"]
    assert list(swap["methods"]) == expected
    for label, e in swap["methods"].items():
        assert e["control"] == (label == "SAVP")
        for h in ("3", "6"):
            block = e["horizons"][h]
            for v in ("own", "twin", "random"):
                for k in METRICS:
                    assert len(block["per_clip"][v][k]) == 8 and None not in block["per_clip"][v][k]
            for name in ("own - twin", "own - random"):
                for k in METRICS:
                    d = block["differences"][name][k]
                    assert {"mean", "ci_low", "ci_high", "n", "se"} <= set(d) and d["n"] == 8
                    own = np.array(block["per_clip"]["own"][k])
                    other = np.array(block["per_clip"][name.split(" - ")[1]][k])
                    assert d["mean"] == pytest.approx(np.mean(own - other))
    # SAVP ignores the support set: with the same random draws the drop is exactly 0
    for h in ("3", "6"):
        block = swap["methods"]["SAVP"]["horizons"][h]
        assert block["per_clip"]["own"] == block["per_clip"]["twin"] == block["per_clip"]["random"]
        for name in ("own - twin", "own - random"):
            for k in METRICS:
                d = block["differences"][name][k]
                assert d["mean"] == d["ci_low"] == d["ci_high"] == 0.0
    # the swap's own-context sample is one seeded sample per clip: its PSNR is a valid value
    own = swap["methods"]["EVF"]["horizons"]["6"]["per_clip"]["own"]["psnr"]
    assert all(0 < x <= 100 for x in own)


def test_retrieval_keys(setup):
    r = setup["res"]["retrieval"]["EVF"]
    for key in ("same_object", "same_family", "chance_same_object", "chance_same_family", "num_queries"):
        assert key in r
    assert 0.0 <= r["same_object"] <= 1.0
    assert r["num_embeddings"] == 16  # 4 objects x 4 disjoint support sets of 2 x 5 frames
    assert r["chance_same_object"] == pytest.approx(3 / 15)


def test_cli_main_repeats_identically(setup, tmp_path):
    """A second run through the CLI entry point: same clips, identical numbers; no EVF -> noted skip."""
    parser = add_arguments(argparse.ArgumentParser())
    args = parser.parse_args([
        "--data", str(setup["data"]), "--runs", str(setup["runs"]["evf"]), str(setup["runs"]["savp"]),
        "--out", str(tmp_path / "cli"), "--samples", "3", "--horizon", "3", "6", "--clips-per-object", "2",
        "--support-size", "2", "--finetune-steps", "2", "--methods", "SAVP-F", "copy-last-frame",
        "--no-progress", "--bootstrap-resamples", "200",
    ])
    res = main(args)
    assert isinstance(res, dict) and list(res["methods"]) == ["SAVP-F", "copy-last-frame"]
    first = setup["res"]
    assert res["clips"] == first["clips"] and res["support"] == first["support"]
    for label in ("SAVP-F", "copy-last-frame"):
        for key in ("per_clip", "metrics", "single_sample", "mean_over_n", "horizons"):
            assert res["methods"][label][key] == first["methods"][label][key], (label, key)
    assert "note" in res["retrieval"] and any("no EVF" in n for n in res["notes"])
    assert res["protocol"]["swap"] is False and "note" in res["swap"]  # no EVF / oracle: no swap by default
    assert "note" in res["paired"]  # no SAVP among the selected methods
    assert not (tmp_path / "cli" / "tsne.png").exists()
    assert json.loads((tmp_path / "cli" / "results.json").read_text())["methods"].keys() == res["methods"].keys()


def test_cli_defaults_and_backward_compatible_flags():
    parser = add_arguments(argparse.ArgumentParser())
    args = parser.parse_args(["--data", "d", "--out", "o"])
    assert args.horizon == [10, 20] and args.clips_per_object >= 4 and args.max_objects is None
    assert args.swap is None and args.bootstrap_resamples == 10000 and args.samples == 100
    assert parser.parse_args(["--data", "d", "--out", "o", "--horizon", "20"]).horizon == [20]
    assert parser.parse_args(["--data", "d", "--out", "o", "--no-swap"]).swap is False
    assert parser.parse_args(["--data", "d", "--out", "o", "--swap"]).swap is True


def test_labels_and_method_filter(setup):
    runs = setup["runs"]
    methods = _methods_from_runs([runs["savp"], runs["evf"], runs["maml"]], device=torch.device("cpu"))
    assert [m.label for m in methods] == ["SAVP", "SAVP-F", "EVF", "SAVP-MAML"]
    twice = _methods_from_runs([runs["savp"], runs["maml"], runs["savp"]], device=torch.device("cpu"))
    assert [m.label for m in twice] == ["SAVP (savp)", "SAVP-F (savp)", "SAVP-MAML", "SAVP (savp) #2",
                                        "SAVP-F (savp) #2"]
    with pytest.raises(ValueError, match="unknown"):
        evaluate_prediction(data=setup["data"], runs=[runs["savp"]], out=setup["root"] / "bad", methods=["EVF"], **KW)


@needs_oracle
def test_oracle_label(setup):
    methods = _methods_from_runs([setup["runs"]["oracle"]], device=torch.device("cpu"))
    assert [(m.label, m.base) for m in methods] == [("oracle", "oracle")]
    assert "oracle" in prediction.METHOD_NAMES


# ------------------------------------------------------------------------ stubs and small units


class _StubOracle(torch.nn.Module):
    """An oracle-kind model that records what it is given; predicts the last context frame plus
    seeded noise, shifted by the first hidden property when ``use_c``."""

    context_frames, image_size, action_dim = 2, 32, 4

    def __init__(self, use_c: bool) -> None:
        super().__init__()
        self.use_c = use_c
        self.hparams = {"kind": "oracle"}
        self.calls: list[dict] = []

    def imagine(self, td, *, num_samples, generator=None):
        px = td["query", "pixels"].float() / 255  # [B, C, 3, H, W]
        B, T = px.shape[0], td["query", "action"].shape[1]
        props = td["object_properties"]
        self.calls.append({"keys": set(td.keys(True, True)), "pixels_frames": px.shape[1],
                           "pose_shape": tuple(td["query", "object_pose"].shape),
                           "query": round(float(px[:, 0].sum()), 3), "props": props[:, 0].tolist()})
        noise = torch.rand(B, num_samples, T - 1, 1, 1, 1, generator=generator) * 0.1
        shift = props[:, 0].view(B, 1, 1, 1, 1, 1) * 0.3 if self.use_c else 0.0
        pred = (px[:, -1][:, None, None] + noise + shift).clamp(0, 1)
        td.set(("query", "pred_pixels"), pred.expand(B, num_samples, T - 1, *px.shape[2:]).contiguous())
        return td


def _run_stub(setup, tmp_path, monkeypatch, use_c: bool):
    stub = _StubOracle(use_c)
    monkeypatch.setattr(prediction, "_methods_from_runs",
                        lambda runs, device: [_Method(label="oracle", base="oracle", model=stub)])
    res = evaluate_prediction(data=setup["data"], out=tmp_path / f"stub{int(use_c)}", support_length=5,
                              retrieval_sets=0, **KW)
    return stub, res


def test_oracle_receives_properties_and_only_context_pose(setup, tmp_path, monkeypatch):
    from evf_rl.data import EpisodicDataset

    stub, res = _run_stub(setup, tmp_path, monkeypatch, use_c=False)
    ds = EpisodicDataset(setup["data"], split="unseen", clip_length=8, support_size=0)
    assert stub.calls
    for call in stub.calls:
        assert {"object_properties", ("query", "object_pose"), ("query", "pixels"),
                ("support", "pixels")} <= call["keys"]
        assert call["pixels_frames"] == 2 and call["pose_shape"][1:] == (2, 3)  # context frames only
    # main evaluation and swap: per object, its own, its twin's and its random partner's properties
    swap = res["swap"]
    seen: dict[float, set] = {}
    for call in stub.calls:
        seen.setdefault(call["query"], set()).update(round(p, 6) for p in call["props"])
    for o in (4, 5, 6, 7):
        own = round(float(ds.object_properties(o)[0]), 6)
        query = next(c["query"] for c in stub.calls if round(c["props"][0], 6) == own)  # o's own first call
        partners = (o, swap["twin_of"][str(o)], swap["random_of"][str(o)])
        assert seen[query] == {round(float(ds.object_properties(p)[0]), 6) for p in partners}
    # a model whose c has no effect: the swap changes nothing, exactly
    for h in ("3", "6"):
        block = swap["methods"]["oracle"]["horizons"][h]
        assert block["per_clip"]["own"] == block["per_clip"]["twin"] == block["per_clip"]["random"]
        for name in ("own - twin", "own - random"):
            assert all(block["differences"][name][k]["mean"] == block["differences"][name][k]["ci_high"] == 0.0
                       for k in METRICS)
    assert res["protocol"]["swap"] is True and "note" in res["paired"]  # swap on by default; no SAVP


def test_look_alike_oracle_receives_the_group_mean_and_its_partners_in_the_swap(setup, tmp_path, monkeypatch):
    from evf_rl.data import EpisodicDataset

    stub = _StubOracle(use_c=False)
    stub.oracle_properties = "look-alike"
    imagine = stub.imagine

    def record(td, **kw):
        stub.calls.append({"look_alike": td["look_alike_properties"][:, 0].tolist()})
        return imagine(td, **kw)

    stub.imagine = record
    monkeypatch.setattr(prediction, "_methods_from_runs",
                        lambda runs, device: [_Method(label="oracle", base="oracle", model=stub)])
    res = evaluate_prediction(data=setup["data"], out=tmp_path / "look", support_length=5, retrieval_sets=0, **KW)
    ds = EpisodicDataset(setup["data"], split="unseen", clip_length=8, support_size=0)
    seen = {round(v, 6) for call in stub.calls if "look_alike" in call for v in call["look_alike"]}
    swap = res["swap"]
    expected = {round(float(ds.look_alike_properties(p)[0]), 6) for o in (4, 5, 6, 7)
                for p in (o, swap["twin_of"][str(o)], swap["random_of"][str(o)])}
    assert seen == expected and len(expected) > 1


def test_swap_detects_a_context_that_matters(setup, tmp_path, monkeypatch):
    _, res = _run_stub(setup, tmp_path, monkeypatch, use_c=True)
    block = res["swap"]["methods"]["oracle"]["horizons"]["6"]
    d = block["differences"]["own - twin"]["psnr"]
    assert d["n"] == 8 and d["mean"] != 0.0
    assert block["per_clip"]["own"]["psnr"] != block["per_clip"]["twin"]["psnr"]


def test_make_draw_keys_for_real_models(tiny_dataset):
    from evf_rl.data import EpisodicDataset
    from evf_rl.modules import make_world_model

    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=7, support_size=0, with_actions=True)
    td = ds.load([0, 0], [0, 20], [[7, 12], [7, 12]], clip_length=7, support_length=5)
    kw = dict(action_dim=4, image_size=32, ngf=4, nef=4, z_dim=2)
    kinds = {"evf": dict(context_dim=2), "savp": {}}
    if ORACLE:
        kinds["oracle"] = dict(context_dim=ds.properties_dim, oracle_frame="object")
    for kind, extra in kinds.items():
        model = make_world_model(kind, **kw, **extra).eval()
        got = {}
        original = model.imagine

        def recording(inp, _orig=original, **kwargs):
            got["keys"] = set(inp.keys(True, True))
            got["pose"] = tuple(inp["query", "object_pose"].shape) if ("query", "object_pose") in got["keys"] else None
            return _orig(inp, **kwargs)

        model.imagine = recording
        with torch.no_grad():
            pred = sampling.make_draw(model, td, 2)(3, torch.Generator().manual_seed(0))
        assert pred.shape == (2, 3, 5, 3, 32, 32) and 0 <= pred.min() and pred.max() <= 1
        assert ("object_properties" in got["keys"]) == (kind == "oracle"), kind  # learned models never see them
        if kind == "oracle":
            assert got["pose"] == (2, 2, 3)


def test_sampler_matches_best_of_n():
    from evf_rl.evaluation.metrics import psnr, ssim
    from evf_rl.evaluation.video import best_of_n

    target = torch.randint(0, 256, (3, 5, 3, 16, 16), dtype=torch.uint8)

    def draw(k, generator=None):
        return torch.rand(3, k, 5, 3, 16, 16, generator=generator)

    sampler = sampling.Sampler(draw, target, ("psnr", "ssim"), None, horizons=(2, 5))
    sampler.run(7, chunk=3, generator=torch.Generator().manual_seed(0))
    assert sampler.done == 7
    for h in (2, 5):
        res = best_of_n(lambda k, generator=None: draw(k, generator)[:, :, :h], target[:, :h], num_samples=7,
                        chunk=3, metrics=("psnr", "ssim"), generator=torch.Generator().manual_seed(0))
        for m in ("psnr", "ssim"):
            assert torch.equal(sampler.best_index[h, m], res.indices[m])
            torch.testing.assert_close(sampler.values("best", m, h), res.values[m])
    gen = torch.Generator().manual_seed(0)
    every = torch.cat([draw(3, gen), draw(3, gen), draw(1, gen)], dim=1)  # the same 7 samples
    t = target.float().div(255)[:, None].expand_as(every)
    for m, fn in (("psnr", lambda a, b: psnr(a, b, max_db=100.0)), ("ssim", ssim)):
        v = fn(every, t).double()  # [3, 7, 5]
        torch.testing.assert_close(sampler.values("single", m, 5), v[:, 0])
        torch.testing.assert_close(sampler.values("mean_over_n", m, 5), v.mean(1))
        torch.testing.assert_close(sampler.values("mean_over_n", m, 2), v.mean(1)[:, :2])


def test_results_are_written_before_plots_and_survive_plot_failures(setup, tmp_path, monkeypatch, caplog):
    from evf_rl.evaluation import plots

    out = tmp_path / "fail"

    def broken(*args, **kwargs):
        assert (out / "results.json").exists() and (out / "results.md").exists()
        raise RuntimeError("no display")

    monkeypatch.setattr(plots, "per_step_curves", broken)
    with caplog.at_level(logging.WARNING, logger="evf_rl.evaluation.prediction"):
        res = evaluate_prediction(data=setup["data"], out=out, support_length=5, **KW)
    assert any("curves.png" in r.getMessage() and "no display" in r.getMessage() for r in caplog.records)
    assert any("plot curves.png failed" in n for n in res["notes"])
    saved = json.loads((out / "results.json").read_text())
    assert "curves" not in saved["files"] and "predictions" in saved["files"]  # the other plots still drawn
    assert any("plot curves.png failed" in n for n in saved["notes"])
    assert "copy-last-frame" in saved["methods"] and not (out / "curves.png").exists()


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


def test_swap_partners_twins_and_random(tiny_dataset):
    from evf_rl.data import EpisodicDataset

    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=8, support_size=0)
    twin, rand = clips.swap_partners(ds, support_size=2, support_length=5, seed=0, objects=ds.object_ids)
    assert twin == {0: 1, 1: 0, 2: 3, 3: 2, 4: 5, 5: 4}
    for o, r in rand.items():
        assert r not in (o, twin[o])
    assert clips.swap_partners(ds, support_size=2, support_length=5, seed=0, objects=ds.object_ids)[1] == rand
    unseen = EpisodicDataset(tiny_dataset, split="unseen", clip_length=8, support_size=0)  # one pair only
    t, r = clips.swap_partners(unseen, support_size=2, support_length=5, seed=0, objects=unseen.object_ids)
    assert t == {4: 5, 5: 4} and r == {4: None, 5: None}


def test_spec_labels_objectspec_and_dict_fallback():
    from evf_rl.envs.objects import ObjectSpec
    from evf_rl.evaluation.clips import spec_labels

    spec = ObjectSpec(name="b", family="box", params={"width": 0.08, "length": 0.05},
                      rgba=(0.8, 0.2, 0.2, 1.0), weights=[(0.02, 0.0, 0.1)])
    square = {"name": "s", "family": "square", "params": {"side": 0.05}, "gain": 0.7, "weights": [],
              "mass": 0.7, "friction": 0.0}

    class Fake:
        def spec(self, oid):
            return spec.to_dict() if oid == 0 else square

    box = spec_labels(Fake(), 0)
    assert box["family"] == "box"
    assert box["centre-of-mass offset (mm)"] == pytest.approx(5.0)  # 0.1 kg at 2 cm on a 0.3 kg body
    assert box["extra mass (kg)"] == pytest.approx(0.1)
    sq = spec_labels(Fake(), 1)
    assert sq["family"] == "square" and sq["gain"] == 0.7 and sq["extra mass (kg)"] == 0.0


def test_metrics_leave_out_lpips_and_the_psnr_figures_stay_those_of_a_full_run(setup, tmp_path):
    full = setup["res"]
    res = evaluate_prediction(data=setup["data"], runs=setup["order"], out=tmp_path / "out",
                              **{**KW, "metrics": ("psnr",)})
    assert res["protocol"]["metrics"] == ["psnr"]
    block, full_block = (r["swap"]["methods"]["EVF"]["horizons"]["6"] for r in (res, full))
    assert set(block["per_clip"]["own"]) == {"psnr"}
    assert block["per_clip"] == {v: {"psnr": full_block["per_clip"][v]["psnr"]} for v in block["per_clip"]}
    with pytest.raises(ValueError, match="metrics: psnr is required"):
        evaluate_prediction(data=setup["data"], runs=setup["order"], out=tmp_path / "o2", **{**KW, "metrics": ("ssim",)})
