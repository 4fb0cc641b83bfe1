"""Subprocess smoke tests of the README's Python examples and the benchmark scripts with tiny budgets
(the recipes of examples/ are tested in tests/test_examples.py)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(args, cwd, timeout=900):
    env = dict(os.environ, MUJOCO_GL="egl", RL_WARNINGS="0", MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc.stdout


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


def test_bench_planner_prints_the_ratios_and_the_icem_line_last(tmp_path):
    out = _run([str(ROOT / "benchmarks" / "bench_planner.py"), "--candidates", "16", "--top-k", "4", "--horizon", "1",
                "--iters", "1", "--repeats", "1", "--image-size", "16", "--action-mode", "push", "--icem",
                "--icem-seeds", "1"], cwd=tmp_path, timeout=600)
    lines = out.strip().splitlines()
    assert lines[-3].startswith("time_ratio=") and "memory_ratio=" in lines[-3] and lines[-3].endswith("mode=push")
    assert lines[-2].startswith("final cost") and "cem " in lines[-2]
    ratio = float(lines[-1].split()[0].split("=")[1])
    assert lines[-1].startswith("icem_sample_ratio=") and (0 < ratio <= 1 or ratio == float("inf"))


def test_bench_soak_prints_the_rss_growth_last(tmp_path):
    out = _run([str(ROOT / "benchmarks" / "bench_soak.py"), "--replans", "2", "--steps", "2", "--warmup", "1",
                "--candidates", "8"], cwd=tmp_path, timeout=600)
    last = out.strip().splitlines()[-1]
    planner, training = (float(x) for x in last.split("=")[1].split(","))
    assert last.startswith("rss_growth_mb=") and abs(planner) < 1e4 and abs(training) < 1e4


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
