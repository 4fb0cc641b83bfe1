"""Subprocess and in-process smoke tests of the research scripts of ``experiments/`` (probes and analyses)
with tiny budgets, and their pieces on hand-computed cases."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from evf_rl.evaluation.control import run_control

ROOT = Path(__file__).resolve().parents[1]
S = 32


def _run(args, cwd, timeout=900):
    env = dict(os.environ, MUJOCO_GL="egl", RL_WARNINGS="0", MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc.stdout


def _experiment(name: str):
    """A script of experiments/ imported as a module (its functions, without running main)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


MOVED = ("adaptation_signal", "compare_control", "compare_evaluations", "lead_by_frame", "lead_by_steps", "pair_control",
         "pool_trainings", "probe_context_hedge", "probe_context_states", "probe_control_cost", "probe_experience_encoder")


def test_the_research_scripts_live_in_experiments_and_benchmarks_keeps_the_speed_benchmarks():
    scripts = {p.stem for p in (ROOT / "experiments").glob("*.py")}
    assert set(MOVED) <= scripts, sorted(set(MOVED) - scripts)
    left = {p.stem for p in (ROOT / "benchmarks").glob("*.py")} & {*MOVED, "bench_adaptation_signal"}
    assert not left, f"research scripts in benchmarks/: {sorted(left)}"


def test_adaptation_signal_prints_the_twin_figures_last(tmp_path):
    out = _run([str(ROOT / "experiments" / "adaptation_signal.py"), "--pairs", "2", "--pushes", "2",
                "--chained", "2", "--image-size", "32"], cwd=tmp_path, timeout=300)
    lines = out.strip().splitlines()
    fields = dict(item.split("=") for item in lines[-1].split())
    assert sorted(fields) == ["frac_ge1px", "twin_psnr32", "twin_psnr32_mean"], lines[-1]
    psnr, frac = float(fields["twin_psnr32"]), float(fields["frac_ge1px"])
    assert 0.0 < psnr <= 60.0 and 0.0 <= frac <= 1.0  # finite: identical frames are capped at 60 dB
    assert lines[0].startswith("2 look-alike pairs x 2 pushes") and "chained, end of push 2" in out


def test_adaptation_signal_measures_at_the_size_asked():
    import numpy as np
    import torch

    from evf_rl.envs.objects import catalogue
    from evf_rl.envs.pushing import VIEW_SIZE

    signal = _experiment("adaptation_signal")
    obj = catalogue("omnipush-sim").objects[0]
    frames = torch.zeros(3, 3, 64, 64, dtype=torch.uint8)  # [T, 3, S, S], as the env's ("push", "pixels")
    other = frames.clone()
    other[1:, :, 0, 0] = 255  # one white pixel in the frames after the first: a quarter-grey one at 32 px
    a = {"pixels": frames, "object_pose": torch.tensor([[0.0, 0.0, 0.0]])}
    b = {"pixels": other, "object_pose": torch.tensor([[VIEW_SIZE / 64, 0.0, 0.0]])}  # shifted by one 64 px pixel
    mse64, disp64 = signal.measure(a, b, obj, 64)
    mse32, disp32 = signal.measure(a, b, obj, 32)
    assert mse64 == pytest.approx(1 / 4096) and mse32 == pytest.approx((64 / 255) ** 2 / 1024)  # area-averaged
    assert disp64 == pytest.approx(1.0) and disp32 == pytest.approx(0.5)  # pixels of the size asked
    assert signal.summary(np.array([mse64]), np.array([disp64]), 64).startswith("PSNR64 per-push mean")


def test_probe_experience_encoder_prints_the_r2_line_last(tmp_path):
    from evf_rl.data.generate import generate_dataset
    from evf_rl.envs import catalogue

    cat = catalogue()
    ids = [*cat.split("seen")[:2], *cat.split("unseen")[:2]]
    generate_dataset(tmp_path / "data", objects=ids, pushes_per_object=8, workers=1, seed=0, image_size=32,
                     progress=False)
    out = _run([str(ROOT / "experiments" / "probe_experience_encoder.py"), "--data", "data", "--steps", "2",
                "--eval-batches", "1", "--batch-size", "2", "--variants", "paper", "state"], cwd=tmp_path, timeout=600)
    lines = out.strip().splitlines()
    assert lines[-1].startswith("probe_r2=") and "state_r2=" in lines[-1] and "best=paper" in lines[-1]
    assert any(line.startswith("state ") for line in lines) and any(line.startswith("paper ") for line in lines)
    # a bigger support set than the preset's, as the information-bound rows of make results use it
    out = _run([str(ROOT / "experiments" / "probe_experience_encoder.py"), "--data", "data", "--steps", "2",
                "--eval-batches", "1", "--batch-size", "2", "--variants", "state", "--support-size", "4"],
               cwd=tmp_path, timeout=600)
    assert "support 4 x 10 frames" in out and out.strip().splitlines()[-1].startswith("probe_r2=")


def test_probe_context_hedge_scores_own_twin_and_averaged_properties(tmp_path):
    from evf_rl.config import preset
    from evf_rl.data.generate import generate_dataset
    from evf_rl.training import train

    # two look-alike twins in each split (the catalogue makes every shape twice)
    generate_dataset(tmp_path / "data", objects=[0, 1, 50, 51], pushes_per_object=8, workers=1, seed=0, image_size=32,
                     progress=False)
    for kind in ("oracle", "savp"):
        cfg = preset("debug", model=kind)
        cfg.log.gif_every = 0
        train(cfg, data=tmp_path / "data", out=tmp_path / kind, steps=2, progress=False)
    out = _run([str(ROOT / "experiments" / "probe_context_hedge.py"), "--data", "data", "--oracle", "oracle",
                "--savp", "savp", "--horizon", "4", "6", "--clips-per-object", "2", "--support-size", "2",
                "--score-size", "16"], cwd=tmp_path, timeout=600)
    lines = out.strip().splitlines()
    assert lines[-1].startswith("own_minus_hedge=") and lines[-1].endswith("(2 + 4 frames)")
    assert sum("single-sample PSNR at 16 px" in line for line in lines) == 2  # the 32 px models, scored at 16
    assert sum("clips of 2 unseen objects with a twin" in line for line in lines) == 2  # one block per horizon
    for name in ("own - hedge", "own - mean", "own - twin", "own - SAVP", "hedge - SAVP"):
        assert sum(line.startswith(f"{name}:") for line in lines) == 2
    assert sum(line.strip().startswith("mean:") for line in lines) == 2  # the oracle on the pair's mean properties
    # the twins' properties differ, so the hedge is not the own prediction: the two are a finite PSNR apart
    assert 0 < float(lines[-1].split("own_vs_twin_psnr=")[1].split()[0]) < 100
    with pytest.raises(AssertionError, match="expected an oracle run"):
        _run([str(ROOT / "experiments" / "probe_context_hedge.py"), "--data", "data", "--oracle", "savp"],
             cwd=tmp_path, timeout=600)


def test_probe_context_hedge_scores_at_the_size_asked():
    import numpy as np
    import torch

    probe = _experiment("probe_context_hedge")
    target = torch.zeros(1, 2, 3, 4, 4)
    pred = target.clone()
    pred[:, :, :, 0, 0] = 1.0  # one wrong pixel in 16: MSE 1/16 at 4 px, (1/4)^2 / 4 = 1/64 at 2 px
    assert probe.clip_psnr(pred, target, 2).item() == pytest.approx(10 * np.log10(16))
    assert probe.clip_psnr(pred, target, 2, factor=2).item() == pytest.approx(10 * np.log10(64))


def test_compare_evaluations_pairs_two_evaluations_clip_by_clip(tmp_path):
    """A hand-computed case: per clip the oracle gains 1 and 3 dB, SAVP 0 and 1, so the lead gains 1.5."""
    import json

    def results(savp, oracle, clips=({"object_id": 50, "start": 0, "length": 22}, {"object_id": 51, "start": 9, "length": 22})):
        per = {m: {"horizons": {"10": {"per_clip": {"psnr": {"single": v}}}}} for m, v in (("SAVP", savp), ("oracle", oracle))}
        return {"clips": list(clips), "methods": per}

    for name, r in (("before", results([30.0, 31.0], [30.5, 31.0])), ("after", results([30.0, 32.0], [31.5, 34.0])),
                    ("other", results([30.0, 32.0], [31.5, 34.0], clips=({"object_id": 50, "start": 0, "length": 22},
                                                                          {"object_id": 52, "start": 0, "length": 22})))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(r))
    script = str(ROOT / "experiments" / "compare_evaluations.py")
    lines = _run([script, "--before", "before", "--after", "after"], cwd=tmp_path, timeout=120).strip().splitlines()
    assert any(line.startswith("2 + 10  SAVP: after − before") and "+0.50 dB" in line for line in lines)
    assert any(line.startswith("2 + 10  oracle: after − before") and "+2.00 dB" in line for line in lines)
    assert lines[-1].startswith("lead_change=1.500 ")
    module = _experiment("compare_evaluations")
    before, other = (json.loads((tmp_path / n / "results.json").read_text()) for n in ("before", "other"))
    with pytest.raises(ValueError, match=r"score different clips \(clip 1"):
        module.compare(before, other, reference="SAVP")
    with pytest.raises(ValueError, match="--reference 'EVF' is not in both"):
        module.compare(before, before, reference="EVF")


def test_pool_trainings_averages_each_clip_over_the_trainings(tmp_path):
    """A hand-computed case: three trainings lead by 1, 2 and 3 dB on every clip, so the pooled lead is
    2 dB with no clip noise, and the trainings' s.d. is 1; the rows are named per evaluation."""
    import json

    clips = [{"object_id": 50, "start": 0, "length": 22}, {"object_id": 51, "start": 9, "length": 22}]

    def results(lead, savp="SAVP", clips=clips):
        per = {savp: [30.0, 32.0], "oracle": [30.0 + lead, 32.0 + lead]}
        return {"clips": clips, "methods": {m: {"horizons": {"10": {"per_clip": {"psnr": {"single": v}}}}}
                                            for m, v in per.items()}}

    for name, r in (("a", results(1.0)), ("b", results(2.0, savp="SAVP (s1)")), ("c", results(3.0)),
                    ("other", results(3.0, clips=clips[:1]))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(r))
    script = str(ROOT / "experiments" / "pool_trainings.py")
    lines = _run([script, "--pair", "a", "oracle", "SAVP", "--pair", "b", "oracle", "SAVP (s1)", "--pair", "c",
                  "oracle", "SAVP"], cwd=tmp_path, timeout=120).strip().splitlines()
    assert "oracle - SAVP (s1) (b): +2.00 dB [+2.00, +2.00]" in "\n".join(lines)
    assert lines[-1] == "pooled_lead=2.000 ci_low=2.000 ci_high=2.000 sd_between=1.000 trainings=3"
    # the pooled share of a third row's pooled gain: EVF gains 1 dB where the oracle gains 2 (per clip)
    loaded = {n: json.loads((tmp_path / n / "results.json").read_text()) for n in ("a", "c")}
    for r in loaded.values():
        r["methods"]["EVF"] = {"horizons": {"10": {"per_clip": {"psnr": {"single": [31.0, 33.0]}}}}}
    share = _experiment("pool_trainings").pool(
        [(loaded["a"], "EVF", "SAVP", "a"), (loaded["c"], "EVF", "SAVP", "c")], share_of="oracle")[0]["share"]
    assert share.share == pytest.approx(0.5) and share.oracle_gain == pytest.approx(2.0)
    module = _experiment("pool_trainings")
    loaded = {n: json.loads((tmp_path / n / "results.json").read_text()) for n in ("a", "b", "other")}
    with pytest.raises(ValueError, match="other scores other clips than a"):
        module.pool([(loaded["a"], "oracle", "SAVP", "a"), (loaded["other"], "oracle", "SAVP", "other")])
    with pytest.raises(KeyError, match="no single-sample PSNR of 'SAVP' at horizon 10"):
        module.pool([(loaded["a"], "oracle", "SAVP", "a"), (loaded["b"], "oracle", "SAVP", "b")])
    with pytest.raises(ValueError, match="at least two trainings"):
        module.pool([(loaded["a"], "oracle", "SAVP", "a")])


def test_lead_by_steps_pools_the_trainings_scored_at_each_step_count(tmp_path):
    """A hand-computed case: seed 0 leads by 1 dB at 4,000 steps and 2 at 8,000, seed 1 by 3 at 8,000, on every
    clip, so the pooled lead at 8,000 is 2.5 dB with no clip noise and the trainings' s.d. is 0.71."""
    import json

    clips = [{"object_id": 50, "start": 0, "length": 22}, {"object_id": 51, "start": 9, "length": 22}]

    def results(lead, clips=clips):
        per = {"SAVP": [30.0, 32.0], "oracle": [30.0 + lead, 32.0 + lead]}
        return {"clips": clips, "methods": {m: {"horizons": {h: {"per_clip": {"psnr": {"single": v}}} for h in ("10", "20")}}
                                            for m, v in per.items()}}

    for name, r in (("a4", results(1.0)), ("a8", results(2.0)), ("b8", results(3.0)), ("other", results(3.0, clips[:1]))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(r))
    script = str(ROOT / "experiments" / "lead_by_steps.py")
    lines = _run([script, "--point", "s0", "4000", "a4", "--point", "s0", "8000", "a8", "--point", "s1", "8000", "b8",
                  "--out", "lead.png"], cwd=tmp_path, timeout=120).strip().splitlines()
    text = "\n".join(lines)
    assert "2 + 10    4000 steps  s0 +1.00 [+1.00, +1.00]\n" in text + "\n"
    assert "2 + 20    8000 steps  s0 +2.00 [+2.00, +2.00]  s1 +3.00 [+3.00, +3.00]  | pooled +2.50 [+2.50, +2.50], s.d. 0.71" in text
    assert lines[-1] == "lead_last=2.500 ci_low=2.500 ci_high=2.500 steps=8000 trainings=2"
    assert (tmp_path / "lead.png").stat().st_size > 10_000
    module = _experiment("lead_by_steps")
    loaded = {n: json.loads((tmp_path / n / "results.json").read_text()) for n in ("a4", "a8", "other")}
    with pytest.raises(ValueError, match="other scores other clips than a8 \\(both at 8000 steps\\)"):
        module.lead_by_steps([("s0", 8000, loaded["a8"], "a8"), ("s1", 8000, loaded["other"], "other")])
    with pytest.raises(ValueError, match="training 's0' is already scored at 4000 steps"):
        module.lead_by_steps([("s0", 4000, loaded["a4"], "a4"), ("s0", 4000, loaded["a8"], "a8")])
    with pytest.raises(KeyError, match="a4: no 'EVF' row"):
        module.lead_by_steps([("s0", 4000, loaded["a4"], "a4")], method="EVF")
    with pytest.raises(ValueError, match="no evaluations"):
        module.lead_by_steps([])


def test_lead_by_frame_pairs_two_methods_of_one_evaluation_window_by_window(tmp_path):
    """A hand-computed case: the oracle leads by 2 dB on the first frame and by nothing after it."""
    import json

    def method(rows):
        return {"per_clip": {"psnr": {"single_per_step": rows}}}

    results = {"protocol": {"horizons": [2, 4]},
               "methods": {"oracle": method([[32.0, 30.0, 28.0, 27.0], [34.0, 31.0, 29.0, 26.0]]),
                           "control": method([[30.0, 30.0, 28.0, 27.0], [32.0, 31.0, 29.0, 26.0]]),
                           "old": {"per_clip": {"psnr": {"single": [30.0, 31.0]}}}}}
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "results.json").write_text(json.dumps(results))
    script = str(ROOT / "experiments" / "lead_by_frame.py")
    lines = _run([script, "--results", "eval", "--method", "oracle", "--reference", "control"], cwd=tmp_path,
                 timeout=120).strip().splitlines()
    assert any(line.startswith("oracle − control, frames     1: +2.00 dB") for line in lines)
    assert any(line.startswith("oracle − control, frames   3-4: +0.00 dB") for line in lines)
    assert lines[-1] == "lead_first=2.000 lead_last=0.000 ci_last=0.000,0.000"
    module = _experiment("lead_by_frame")
    assert [r["frames"] for r in module.lead_by_frame(results, "control", "oracle")] == ["1", "2", "3-4", "1-2", "1-4"]
    assert any(line.startswith("oracle − control, frames   1-2: +1.00 dB") for line in lines)  # (2 + 0) / 2
    with pytest.raises(ValueError, match="'old' has no per-frame psnr values"):
        module.lead_by_frame(results, "old", "oracle")
    with pytest.raises(ValueError, match="method 'EVF' is not in this evaluation"):
        module.lead_by_frame(results, "EVF", "oracle")


def test_pair_control_pairs_two_methods_of_one_plan_table(tmp_path):
    """A hand-computed case: the oracle 10/30 mm, its control 20/40 mm on the same two episodes, so the
    difference is -10 mm on both (interval [-10, -10]) and the ratio 20/30."""
    import json

    def method(finals, seeds=(0, 0)):
        return {"episodes": [{"seed": seed, "object_id": oid, "final_mm": f, "errors_mm": [90.0, f]}
                             for seed, oid, f in zip(seeds, (50, 51), finals)]}

    table = {"task": "reposition", "split": "unseen", "settings": {"cost": "moments"},
             "methods": {"oracle": method([10.0, 30.0]),
                         "oracle (control)": method([20.0, 40.0]),
                         "EVF": {"episodes": [{"seed": 0, "object_id": 52, "final_mm": 1.0}] * 2}}}
    (tmp_path / "results.json").write_text(json.dumps({"results": {"reposition": {"unseen": table}}}))
    script = str(ROOT / "experiments" / "pair_control.py")
    lines = _run([script, "--results", str(tmp_path), "--method", "oracle", "--reference", "oracle (control)"],
                 cwd=tmp_path, timeout=120).strip().splitlines()
    assert "cost moments" in lines[0]
    assert lines[1] == ("oracle vs oracle (control) (n=2): 20.0 against 30.0 mm, difference -10.0 [-10.0, -10.0] mm, "
                        "ratio 0.67 [0.50, 0.75]")
    assert lines[2] == "  after each push, oracle: 90.0 20.0"
    assert lines[-1] == "ratio=0.667 ci_low=0.500 ci_high=0.750 diff_mm=-10.00"
    module = _experiment("pair_control")
    with pytest.raises(ValueError, match="other episodes"):
        module.pair(table, "EVF", "oracle")
    with pytest.raises(ValueError, match="'oracle' is paired with itself"):
        module.pair(table, "oracle", "oracle")
    # the same two episodes as two calls' tables (seeds 0 and 1), pooled: the same pairs and figures
    halves = []
    for k in (0, 1):
        part = {**table, "methods": {label: {"episodes": [{**m["episodes"][k], "seed": k}]}
                                     for label, m in table["methods"].items() if label != "EVF"}}
        (tmp_path / f"part{k}").mkdir()
        (tmp_path / f"part{k}" / "results.json").write_text(json.dumps({"results": {"reposition": {"unseen": part}}}))
        halves.append(part)
    pooled = _run([script, "--results", str(tmp_path / "part0"), str(tmp_path / "part1"), "--method", "oracle",
                   "--reference", "oracle (control)"], cwd=tmp_path, timeout=120).strip().splitlines()
    assert pooled[1:] == lines[1:] and " + " in pooled[0]
    with pytest.raises(ValueError, match="more than one"):  # the same episode in both
        module.pool([halves[0], halves[0]], ["a", "b"])
    with pytest.raises(ValueError, match=r"b: another protocol than a \(settings \['cost'\] differ\)"):
        module.pool([halves[0], {**halves[1], "settings": {"cost": "pixel"}}], ["a", "b"])
    with pytest.raises(ValueError, match=r"'SAVP': not in the table \(it holds \['EVF', 'oracle'"):
        module.pair(table, "SAVP", "oracle")


def test_compare_control_pairs_two_plan_outputs_episode_by_episode(tmp_path):
    """A hand-computed case over two episodes: SAVP 40/60 -> 30/50 mm, EVF 30/50 -> 10/20 mm, so EVF's ratio
    to SAVP moves from 80/100 = 0.8 to 30/80 = 0.375."""
    import json

    def plan(savp, evf, cost, goal_x=0.05):
        def episodes(finals):
            return [{"seed": 0, "object_id": oid, "start_pose": [0.0, 0.0, 0.0], "goal_pose": [goal_x, 0.0, 0.0],
                     "final_mm": f} for oid, f in zip((50, 51), finals)]
        return {"task": "reposition", "split": "unseen", "settings": {"cost": cost},
                "methods": {"SAVP": {"episodes": episodes(savp)}, "EVF": {"episodes": episodes(evf)}}}

    for name, r in (("before", plan([40.0, 60.0], [30.0, 50.0], "pixel")),
                    ("after", plan([30.0, 50.0], [10.0, 20.0], "moments")),
                    ("other", plan([30.0, 50.0], [10.0, 20.0], "moments", goal_x=0.06))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(r))
    script = str(ROOT / "experiments" / "compare_control.py")
    lines = _run([script, "--before", "before", "--after", "after"], cwd=tmp_path, timeout=120).strip().splitlines()
    assert "cost pixel" in lines[0] and "cost moments" in lines[0]
    assert any(line.startswith("| SAVP | 50.0 | 40.0 | -10.0 [") for line in lines)
    assert any(line.startswith("| EVF | 40.0 | 15.0 | -25.0 [") and "| 0.80 [" in line and "| 0.38 [" in line
               for line in lines)
    assert lines[-1].startswith("ratio_change=-0.425 ") and lines[-1].endswith("method=EVF")
    module = _experiment("compare_control")
    before, other = (json.loads((tmp_path / n / "results.json").read_text()) for n in ("before", "other"))
    with pytest.raises(ValueError, match=r"other episodes than SAVP in --before \(episode 0"):
        module.compare(before, other)
    with pytest.raises(ValueError, match="reference 'oracle' must be in both"):
        module.compare(before, before, reference="oracle")


def test_the_control_cost_probe_compares_imagined_and_real_pushes(tmp_path, runs, capsys):
    probe = _experiment("probe_control_cost")
    # its statistics on hand-computed cases
    assert probe.rank_corr(np.array([1, 2, 3, 4]), np.array([10, 20, 30, 40])) == pytest.approx(1.0)
    assert probe.rank_corr(np.array([1, 2, 3]), np.array([3, 2, 1])) == pytest.approx(-1.0)
    # ties get their mean rank: ranks (0, 1.5, 1.5, 3) against (0, 1, 2, 3)
    assert probe.rank_corr(np.array([1, 2, 2, 3]), np.array([1, 2, 3, 4])) == pytest.approx(
        np.corrcoef([0, 1.5, 1.5, 3], [0, 1, 2, 3])[0, 1])
    assert math.isnan(probe.rank_corr(np.ones(3), np.arange(3)))
    frames = torch.full((2, 3, 8, 8), 0.5)
    frames[:, :, 2:4, 2:4] = 0.9  # a 2 x 2 object, 0.4 from the table
    pusher = torch.zeros(2, 1, 8, 8, dtype=torch.bool)
    pusher[1, 0, 3, 3] = True  # grown by a pixel, it hides the whole object
    np.testing.assert_allclose(probe.object_ink(frames, pusher), [1.6, 0.0], atol=1e-6)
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

    probe = _experiment("probe_context_states")
    # the push on a hand-computed case (its R² is evf_rl.evaluation.statistics.r_squared's, tested there)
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


def test_walkers_style_twins_compare_identical_draws_and_write_their_figures(tmp_path):
    ws = _experiment("walkers_signal")
    a = np.zeros((2, 3, 4, 4), np.uint8)
    assert ws.pooled_psnr(a, a) == ws.MAX_DB
    b = a.copy()
    b[..., 0, 0] = 255  # one pixel of 16 fully off: MSE 1/16, 12.04 dB
    assert math.isclose(ws.pooled_psnr(a, b), 10 * math.log10(16), rel_tol=1e-9)
    with pytest.raises(SystemExit):
        ws.main(["--frames", "10"])  # no future frame after the 10 context frames


@pytest.mark.slow  # about 25 s: 9 persons x 24 videos
def test_walkers_signal_writes_the_figures_its_spec_claims(tmp_path):
    import json

    figures = _experiment("walkers_signal").main(["--frames", "12", "--out", str(tmp_path)])
    written = json.loads((tmp_path / "results.json").read_text())["figures"]
    assert written == figures and written["future_minus_context"]["n"] == 6 * 4 * 36
    assert 0 < written["context_psnr32"] < 60 and 0 < written["future_psnr32"] < 60


def test_lever_table_reads_the_committed_lever_evaluation_and_names_the_protocols_pick(capsys):
    levers = ROOT / "results" / "evf-end-to-end" / "levers-s0"
    text = _experiment("lever_table").main([str(levers), "--oracle-from", str(levers)])
    rows = [line for line in text.splitlines() if line.startswith("| EVF (")]
    assert len(rows) == 4 and all(row.count("|") == 9 for row in rows)
    # the two-stage EVF is shown but is not a lever: the pick is among the end-to-end ones
    assert text.splitlines()[-1] == "protocol pick (largest own - twin drop over 2 + 10): EVF (evf-warm-s0/ema)"
