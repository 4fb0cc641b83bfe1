"""Subprocess smoke tests of the recipes and benchmark scripts with tiny budgets."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def _run(args, cwd, timeout=900):
    env = dict(os.environ, MUJOCO_GL="egl", RL_WARNINGS="0", MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc.stdout


@pytest.mark.slow
def test_train_evf_example_runs(tmp_path):
    spec = yaml.safe_load((ROOT / "examples" / "train_evf.yaml").read_text())
    spec["data"].update(objects=[0, 1, 50], pushes_per_object=4, workers=1)
    spec["overrides"] = {"optim": {"steps": 2, "ema_decay": 0.99}, "log": {"checkpoint_every": 1, "gif_every": 2},
                         "data": {"support_size": 2, "clip_length": 6, "support_length": 6}}
    spec["eval"]["samples"] = 2
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(spec))
    out = _run([str(ROOT / "examples" / "train_evf.py"), "--config", str(cfg), "--out", "runs/ex"], cwd=tmp_path)
    assert "trained 2 steps" in out and "trained weights, psnr:" in out and "averaged weights, psnr:" in out
    assert (tmp_path / "runs" / "ex" / "example.gif").stat().st_size > 0


# what the README's two Python examples must still show; each is checked after they run
README_CHECKS = """
assert batch.batch_size == (8,) and batch["query", "pixels"].shape[:2] == (8, 12), batch
assert batch["support", "pixels"].shape[:3] == (8, 5, 12), batch
assert {"loss_reconstruction", "loss_kl_z", "loss_kl_context"} <= set(terms.keys()), list(terms.keys())
assert imagined["query", "pred_pixels"].shape == (8, 10, 11, 3, 64, 64), imagined["query", "pred_pixels"].shape
assert rollout.batch_size == (2,) and torch.isfinite(rollout["next", "goal_distance"]).all()
print("readme examples ok")
"""


@pytest.mark.slow  # ~80 s; as written, its planning budget takes ~13 min on 2 cores
def test_the_readme_python_examples_run_on_a_dataset_at_the_path_they_name(tmp_path):
    _run(["-m", "evf_rl.cli", "generate", "--out", "data/omnipush-sim", "--objects", "4", "--pushes-per-object",
          "12", "--no-progress"], cwd=tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert len(blocks) == 2 and "make_world_model" in blocks[0] and "VisualMPCPolicy" in blocks[1]
    mpc = blocks[1]
    for written, cut in {"num_candidates=200, top_k=10": "num_candidates=8, top_k=2, optim_steps=1",
                         "env.rollout(5, policy)": "env.rollout(2, policy)"}.items():
        assert written in mpc, f"the README's MPC example no longer has {written!r}: update this test's cut"
        mpc = mpc.replace(written, cut)
    (tmp_path / "readme.py").write_text(blocks[0] + mpc + README_CHECKS)
    assert "readme examples ok" in _run(["readme.py"], cwd=tmp_path)


@pytest.mark.slow
def test_bench_train_step_prints_the_ratio_last(tmp_path):
    out = _run([str(ROOT / "benchmarks" / "bench_train_step.py"), "--presets", "debug", "--repeats", "1"],
               cwd=tmp_path)
    assert out.strip().splitlines()[-1].startswith("overhead=")


@pytest.mark.slow
def test_bench_generate_prints_the_ratio_last(tmp_path):
    out = _run([str(ROOT / "benchmarks" / "bench_generate.py"), "--objects", "2", "--pushes", "2", "--naive-objects", "2",
                "--naive-pushes", "1", "--repeats", "1", "--image-size", "16", "--stage-objects", "2",
                "--stage-pushes", "2"], cwd=tmp_path)
    lines = out.strip().splitlines()
    assert lines[-1].startswith("speedup=") and float(lines[-1].split("=")[1]) > 0
    assert any(line.startswith("fast path stages") for line in lines)


def test_bench_physics_prints_the_ratio_last(tmp_path):
    out = _run([str(ROOT / "benchmarks" / "bench_physics.py"), "--per-family", "1", "--reference-dt", "0.001"],
               cwd=tmp_path)
    lines = out.strip().splitlines()
    ratio = float(lines[-1].split("=")[1])
    # the ratio is a timing (load-dependent): only its form is checked; the physics figures are checked below
    assert lines[-1].startswith("cost_ratio=") and 0 < ratio < float("inf")
    assert "8 pushes" in lines[0] and "worst penetration" in out
    # the task at the reference's own step: no error against it, and the reference's against half its step
    out = _run([str(ROOT / "benchmarks" / "bench_physics.py"), "--per-family", "1", "--dt", "0.002",
                "--reference-dt", "0.002", "--check-reference"], cwd=tmp_path)
    assert "final position error mean 0.00 / median 0.00 / max 0.00 mm" in out
    (step,) = [x for x in out.splitlines() if x.startswith("the reference against dt 1 ms")]
    (rough,) = [x for x in out.splitlines() if x.startswith("the reference against 1 % more pusher friction")]
    assert float(step.split("max ")[1].split(" mm")[0]) > 0  # dt 2 ms and 1 ms do differ
    assert float(rough.split("max ")[1].split(" mm")[0]) > 0
    # an mjOption field changes the task side only: now it differs from the reference at the same step
    out = _run([str(ROOT / "benchmarks" / "bench_physics.py"), "--per-family", "1", "--dt", "0.002",
                "--reference-dt", "0.002", "--option", "impratio=10"], cwd=tmp_path)
    assert "impratio 10;" in out and "max 0.00 mm" not in out.splitlines()[1]
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_physics.py"), "--option", "impratioo=10"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert bad.returncode != 0 and "numeric mjOption field" in bad.stderr


def test_bench_adaptation_signal_prints_the_twin_figures_last(tmp_path):
    out = _run([str(ROOT / "benchmarks" / "bench_adaptation_signal.py"), "--pairs", "2", "--pushes", "2",
                "--chained", "2", "--image-size", "32"], cwd=tmp_path, timeout=300)
    lines = out.strip().splitlines()
    fields = dict(item.split("=") for item in lines[-1].split())
    assert sorted(fields) == ["frac_ge1px", "twin_psnr32", "twin_psnr32_mean"], lines[-1]
    psnr, frac = float(fields["twin_psnr32"]), float(fields["frac_ge1px"])
    assert 0.0 < psnr <= 60.0 and 0.0 <= frac <= 1.0  # finite: identical frames are capped at 60 dB
    assert lines[0].startswith("2 look-alike pairs x 2 pushes") and "chained, end of push 2" in out


def _benchmark_module(name: str):
    """A script of benchmarks/ imported as a module (its functions, without running main)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_adaptation_signal_measures_at_the_size_asked():
    import numpy as np
    import torch

    from evf_rl.envs.objects import catalogue
    from evf_rl.envs.pushing import VIEW_SIZE

    bench = _benchmark_module("bench_adaptation_signal")
    obj = catalogue("omnipush-sim").objects[0]
    frames = torch.zeros(3, 3, 64, 64, dtype=torch.uint8)  # [T, 3, S, S], as the env's ("push", "pixels")
    other = frames.clone()
    other[1:, :, 0, 0] = 255  # one white pixel in the frames after the first: a quarter-grey one at 32 px
    a = {"pixels": frames, "object_pose": torch.tensor([[0.0, 0.0, 0.0]])}
    b = {"pixels": other, "object_pose": torch.tensor([[VIEW_SIZE / 64, 0.0, 0.0]])}  # shifted by one 64 px pixel
    mse64, disp64 = bench.measure(a, b, obj, 64)
    mse32, disp32 = bench.measure(a, b, obj, 32)
    assert mse64 == pytest.approx(1 / 4096) and mse32 == pytest.approx((64 / 255) ** 2 / 1024)  # area-averaged
    assert disp64 == pytest.approx(1.0) and disp32 == pytest.approx(0.5)  # pixels of the size asked
    assert bench.summary(np.array([mse64]), np.array([disp64]), 64).startswith("PSNR64 per-push mean")


def test_oracle_bound_example_runs(tmp_path):
    out = _run([str(ROOT / "examples" / "oracle_bound.py"), "--steps", "2", "--pairs", "1", "--pushes", "4",
                "--data", "data", "--out", "runs/ob"], cwd=tmp_path, timeout=600)
    assert "SAVP: trained 2 steps" in out and "oracle: trained 2 steps" in out
    lines = out.strip().splitlines()
    assert lines[-2].startswith("oracle - SAVP: ") and lines[-1].startswith("oracle: own - twin's: ")
    assert "over 8 clips" in lines[-1]  # 2 unseen objects x 4 clips
    assert (tmp_path / "runs" / "ob").is_dir()


def test_visual_mpc_example_runs(tmp_path):
    import re

    out = _run([str(ROOT / "examples" / "visual_mpc.py"), "--episodes", "2", "--candidates", "16", "--top-k", "4",
                "--iterations", "1", "--pushes", "3", "--cost", "moments"], cwd=tmp_path, timeout=600)
    lines = [ln for ln in out.strip().splitlines() if ln.startswith("episode ")]
    assert len(lines) == 2
    for line in lines:
        start, model, simulator = (float(x) for x in re.findall(r"([\d.]+) mm", line))
        assert start == 50.0 and model >= 0
        assert simulator < start  # the ceiling moves the object toward its goal (seeded)


def test_bench_planner_prints_the_ratios_and_the_icem_line_last(tmp_path):
    out = _run([str(ROOT / "benchmarks" / "bench_planner.py"), "--candidates", "16", "--top-k", "4", "--horizon", "1",
                "--iters", "1", "--repeats", "1", "--image-size", "16", "--action-mode", "push", "--icem",
                "--icem-seeds", "1"], cwd=tmp_path, timeout=600)
    lines = out.strip().splitlines()
    assert lines[-3].startswith("time_ratio=") and "memory_ratio=" in lines[-3] and lines[-3].endswith("mode=push")
    assert lines[-2].startswith("final cost") and "cem " in lines[-2]
    ratio = float(lines[-1].split()[0].split("=")[1])
    assert lines[-1].startswith("icem_sample_ratio=") and (0 < ratio <= 1 or ratio == float("inf"))


def test_probe_experience_encoder_prints_the_r2_line_last(tmp_path):
    from evf_rl.data.generate import generate_dataset
    from evf_rl.envs import catalogue

    cat = catalogue()
    ids = [*cat.split("seen")[:2], *cat.split("unseen")[:2]]
    generate_dataset(tmp_path / "data", objects=ids, pushes_per_object=8, workers=1, seed=0, image_size=32,
                     progress=False)
    out = _run([str(ROOT / "benchmarks" / "probe_experience_encoder.py"), "--data", "data", "--steps", "2",
                "--eval-batches", "1", "--batch-size", "2", "--variants", "paper", "state"], cwd=tmp_path, timeout=600)
    lines = out.strip().splitlines()
    assert lines[-1].startswith("probe_r2=") and "state_r2=" in lines[-1] and "best=paper" in lines[-1]
    assert any(line.startswith("state ") for line in lines) and any(line.startswith("paper ") for line in lines)
    # a bigger support set than the preset's, as the information-bound rows of make results use it
    out = _run([str(ROOT / "benchmarks" / "probe_experience_encoder.py"), "--data", "data", "--steps", "2",
                "--eval-batches", "1", "--batch-size", "2", "--variants", "state", "--support-size", "4"],
               cwd=tmp_path, timeout=600)
    assert "support 4 x 10 frames" in out and out.strip().splitlines()[-1].startswith("probe_r2=")


def test_bench_soak_prints_the_rss_growth_last(tmp_path):
    out = _run([str(ROOT / "benchmarks" / "bench_soak.py"), "--replans", "2", "--steps", "2", "--warmup", "1",
                "--candidates", "8"], cwd=tmp_path, timeout=600)
    last = out.strip().splitlines()[-1]
    planner, training = (float(x) for x in last.split("=")[1].split(","))
    assert last.startswith("rss_growth_mb=") and abs(planner) < 1e4 and abs(training) < 1e4


def test_two_stage_evf_example_runs(tmp_path, tiny_dataset):
    """Stage 1: a tiny oracle; stage 2: the recipe; the result loads and imagines as an EVF run."""
    import torch

    from evf_rl.checkpoints import load_world_model
    from evf_rl.config import preset
    from evf_rl.data import EpisodicDataset
    from evf_rl.training import train

    cfg = preset("debug", model="oracle")
    cfg.model.oracle_frame = "object"  # the synthetic dataset records one hidden property
    cfg.log.gif_every = 0
    train(cfg, data=tiny_dataset, out=tmp_path / "oracle", steps=2, progress=False)
    out = _run([str(ROOT / "examples" / "two_stage_evf.py"), "--oracle-run", str(tmp_path / "oracle"),
                "--data", str(tiny_dataset), "--out", str(tmp_path / "two-stage"), "--steps", "3"], cwd=tmp_path)
    assert "stage 2: 3 steps" in out and "kind evf, E(c|S) = TrackingExperienceEncoder" in out
    model = load_world_model(tmp_path / "two-stage")
    oracle = load_world_model(tmp_path / "oracle")
    assert model.kind == "evf" and model.hparams["experience_encoder"] == "track"
    assert model.hparams["context_mode"] == "mean"
    for (name, p), q in zip(model.predictor.named_parameters(), oracle.predictor.parameters()):
        assert torch.equal(p, q), name  # the oracle's generator, unchanged
    ds = EpisodicDataset(tiny_dataset, split="unseen", clip_length=cfg.data.clip_length, support_size=2,
                         support_length=cfg.data.support_length)
    pred = model.imagine(ds.sample(2), num_samples=2)["query", "pred_pixels"]
    assert pred.shape[:2] == (2, 2) and torch.isfinite(pred).all()
    # stage 3: the run's saved config rebuilds its model, so it trains on end to end from it
    from evf_rl.checkpoints import load_checkpoint
    from evf_rl.config import config_from_dict

    assert "stage 3 (optional): evf-rl train" in out and "--context-dim 1 --context-mode mean" in out
    config = config_from_dict(load_checkpoint(tmp_path / "two-stage")["config"])
    assert train(config, data=tiny_dataset, out=tmp_path / "e2e", steps=1, init_from=tmp_path / "two-stage",
                 progress=False).steps == 1


@pytest.mark.slow  # ~40-56 s: `make test` stays under 10 minutes; `make test-slow` runs it
def test_bench_planner_icem_on_a_trained_run_plans_real_problems(tmp_path, tiny_dataset):
    from evf_rl.config import preset
    from evf_rl.training import train

    cfg = preset("debug", model="savp")
    cfg.log.gif_every = 0
    train(cfg, data=tiny_dataset, out=tmp_path / "savp", steps=2, progress=False)
    out = _run([str(ROOT / "benchmarks" / "bench_planner.py"), "--candidates", "16", "--top-k", "4", "--horizon", "1",
                "--iters", "2", "--repeats", "1", "--image-size", "16", "--action-mode", "push", "--icem",
                "--icem-seeds", "2", "--icem-run", str(tmp_path / "savp"), "--icem-data", str(tiny_dataset)],
               cwd=tmp_path, timeout=600)
    lines = out.strip().splitlines()
    costs = dict(item.rsplit(" ", 1) for item in lines[-2].split(": ", 1)[1].split(", "))
    assert {"cem", "cem_best_sample"} <= set(costs) and all(0 <= float(v) < 1e3 for v in costs.values())
    assert lines[-1].startswith("icem_sample_ratio=")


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
    out = _run([str(ROOT / "benchmarks" / "probe_context_hedge.py"), "--data", "data", "--oracle", "oracle",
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
        _run([str(ROOT / "benchmarks" / "probe_context_hedge.py"), "--data", "data", "--oracle", "savp"],
             cwd=tmp_path, timeout=600)


def test_probe_context_hedge_scores_at_the_size_asked():
    import numpy as np
    import torch

    probe = _benchmark_module("probe_context_hedge")
    target = torch.zeros(1, 2, 3, 4, 4)
    pred = target.clone()
    pred[:, :, :, 0, 0] = 1.0  # one wrong pixel in 16: MSE 1/16 at 4 px, (1/4)^2 / 4 = 1/64 at 2 px
    assert probe._psnr(pred, target, 2).item() == pytest.approx(10 * np.log10(16))
    assert probe._psnr(pred, target, 2, factor=2).item() == pytest.approx(10 * np.log10(64))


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
    script = str(ROOT / "benchmarks" / "compare_evaluations.py")
    lines = _run([script, "--before", "before", "--after", "after"], cwd=tmp_path, timeout=120).strip().splitlines()
    assert any(line.startswith("2 + 10  SAVP: after − before") and "+0.50 dB" in line for line in lines)
    assert any(line.startswith("2 + 10  oracle: after − before") and "+2.00 dB" in line for line in lines)
    assert lines[-1].startswith("lead_change=1.500 ")
    module = _benchmark_module("compare_evaluations")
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
    script = str(ROOT / "benchmarks" / "pool_trainings.py")
    lines = _run([script, "--pair", "a", "oracle", "SAVP", "--pair", "b", "oracle", "SAVP (s1)", "--pair", "c",
                  "oracle", "SAVP"], cwd=tmp_path, timeout=120).strip().splitlines()
    assert "oracle - SAVP (s1) (b): +2.00 dB [+2.00, +2.00]" in "\n".join(lines)
    assert lines[-1] == "pooled_lead=2.000 ci_low=2.000 ci_high=2.000 sd_between=1.000 trainings=3"
    # the pooled share of a third row's pooled gain: EVF gains 1 dB where the oracle gains 2 (per clip)
    loaded = {n: json.loads((tmp_path / n / "results.json").read_text()) for n in ("a", "c")}
    for r in loaded.values():
        r["methods"]["EVF"] = {"horizons": {"10": {"per_clip": {"psnr": {"single": [31.0, 33.0]}}}}}
    share = _benchmark_module("pool_trainings").pool(
        [(loaded["a"], "EVF", "SAVP", "a"), (loaded["c"], "EVF", "SAVP", "c")], share_of="oracle")[0]["share"]
    assert share.share == pytest.approx(0.5) and share.oracle_gain == pytest.approx(2.0)
    module = _benchmark_module("pool_trainings")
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
    script = str(ROOT / "benchmarks" / "lead_by_steps.py")
    lines = _run([script, "--point", "s0", "4000", "a4", "--point", "s0", "8000", "a8", "--point", "s1", "8000", "b8",
                  "--out", "lead.png"], cwd=tmp_path, timeout=120).strip().splitlines()
    text = "\n".join(lines)
    assert "2 + 10    4000 steps  s0 +1.00 [+1.00, +1.00]\n" in text + "\n"
    assert "2 + 20    8000 steps  s0 +2.00 [+2.00, +2.00]  s1 +3.00 [+3.00, +3.00]  | pooled +2.50 [+2.50, +2.50], s.d. 0.71" in text
    assert lines[-1] == "lead_last=2.500 ci_low=2.500 ci_high=2.500 steps=8000 trainings=2"
    assert (tmp_path / "lead.png").stat().st_size > 10_000
    module = _benchmark_module("lead_by_steps")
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
    script = str(ROOT / "benchmarks" / "lead_by_frame.py")
    lines = _run([script, "--results", "eval", "--method", "oracle", "--reference", "control"], cwd=tmp_path,
                 timeout=120).strip().splitlines()
    assert any(line.startswith("oracle − control, frames     1: +2.00 dB") for line in lines)
    assert any(line.startswith("oracle − control, frames   3-4: +0.00 dB") for line in lines)
    assert lines[-1] == "lead_first=2.000 lead_last=0.000 ci_last=0.000,0.000"
    module = _benchmark_module("lead_by_frame")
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
    script = str(ROOT / "benchmarks" / "pair_control.py")
    lines = _run([script, "--results", str(tmp_path), "--method", "oracle", "--reference", "oracle (control)"],
                 cwd=tmp_path, timeout=120).strip().splitlines()
    assert "cost moments" in lines[0]
    assert lines[1] == ("oracle vs oracle (control) (n=2): 20.0 against 30.0 mm, difference -10.0 [-10.0, -10.0] mm, "
                        "ratio 0.67 [0.50, 0.75]")
    assert lines[2] == "  after each push, oracle: 90.0 20.0"
    assert lines[-1] == "ratio=0.667 ci_low=0.500 ci_high=0.750 diff_mm=-10.00"
    module = _benchmark_module("pair_control")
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
    script = str(ROOT / "benchmarks" / "compare_control.py")
    lines = _run([script, "--before", "before", "--after", "after"], cwd=tmp_path, timeout=120).strip().splitlines()
    assert "cost pixel" in lines[0] and "cost moments" in lines[0]
    assert any(line.startswith("| SAVP | 50.0 | 40.0 | -10.0 [") for line in lines)
    assert any(line.startswith("| EVF | 40.0 | 15.0 | -25.0 [") and "| 0.80 [" in line and "| 0.38 [" in line
               for line in lines)
    assert lines[-1].startswith("ratio_change=-0.425 ") and lines[-1].endswith("method=EVF")
    module = _benchmark_module("compare_control")
    before, other = (json.loads((tmp_path / n / "results.json").read_text()) for n in ("before", "other"))
    with pytest.raises(ValueError, match=r"other episodes than SAVP in --before \(episode 0"):
        module.compare(before, other)
    with pytest.raises(ValueError, match="reference 'oracle' must be in both"):
        module.compare(before, before, reference="oracle")
