"""Tests of the visual-MPC control tasks (evf_rl.evaluation.control), tiny and real.

The learned models are real EVF/SAVP runs of the ``debug`` preset (32 px, ngf 4, 2 training steps),
loaded through ``load_world_model``; the simulator model and ``PushingEnv`` are the real physics.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from evf_rl.envs.simulator_model_env import SimulatorModelEnv
from evf_rl.evaluation.control import add_arguments, main, run_control

S = 32


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    # real (tiny) training runs: the debug preset, 2 steps on the MuJoCo-free synthetic dataset
    from evf_rl.config import preset
    from evf_rl.data.synthetic import write_synthetic_dataset
    from evf_rl.training import train

    root = tmp_path_factory.mktemp("runs")
    data = write_synthetic_dataset(root / "data", objects=3, unseen=1, pushes_per_object=4, image_size=S)
    out = {}
    for kind in ("evf", "savp"):
        cfg = preset("debug", model=kind)
        cfg.log.gif_every = 10**6
        train(cfg, data=data, out=root / kind, steps=2, progress=False)
        out[kind] = root / kind
    return out


def _gif_frames(path) -> int:
    from PIL import Image

    with Image.open(path) as im:
        return im.n_frames


@pytest.mark.parametrize("render_size", [S, 2 * S])
def test_simulator_model_predicts_the_executed_push(render_size):
    from evf_rl.envs.pushing_env import PushingEnv

    k = render_size // S
    real = PushingEnv(image_size=render_size, object_id=0, seed=0)
    sim = SimulatorModelEnv(real.object_spec, image_size=S, render_size=render_size)
    try:
        td = real.reset(TensorDict({"object_id": torch.tensor(0), "init_object_pose": torch.tensor([0.01, 0.0, 0.3])}))
        goal = torch.nn.functional.avg_pool2d(real.render_goal((0.05, 0.0, 0.3)).float()[None], k)[0] / 255.0
        for i, action in enumerate(([0.1, 0.2], [-0.6, -0.5])):  # the second push settles first
            start = TensorDict({"sim_state": torch.as_tensor(real._physics.get_state().copy()),
                                "sim_pushed": torch.tensor([i > 0]), "goal_pixels": goal}, [])
            cand = sim.reset(start).expand(3).clone()
            cand["action"] = torch.tensor([action, [0.9, 0.0], action])
            pred = sim.step(cand)["next"]
            td["action"] = torch.tensor(action, dtype=torch.float32)  # the same push-action unit
            td = real.step(td)["next"]
            executed = torch.nn.functional.avg_pool2d(td["pixels"].float()[None], k)[0] / 255.0
            # the candidate with the executed action predicts the executed frame; another does not
            assert (pred["pixels"][0] - executed).abs().mean() < 0.01
            assert (pred["pixels"][1] - executed).abs().mean() > (pred["pixels"][0] - executed).abs().mean()
            torch.testing.assert_close(pred["pixels"][0], pred["pixels"][2])
            assert pred["reward"].shape == (3, 1) and bool(pred["sim_pushed"].all())
    finally:
        sim.close()
        real.close()


def test_plan_cli_no_motion_and_simulator(tmp_path):
    parser = add_arguments(argparse.ArgumentParser())
    out = tmp_path / "control"
    args = parser.parse_args([
        "--task", "reposition", "--split", "unseen", "--seeds", "1", "--out", str(out),
        "--methods", "no-motion", "simulator", "--image-size", str(S), "--goal-pushes", "1",
        "--num-candidates", "24", "--top-k", "4", "--optim-steps", "2", "--max-pushes", "2",
        "--objects-per-seed", "1", "--no-progress",
    ])
    res = main(args)
    assert set(res["methods"]) == {"no-motion", "simulator"}
    (still,), (sim,) = res["methods"]["no-motion"]["episodes"], res["methods"]["simulator"]["episodes"]
    assert still["start_pose"] == sim["start_pose"] and still["goal_pose"] == sim["goal_pose"]
    initial = 1e3 * np.linalg.norm(np.subtract(still["start_pose"][:2], still["goal_pose"][:2]))
    assert initial > 10.0  # the goal is one push away
    # doing nothing leaves exactly the initial distance; the simulator as the model reduces it
    assert still["final_mm"] == pytest.approx(initial, abs=1e-3)
    assert still["pushes"] == 0
    assert sim["final_mm"] < 0.5 * initial
    assert sim["pushes"] >= 1 and res["methods"]["simulator"]["ms_per_replan"] > 0
    saved = json.loads((out / "results.json").read_text())
    assert saved["settings"]["num_candidates"] == 24 and saved["settings"]["optim_steps"] == 2
    assert saved["settings"]["render_size"] == 64  # 32 px models see 64 px renders area-downsampled
    assert saved["results"]["reposition"]["unseen"]["methods"]["simulator"]["median_mm"] == pytest.approx(
        sim["final_mm"])
    table = (out / "results.md").read_text()
    assert "| simulator | median |" in table and "24 candidates" in table
    for label in ("no-motion", "simulator"):
        gif = out / f"reposition_unseen_{label}.gif"
        assert gif.is_file() and _gif_frames(gif) == 3  # start + max_pushes columns


def test_learned_models_reposition_and_track(tmp_path, runs):
    out = tmp_path / "control"
    res = run_control(runs=[runs["evf"], runs["savp"]], task="reposition", split="seen", seeds=1, out=out,
                      methods=("EVF", "SAVP"), quick=True, seed=0, progress=False, stop_early=False)
    assert res["settings"]["num_candidates"] == 16 and res["settings"]["quick"]
    assert res["support_source"] == "EVF support: env pushes"
    for label in ("EVF", "SAVP"):
        (ep,) = res["methods"][label]["episodes"]
        assert ep["pushes"] == 2 and ep["replans"] == 2 and ep["ms_per_replan"] > 0
        assert len(ep["errors_mm"]) == 3 and ep["errors_mm"][-1] == pytest.approx(ep["final_mm"])
        # the executed pushes moved the object
        assert np.linalg.norm(np.subtract(ep["final_pose"][:2], ep["start_pose"][:2])) > 1e-3
        assert _gif_frames(out / f"reposition_seen_{label.lower()}.gif") == 3
    assert res["summary"]["EVF"]["mean_mm"] == pytest.approx(res["methods"]["EVF"]["episodes"][0]["final_mm"])
    # a second task into the same directory is merged into the table
    res2 = run_control(task="track", split="unseen", seeds=1, out=out, methods=("no-motion", "simulator"),
                       quick=True, image_size=S, progress=False)
    (ep,) = res2["methods"]["no-motion"]["episodes"]
    assert len(ep["errors_mm"]) == 2 and ep["mean_mm"] == pytest.approx(np.mean(ep["errors_mm"]))
    table = (out / "results.md").read_text()
    assert "Re-positioning" in table and "Trajectory tracking" in table and "| EVF | mean |" in table
    saved = json.loads((out / "results.json").read_text())
    assert set(saved["results"]) == {"reposition", "track"}


def test_rejects_bad_inputs(tmp_path, runs):
    from evf_rl.data.synthetic import write_synthetic_dataset

    with pytest.raises(ValueError, match="task"):
        run_control(task="juggle", out=tmp_path)
    with pytest.raises(ValueError, match="EVF"):
        run_control(methods=("EVF",), out=tmp_path, image_size=S)
    data = write_synthetic_dataset(tmp_path / "syn", objects=2, unseen=1, pushes_per_object=2, image_size=S)
    with pytest.raises(ValueError, match="catalogue"):
        run_control(runs=[runs["evf"]], methods=("EVF",), data=data, out=tmp_path, quick=True)


def test_evf_support_from_a_dataset_of_the_catalogue(tmp_path, runs):
    from evf_rl.data.generate import generate_dataset
    from evf_rl.envs.objects import catalogue

    oid = catalogue().split("unseen")[3]
    data = tmp_path / "data"
    generate_dataset(data, objects=[oid], pushes_per_object=3, workers=1, seed=0, image_size=S)
    res = run_control(runs=[runs["evf"]], task="reposition", split="unseen", seeds=1, out=tmp_path / "out",
                      methods=("EVF",), data=data, quick=True, progress=False)
    # objects are restricted to the split's objects the dataset holds, support clips come from it
    assert res["objects"] == [oid] and res["support_source"] == "EVF support: dataset clips"
    assert res["settings"]["render_size"] == S  # rendered as the dataset was
    assert res["support"]["size"]["EVF"] == 2 and res["support"]["length"]["EVF"] == 5  # the run's values
    assert res["methods"]["EVF"]["episodes"][0]["replans"] >= 1


def test_reposition_stops_when_no_push_helps(tmp_path):
    # goal == start: the simulator predicts that every push makes things worse, so it never pushes
    res = run_control(task="reposition", split="seen", seeds=1, out=tmp_path, methods=("simulator",),
                      goal_distance=0.0, num_candidates=8, top_k=2, optim_steps=1, max_pushes=2,
                      objects_per_seed=1, image_size=S, progress=False)
    (ep,) = res["methods"]["simulator"]["episodes"]
    assert ep["stopped_at"] == 0 and ep["pushes"] == 0 and ep["final_mm"] == pytest.approx(0.0, abs=1e-6)
    assert len(ep["errors_mm"]) == 3


def test_the_planner_cost_is_recorded_and_keeps_tables_apart(tmp_path):
    common = dict(task="reposition", split="seen", seeds=1, num_candidates=8, top_k=2, optim_steps=1, max_pushes=1,
                  objects_per_seed=1, image_size=S, progress=False)
    pixel = run_control(out=tmp_path, methods=("no-motion",), **common)
    assert pixel["settings"]["cost"] == "pixel" and "masked pixel L2" in pixel["protocol"]
    # a table written before the cost was recorded counts as the pixel cost's: a pixel call joins it
    saved = json.loads((tmp_path / "results.json").read_text())
    for entry in (saved, saved["results"]["reposition"]["seen"]):
        del entry["settings"]["cost"]
    (tmp_path / "results.json").write_text(json.dumps(saved))
    joined = run_control(out=tmp_path, methods=("simulator",), **common)
    assert set(joined["methods"]) == {"no-motion", "simulator"}
    # the same episodes planned with another objective are another table: refused, or replacing this one
    with pytest.raises(ValueError, match="settings.cost: 'pixel' in the table, 'moments'"):
        run_control(out=tmp_path, methods=("simulator",), cost="moments", **common)
    moments = run_control(out=tmp_path, methods=("simulator",), cost="moments", overwrite=True, **common)
    assert moments["settings"]["cost"] == "moments" and "image moments" in moments["protocol"]
    assert list(moments["methods"]) == ["simulator"]
    assert "cost moments" in (tmp_path / "results.md").read_text()


def test_oracle_and_query_conditioned_evf_plan_with_their_own_context(tmp_path, monkeypatch):
    """The oracle takes c from the object's spec at the current yaw; a query-conditioned EVF re-encodes."""
    from evf_rl.config import preset
    from evf_rl.data.generate import generate_dataset
    from evf_rl.envs.objects import catalogue
    from evf_rl.training import train

    cat = catalogue()
    ids = [cat.split("seen")[0], cat.split("unseen")[0]]
    data = tmp_path / "data"
    generate_dataset(data, objects=ids, pushes_per_object=3, workers=1, seed=0, image_size=S)
    runs = []
    for kind in ("oracle", "evf"):
        cfg = preset("debug", model=kind)
        cfg.model.conditioning, cfg.model.context_query = "film", True
        cfg.log.gif_every = 10**6
        train(cfg, data=data, out=tmp_path / kind, steps=1, progress=False)
        runs.append(tmp_path / kind)
    from evf_rl.modules.planners import VisualMPCPolicy

    seen_context: dict[str, list] = {"oracle": [], "evf": []}
    original = VisualMPCPolicy._context

    def spy(self, td, state, frames):
        c = original(self, td, state, frames)
        seen_context[self.kind].append((c.clone(), cat.objects[int(td["object_id"])], td["object_pose"].numpy().copy()))
        return c

    monkeypatch.setattr(VisualMPCPolicy, "_context", spy)
    res = run_control(runs=runs, task="reposition", split="unseen", seeds=1, out=tmp_path / "out",
                      methods=("oracle", "EVF"), data=data, quick=True, progress=False, stop_early=False)
    assert res["methods"]["oracle"]["episodes"][0]["replans"] >= 1
    for c, spec, pose in seen_context["oracle"]:
        props = spec.hidden_properties()
        cos, sin = math.cos(pose[2]), math.sin(pose[2])
        expected = [cos * props[0] - sin * props[1], sin * props[0] + cos * props[1], *props[2:]]
        np.testing.assert_allclose(c.cpu().numpy(), expected, rtol=1e-5, atol=1e-6)
    assert len(seen_context["evf"]) >= 2 and all(c is not None for c, _, _ in seen_context["evf"])


def test_support_modes_paired_comparisons_and_the_curve_over_pushes(tmp_path, runs):
    out = tmp_path / "control"
    res = run_control(runs=[runs["evf"], runs["savp"]], task="reposition", split="seen", seeds=2, out=out,
                      methods=("no-motion", "EVF", "SAVP"), quick=True, seed=0, progress=False, stop_early=False,
                      support_modes=("dataset", "online", "none"))
    methods = res["methods"]
    assert {"EVF", "EVF (online)", "EVF (no support)", "SAVP", "no-motion"} <= set(methods)
    # the paper's scale: start and goal 9 cm apart, so doing nothing scores 90 mm
    assert methods["no-motion"]["mean_mm"] == pytest.approx(90.0, abs=0.5)
    for label in ("EVF", "EVF (online)", "EVF (no support)"):
        assert methods[label]["num_episodes"] == 2 and len(methods[label]["mean_mm_per_push"]) == 3
        lo, hi = methods[label]["mean_ci"]
        assert lo <= methods[label]["mean_mm"] <= hi
    comp = res["comparisons"]
    assert comp["reference"] == "SAVP" and "no-motion" in comp
    finals = {m: np.array([e["final_mm"] for e in methods[m]["episodes"]]) for m in ("no-motion", "SAVP")}
    assert comp["no-motion"]["ratio"] == pytest.approx(finals["no-motion"].mean() / finals["SAVP"].mean())
    table = (out / "results.md").read_text()
    assert "against SAVP on the same episodes" in table and "after each push" in table
    assert (out / "reposition_seen_per_push.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="support_modes"):
        run_control(runs=[runs["evf"]], out=out, support_modes=("telepathy",), quick=True)
    with pytest.raises(ValueError, match="candidate_batch"):
        run_control(runs=[runs["evf"]], out=out, candidate_batch=0, quick=True)


def test_calls_on_the_same_episodes_merge_their_methods_into_one_table(tmp_path, runs):
    """Methods run by separate calls (in turn, in parallel, or on other machines) share one table."""
    from evf_rl.evaluation.control import merge_control_results, merge_entries

    common = dict(runs=[runs["evf"], runs["savp"]], task="reposition", split="seen", seeds=2, quick=True, seed=0,
                  progress=False, stop_early=False)
    out = tmp_path / "control"
    first = run_control(out=out, methods=("SAVP",), **common)
    assert first["comparisons"] == {"reference": "SAVP"}  # nothing to compare with yet
    second = run_control(out=out, methods=("EVF", "no-motion"), support_modes=("none",), **common)
    methods = second["methods"]
    assert set(methods) == {"SAVP", "EVF (no support)", "no-motion"}
    # the first call's episodes are kept as they were, and every call ran the same episodes
    finals = {m: np.array([e["final_mm"] for e in methods[m]["episodes"]]) for m in methods}
    np.testing.assert_allclose(finals["SAVP"], [e["final_mm"] for e in first["methods"]["SAVP"]["episodes"]])
    starts = {m: [e["start_pose"] for e in methods[m]["episodes"]] for m in methods}
    assert starts["SAVP"] == starts["EVF (no support)"] == starts["no-motion"]
    # paired comparisons over all methods, the support modes joined, the wall times summed
    comp = second["comparisons"]
    assert comp["reference"] == "SAVP" and set(comp) == {"reference", "EVF (no support)", "no-motion"}
    assert comp["no-motion"]["ratio"] == pytest.approx(finals["no-motion"].mean() / finals["SAVP"].mean())
    assert second["settings"]["support_modes"] == ["dataset", "none"]
    assert second["wall_s"] > first["wall_s"]
    saved = json.loads((out / "results.json").read_text())
    assert set(saved["results"]["reposition"]["seen"]["methods"]) == set(methods)
    assert "| SAVP | mean |" in (out / "results.md").read_text()
    assert {p.name for p in out.glob("*.gif")} == {"reposition_seen_savp.gif", "reposition_seen_evf-no-support.gif",
                                                    "reposition_seen_no-motion.gif"}
    assert not (out / ".lock").exists()

    # another machine's output directory merges the same way, GIFs included
    merged = merge_control_results(tmp_path / "merged", out)
    assert merged["comparisons"] == comp
    assert {p.name for p in (tmp_path / "merged").glob("*.gif")} == {p.name for p in out.glob("*.gif")}
    with pytest.raises(FileNotFoundError, match="results.json"):
        merge_control_results(tmp_path / "merged", tmp_path / "nothing")

    # a call with no model among its methods plans at the runs' frame size, so it joins their table;
    # imagining the candidates in chunks changes no plan, so it is not part of the protocol either
    third = run_control(out=out, methods=("simulator",), candidate_batch=5, **common)
    assert third["image_size"] == S and set(third["methods"]) == set(methods) | {"simulator"}
    assert "candidate_batch" not in third["settings"]

    # other episodes (another seed) are refused before any planning, naming what differs; nothing is lost
    before = (out / "results.json").read_text()
    with pytest.raises(ValueError, match=r"seeds: \[0, 1\] in the table, \[7, 8\]"):
        run_control(out=out, methods=("no-motion",), **{**common, "seed": 7})
    other = run_control(out=tmp_path / "other", methods=("no-motion",), **{**common, "seed": 7})
    with pytest.raises(ValueError, match="seeds"):
        merge_control_results(out, tmp_path / "other")
    assert (out / "results.json").read_text() == before
    gif = "reposition_seen_no-motion.gif"
    assert (out / gif).read_bytes() == (tmp_path / "merged" / gif).read_bytes() != (tmp_path / "other" / gif).read_bytes()
    # a label the table holds from another run is refused too, before planning: joining would replace it
    retrained = shutil.copytree(runs["savp"], tmp_path / "savp-retrained")  # another run, the same label
    with pytest.raises(ValueError, match=r"holds 'SAVP' from .* \(this call's from .*savp-retrained\); joining"):
        run_control(out=out, methods=("SAVP",), **{**common, "runs": [retrained]})
    with pytest.raises(ValueError, match="'SAVP' from"):
        merge_entries(saved["results"]["reposition"]["seen"], {**first, "methods": {"SAVP": {
            **first["methods"]["SAVP"], "run": str(retrained)}}})
    # two weight averages' runs (RUN/ema) are told apart by their parents; the same one kept elsewhere joins
    def from_run(run):
        return {**first, "methods": {"SAVP": {**first["methods"]["SAVP"], "run": run}}}

    with pytest.raises(ValueError, match="'SAVP' from runs/savp-a/ema"):
        merge_entries(from_run("runs/savp-a/ema"), from_run("runs/savp-b/ema"))
    assert merge_entries(from_run("runs/savp-a/ema"), from_run("/elsewhere/savp-a/ema"))["methods"]["SAVP"]["run"] \
        == "/elsewhere/savp-a/ema"
    assert (out / "results.json").read_text() == before
    # ... unless the table is to be replaced
    replaced = run_control(out=out, methods=("no-motion",), overwrite=True, **{**common, "seed": 7})
    assert list(replaced["methods"]) == ["no-motion"] and replaced["seeds"] == [7, 8]
    assert merge_control_results(tmp_path / "merged", tmp_path / "other", replace=True)["seeds"] == [7, 8]
    assert other["seeds"] == [7, 8]


def _load_benchmark(name: str):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_control_cost_probe_compares_imagined_and_real_pushes(tmp_path, runs, capsys):
    probe = _load_benchmark("probe_control_cost")
    # its statistics on hand-computed cases
    assert probe._rank_corr(np.array([1, 2, 3, 4]), np.array([10, 20, 30, 40])) == pytest.approx(1.0)
    assert probe._rank_corr(np.array([1, 2, 3]), np.array([3, 2, 1])) == pytest.approx(-1.0)
    # ties get their mean rank: ranks (0, 1.5, 1.5, 3) against (0, 1, 2, 3)
    assert probe._rank_corr(np.array([1, 2, 2, 3]), np.array([1, 2, 3, 4])) == pytest.approx(
        np.corrcoef([0, 1.5, 1.5, 3], [0, 1, 2, 3])[0, 1])
    assert math.isnan(probe._rank_corr(np.ones(3), np.arange(3)))
    frames = torch.full((2, 3, 8, 8), 0.5)
    frames[:, :, 2:4, 2:4] = 0.9  # a 2 x 2 object, 0.4 from the table
    pusher = torch.zeros(2, 1, 8, 8, dtype=torch.bool)
    pusher[1, 0, 3, 3] = True  # grown by a pixel, it hides the whole object
    np.testing.assert_allclose(probe._ink(frames, pusher), [1.6, 0.0], atol=1e-6)
    # the probe on a real control result: SAVP's episodes, a coarse grid of pushes
    out = tmp_path / "control"
    run_control(runs=[runs["savp"]], task="reposition", split="unseen", seeds=1, out=out, methods=("SAVP",),
                quick=True, seed=0, progress=False, objects_per_seed=1)
    probe.main(["--results", str(out / "results.json"), "--runs", str(runs["savp"]), "--directions", "4",
                "--offsets", "0"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("pick_ink_ratio_failed=") and "real_cost_rank=" in lines[-1]
    (row,) = [line for line in lines if line.startswith(f"| {runs['savp']} |")]
    *_, n, real_dist, pred_real, pred_ink, ink, at_pick, at_real, at_best, _ = row.split("|")
    assert int(n) == 1 and float(ink) > 0
    assert float(at_best) <= min(float(at_pick), float(at_real))  # the grid's best is a lower bound
    probe.main(["--results", str(out / "results.json"), "--runs", str(runs["savp"]), "--directions", "4",
                "--offsets", "0", "--cost", "moments"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert any(line.startswith("cost moments; first push") for line in lines)
    assert lines[-1].startswith("pick_ink_ratio_failed=")
    with pytest.raises(SystemExit, match="EVF"):  # a run whose method the result lacks
        probe.main(["--results", str(out / "results.json"), "--runs", str(runs["evf"])])
    # near the goal: two goals 20 mm from the episode's start, a copy of the run paired with it
    twin = tmp_path / "savp-copy"
    shutil.copytree(runs["savp"], twin)
    probe.main(["--results", str(out / "results.json"), "--runs", str(runs["savp"]), str(twin),
                "--directions", "4", "--offsets", "0", "--cost", "moments", "--goal-distance", "20",
                "--goals-per-episode", "2"])
    lines = capsys.readouterr().out.strip().splitlines()
    starts = [float(line.rsplit("(start ", 1)[1].rstrip(")")) for line in lines if "(start " in line]
    assert len(starts) == 4 and all(abs(d - 20) < 0.5 for d in starts)  # 2 problems x 2 runs, 20 mm away
    assert any("2 goal(s) 20 mm from the start" in line for line in lines)
    paired = lines[next(i for i, line in enumerate(lines) if line.startswith("paired over the 2 problems")):]
    (pair,) = [line for line in paired if line.startswith(f"| {twin} |")]
    *_, at_pick, diff, regret, ratio, _ = pair.split("|")
    assert diff.strip() == "+0.0 [+0.0, +0.0]" and ratio.strip() == "1.00 [1.00, 1.00]"  # the same model
    assert float(regret) >= 0  # the grid's best is a lower bound
    # at the second push: after the grid's best real first push, which is where the decision starts from
    probe.main(["--results", str(out / "results.json"), "--runs", str(runs["savp"]), "--directions", "4",
                "--offsets", "0", "--cost", "moments"])
    (first,) = [line for line in capsys.readouterr().out.splitlines() if "(start " in line]
    probe.main(["--results", str(out / "results.json"), "--runs", str(runs["savp"]), "--directions", "4",
                "--offsets", "0", "--cost", "moments", "--after-best-push"])
    lines = capsys.readouterr().out.splitlines()
    (second,) = [line for line in lines if "(start " in line]
    assert second.rsplit("(start ", 1)[1].rstrip(")") == first.split("mm@best ")[1].split(" ")[0]
    assert any("second push (after the grid's best real first push)" in line for line in lines)
    with pytest.raises(SystemExit, match="needs --goal-distance"):
        probe.main(["--results", str(out / "results.json"), "--runs", str(runs["savp"]), "--goals-per-episode", "2"])


def test_a_stopped_call_resumes_from_its_finished_episodes(tmp_path, runs, monkeypatch):
    """Every finished episode is journalled; a rerun of the same call runs only what is left."""
    from evf_rl.evaluation.control import runner

    common = dict(runs=[runs["savp"]], task="reposition", split="seen", seeds=2, quick=True, seed=0,
                  progress=False, stop_early=False, methods=("SAVP",))
    whole = run_control(out=tmp_path / "whole", **common)
    calls = []
    original = runner._run_episode

    def stopped_after_one(*args, **kwargs):
        if calls:
            raise KeyboardInterrupt  # the call is stopped during its second episode
        calls.append(1)
        return original(*args, **kwargs)

    out = tmp_path / "resumed"
    monkeypatch.setattr(runner, "_run_episode", stopped_after_one)
    with pytest.raises(KeyboardInterrupt):
        run_control(out=out, **common)
    assert len(list(out.glob(".plan-journal-*.pt"))) == 1 and not (out / "results.json").exists()
    counted = []
    monkeypatch.setattr(runner, "_run_episode", lambda *a, **k: counted.append(1) or original(*a, **k))
    resumed = run_control(out=out, **common)
    assert len(counted) == 1  # the first episode came from the journal
    finals = [e["final_mm"] for e in resumed["methods"]["SAVP"]["episodes"]]
    assert finals == pytest.approx([e["final_mm"] for e in whole["methods"]["SAVP"]["episodes"]])
    assert not list(out.glob(".plan-journal-*.pt"))  # the journal goes once the results are written
    assert (out / "reposition_seen_savp.gif").exists()


def test_an_episode_ends_when_the_object_leaves_the_view(tmp_path, runs, monkeypatch):
    """A learned model cannot plan without the object in view: the episode ends, counted, the call goes on."""
    from evf_rl.modules.planners import mpc

    monkeypatch.setattr(mpc, "object_mask", lambda pixels, pusher_mask=None: torch.zeros_like(pixels[..., :1, :, :],
                                                                                              dtype=torch.bool))
    res = run_control(runs=[runs["savp"]], task="reposition", split="seen", seeds=1, out=tmp_path, quick=True,
                      methods=("SAVP",), progress=False, stop_early=False)
    savp = res["methods"]["SAVP"]
    assert savp["out_of_view"] == savp["num_episodes"] >= 1
    assert all(e["out_of_view"] and e["pushes"] == 0 and e["stopped_at"] == 0 for e in savp["episodes"])
    assert all(e["final_mm"] == pytest.approx(e["initial_mm"]) for e in savp["episodes"])


def test_the_context_states_probe_scores_c_against_the_truth_at_rest_and_after_pushes(
        tmp_path, paired_twins_dataset, capsys):
    import json

    from tensordict import TensorDict

    from evf_rl.checkpoints import CHECKPOINT_NAME, save_checkpoint
    from evf_rl.config import preset
    from evf_rl.envs.objects import catalogue
    from evf_rl.envs.pushing_env import PushingEnv
    from evf_rl.modules import TrackingExperienceEncoder, make_world_model, two_stage_world_model
    from evf_rl.modules.planners import VisualMPCPolicy
    from evf_rl.training import load_world_model

    probe = _load_benchmark("probe_context_states")
    # the pieces on hand-computed cases
    truth = np.array([[0.0, 1.0], [2.0, 3.0]])
    np.testing.assert_allclose(probe.r2(truth, truth), [1.0, 1.0])
    np.testing.assert_allclose(probe.r2(np.array([[1.0, 2.0], [1.0, 2.0]]), truth), [0.0, 0.0])  # the mean
    a = probe.push_toward_goal(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.05, 0.0]), np.random.default_rng(0), 0.0)
    assert a[0] == pytest.approx(0.5) and -1 <= a[1] <= 1  # straight toward +y: direction pi/2
    # two runs saved the way a two-stage EVF is: an oracle's generator, a tracking encoder reading the query
    root, pairs = paired_twins_dataset
    torch.manual_seed(0)
    oracle = make_world_model("oracle", action_dim=4, image_size=S, ngf=4, z_dim=2, nef=4, context_dim=4,
                              oracle_frame="image", encoder_feature_dim=8, encoder_hidden_dim=8)
    evf = two_stage_world_model(oracle, TrackingExperienceEncoder(context_dim=4, image_size=S, feature_dim=8,
                                                                  hidden_dim=8, query_frames=2))
    for name, model in (("oracle", oracle), ("evf", evf)):
        (tmp_path / name).mkdir()
        save_checkpoint(tmp_path / name / CHECKPOINT_NAME, model=model, optimizer=None, step=0,
                        config=preset("debug", model=name))
    oid = pairs[0][0]
    split = "seen" if oid in catalogue().split("seen") else "unseen"
    episodes = [{"seed": s, "object_id": o, "start_pose": [0.01 * s, 0.0, 0.3 * s], "goal_pose": [0.05, 0.03, 0.0]}
                for s, o in ((1, oid), (2, pairs[0][1]))]
    table = tmp_path / "results.json"
    table.write_text(json.dumps({"task": "reposition", "split": split, "methods": {"EVF": {"episodes": episodes}}}))
    argv = ["--results", str(table), "--runs", str(tmp_path / "evf"), "--oracle-run", str(tmp_path / "oracle"),
            "--data", str(root), "--pushes", "2", "--support-size", "2"]
    probe.main(argv)
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("context_r2_rest=") and "error_ratio=" in lines[-1]
    rows = [line for line in lines if line.startswith(f"| {tmp_path / 'evf'} |")]
    assert [r.split("|")[2].strip() for r in rows] == ["rest", "after push 1", "after push 2"]
    # the squared error at rest is the policies' own: || EVF's c - the oracle's c ||², over the 2 episodes
    from evf_rl.data import EpisodicDataset

    ds = EpisodicDataset(root, split=split, clip_length=10, support_size=2, support_length=10, seed=0)
    env, errors = PushingEnv(image_size=64, seed=0), []
    for ep in episodes:
        starts = ds.support_for(ep["object_id"], size=2, length=10, generator=np.random.default_rng(0))
        batch = ds.load([ep["object_id"]], [int(starts[0])], [starts], clip_length=10, support_length=10)
        policy = VisualMPCPolicy(load_world_model(tmp_path / "evf"),
                                 support=(batch["support", "pixels"][0], batch["support", "action"][0]))
        obs = env.reset(TensorDict({"object_id": torch.tensor(ep["object_id"]),
                                    "init_object_pose": torch.tensor(ep["start_pose"]),
                                    "goal_pose": torch.tensor(ep["goal_pose"])}, []))
        c_true = VisualMPCPolicy(load_world_model(tmp_path / "oracle")).context(obs)
        errors.append(float(((policy.context(obs) - c_true) ** 2).sum()))
    env.close()
    assert float(rows[0].split("|")[-3]) == pytest.approx(np.mean(errors), abs=6e-4)
    # refused: a repeated episode, a run that is not EVF's
    with pytest.raises(SystemExit, match="is in an earlier result too"):
        probe.main([*argv[:2], str(table), *argv[2:]])
    with pytest.raises(SystemExit, match="expected an EVF run"):
        probe.main([*argv[:3], str(tmp_path / "oracle"), *argv[4:]])
    with pytest.raises(SystemExit, match="--support-size must be >= 1"):
        probe.main([*argv[:-1], "0"])
