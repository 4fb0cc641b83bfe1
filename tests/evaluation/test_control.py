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


def test_objects_and_seeds_are_drawn_alike_for_every_method():
    from evf_rl.evaluation.control.episodes import choose_objects, episode_seed

    ids = list(range(50, 70))
    drawn = choose_objects(ids, seed=3, split="unseen", count=4)
    assert drawn == choose_objects(ids, seed=3, split="unseen", count=4)
    assert len(set(drawn)) == 4 and set(drawn) <= set(ids) and all(type(o) is int for o in drawn)
    assert drawn != choose_objects(ids, seed=4, split="unseen", count=4)
    assert sorted(choose_objects(ids[:2], seed=0, split="seen", count=5)) == [50, 51]  # as many as there are
    assert episode_seed(1, 2, 4) == episode_seed(1, 2, 4) != episode_seed(1, 2, 5)
    assert episode_seed(-1, 2) == episode_seed(2**32 - 1, 2) and 0 <= episode_seed(-1, 2) < 2**32  # modulo 2**32


def test_an_episode_places_its_goal_and_renders_it_and_support_pushes_are_recorded():
    from dataclasses import replace

    from evf_rl.envs.pushing_env import PushingEnv
    from evf_rl.evaluation.control.episodes import Episode, make_episode, record_support
    from evf_rl.evaluation.control.settings import ControlSettings

    settings = ControlSettings(max_pushes=3, goal_distance=0.05, track_pushes=2)
    env = PushingEnv(image_size=S, object_id=50, seed=0)
    try:
        ep = make_episode(env, task="reposition", seed=0, oid=50, settings=settings)
        assert isinstance(ep, Episode) and ep.object_id == 50 and ep.seed == 0 and ep.support is None
        assert ep.goal_poses.shape == (3, 3) and (ep.goal_poses == ep.goal_poses[0]).all()
        assert np.linalg.norm(ep.goal_poses[0, :2] - ep.start_pose[:2]) == pytest.approx(0.05)  # goal_distance
        assert ep.goal_poses[0, 2] == ep.start_pose[2]  # the same yaw
        assert ep.goal_images.shape == (3, 3, S, S) and ep.goal_images.dtype == torch.uint8
        assert torch.equal(ep.goal_images[0], env.render_goal(ep.goal_poses[0]).cpu())
        assert np.array_equal(make_episode(env, task="reposition", seed=0, oid=50, settings=settings).start_pose,
                              ep.start_pose)
        track = make_episode(env, task="track", seed=0, oid=50, settings=settings)
        assert track.goal_poses.shape == (2, 3) and track.goal_images.shape == (2, 3, S, S)
        moved = np.linalg.norm(np.diff(np.vstack([track.start_pose, track.goal_poses])[:, :2], axis=0), axis=1)
        assert (moved > 1e-3).all()  # each reference push moves the object
        reachable = make_episode(env, task="reposition", seed=0, oid=50, settings=replace(settings, goal_pushes=1))
        assert np.linalg.norm(reachable.goal_poses[0, :2] - reachable.start_pose[:2]) > 1e-3
        pixels, actions = record_support(env, size=2, length=5, rng=np.random.default_rng(0), k=2)
        assert pixels.shape == (2, 5, 3, S // 2, S // 2) and pixels.dtype == torch.uint8
        assert actions.shape[:2] == (2, 5) and actions.dtype == torch.float32
    finally:
        env.close()


def test_a_methods_row_aggregates_its_episodes_by_hand():
    from evf_rl.evaluation.control.report import aggregate_episodes

    episodes = [dict(final_mm=10.0, errors_mm=[90.0, 10.0], yaw_deg=2.0, ms_per_replan=5.0, replans=1, wall_s=0.5),
                dict(final_mm=30.0, errors_mm=[90.0, 30.0], yaw_deg=4.0, ms_per_replan=0.0, replans=0, wall_s=1.5,
                     out_of_view=True)]
    row = aggregate_episodes("reposition", episodes)
    assert row["episodes"] is episodes and row["num_episodes"] == 2
    assert (row["mean_mm"], row["median_mm"], row["mean_yaw_deg"]) == (20.0, 20.0, 3.0)
    assert row["mean_mm_per_push"] == [90.0, 20.0] and row["out_of_view"] == 1
    assert row["ms_per_replan"] == 5.0 and row["ms_per_episode"] == pytest.approx(1000.0)  # replanned episodes only
    assert 10.0 <= row["mean_ci"][0] <= 20.0 <= row["mean_ci"][1] <= 30.0
    tracked = aggregate_episodes("track", [{**e, "mean_mm": m} for e, m in zip(episodes, (5.0, 15.0))])
    assert (tracked["mean_mm"], tracked["final_mm"], tracked["median_final_mm"]) == (10.0, 20.0, 20.0)
    assert "mean_yaw_deg" not in tracked and "mean_ci" not in aggregate_episodes("reposition", episodes[:1])


def test_two_tables_are_the_same_episodes_whatever_their_support_modes():
    from evf_rl.evaluation.control.report import episode_protocol

    entry = {"task": "reposition", "split": "unseen", "seeds": [0], "objects": [50], "catalogue": "omnipush-sim",
             "data": None, "image_size": 32, "settings": {"num_candidates": 16, "support_modes": ["dataset"]}}
    other = {**entry, "settings": {"num_candidates": 16, "support_modes": ["online"], "cost": "pixel"}}
    assert episode_protocol(entry) == episode_protocol(other)  # a table without a cost planned with pixels
    assert episode_protocol(entry) == [{"cost": "pixel", "num_candidates": 16}, "reposition", "unseen", [0], [50],
                                       "omnipush-sim", None, 32]
    assert episode_protocol({**entry, "seeds": [1]}) != episode_protocol(entry)


def test_the_quick_budget_shrinks_only_the_budget_left_at_its_default():
    from evf_rl.evaluation.control import ControlSettings, PlanSettings
    from evf_rl.evaluation.control.settings import protocol_text

    p = PlanSettings(out="x", quick=True, top_k=7, render_size=64).protocol()
    assert type(p) is ControlSettings and p.quick and p.render_size == 64
    assert (p.num_candidates, p.top_k, p.optim_steps, p.max_pushes, p.objects_per_seed, p.track_pushes) == \
        (16, 7, 1, 2, 1, 2)
    assert PlanSettings(out="x").protocol() == ControlSettings()
    assert "cost = masked pixel L2 of the last predicted frame" in protocol_text("pixel")
    assert "image moments" in protocol_text("moments") and protocol_text("moments") != protocol_text("pixel")
    with pytest.raises(KeyError):
        protocol_text("ssim")
