"""Subprocess runs of the recipes in examples/ on tiny configs; each checks what the recipe prints last."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_script(args: list[str], cwd: Path, timeout: int = 600, check: bool = True) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="egl", RL_WARNINGS="0", MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    if check:
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


def tiny_config(name: str) -> dict:
    """The recipe's YAML with its ``tiny`` block applied, as ``--tiny`` resolves it."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(EXAMPLES / f"{name}.yaml")
    tiny = cfg.pop("tiny")
    return OmegaConf.to_container(OmegaConf.merge(cfg, tiny))


def last_fields(stdout: str) -> dict[str, str]:
    """``key=value`` fields of the last line printed."""
    return dict(item.split("=", 1) for item in stdout.strip().splitlines()[-1].split())


def test_model_based_loop_tiny_collects_trains_and_plans(tmp_path):
    from evf_rl.checkpoints import load_checkpoint, load_world_model
    from evf_rl.data import read_manifest
    from evf_rl.envs.pushing import FRAMES_PER_PUSH

    cfg = tiny_config("model_based_loop")
    out = run_script([str(EXAMPLES / "model_based_loop.py"), "--tiny", "out=run"], cwd=tmp_path).stdout
    last = out.strip().splitlines()[-1]
    assert re.fullmatch(r"collected_frames=\d+ trained_steps=\d+ goal_distance_mm=\d+\.\d", last), last
    fields = last_fields(out)
    pushes_per_env = cfg["env"]["pushes_per_episode"] * cfg["collector"]["episodes_per_iteration"] * \
        cfg["collector"]["iterations"]
    frames = int(fields["collected_frames"])
    assert frames > 0 and frames == len(cfg["env"]["objects"]) * pushes_per_env
    steps = int(fields["trained_steps"])
    assert steps == cfg["collector"]["iterations"] * cfg["optimization"]["updates_per_iteration"]
    distance = float(fields["goal_distance_mm"])
    assert 0.0 <= distance < 1000.0
    # every collected push went through the replay buffer into the objects' shards
    manifest = read_manifest(tmp_path / "run" / "data")
    shards = {int(v["object_id"]): v["num_frames"] for v in manifest["shards"].values()}
    assert shards == {oid: pushes_per_env * FRAMES_PER_PUSH for oid in cfg["env"]["objects"]}
    # the logged final distance is the printed one; the trained model is a run evf-rl reads
    with open(tmp_path / "run" / "logs" / "scalars" / "eval" / "goal_distance_mm.csv") as f:
        ((step, logged),) = list(csv.reader(f))
    assert int(step) == frames and f"{float(logged):.1f}" == fields["goal_distance_mm"]
    state = load_checkpoint(tmp_path / "run")
    assert state["step"] == steps and state["config"]["data"]["clip_length"] == cfg["replay_buffer"]["clip_length"]
    assert load_world_model(tmp_path / "run").image_size == cfg["model"]["image_size"]


def load_recipe(name: str):
    """A recipe of examples/ imported as a module (its functions, without running main)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name, key", [("model_based_loop", "collector.iterations"), ("train_evf", "optimization.steps")])
def test_recipe_configs_apply_tiny_then_the_overrides_and_refuse_unknown_keys(name, key):
    from omegaconf.errors import ConfigKeyError

    recipe = load_recipe(name)
    section, field = key.split(".")
    assert recipe.load_config(["--tiny"])[section][field] == tiny_config(name)[section][field]
    assert recipe.load_config(["--tiny", f"{key}=7"])[section][field] == 7  # the command line wins
    with pytest.raises(ConfigKeyError, match=f"{field}z"):
        recipe.load_config(["--tiny", f"{key}z=7"])


def test_model_based_loop_refuses_a_run_directory_with_pushes_in_it(tmp_path, monkeypatch):
    (tmp_path / "run" / "data").mkdir(parents=True)
    monkeypatch.setattr(sys, "argv", ["model_based_loop.py", "--tiny", f"out={tmp_path / 'run'}"])
    with pytest.raises(SystemExit, match="an earlier run's pushes"):
        load_recipe("model_based_loop").main()


def test_train_evf_example_trains_resumes_and_writes_a_run_evaluate_reads(tmp_path):
    from evf_rl.checkpoints import load_checkpoint

    cfg = tiny_config("train_evf")
    steps = cfg["optimization"]["steps"]
    args = [str(EXAMPLES / "train_evf.py"), "--tiny", "out=run", "data.path=data"]
    out = run_script(args, cwd=tmp_path).stdout
    fields = last_fields(out)
    assert sorted(fields) == ["psnr", "ssim", "trained_steps"] and int(fields["trained_steps"]) == steps
    assert 0 < float(fields["psnr"]) < 100 and -1 <= float(fields["ssim"]) <= 1
    assert load_checkpoint(tmp_path / "run")["step"] == steps and (tmp_path / "run" / "example.gif").stat().st_size
    # a second call resumes from the checkpoint and trains only the steps added
    out = run_script([*args, f"optimization.steps={steps + 2}"], cwd=tmp_path).stdout
    assert last_fields(out)["trained_steps"] == str(steps + 2)
    assert load_checkpoint(tmp_path / "run")["step"] == steps + 2
    with open(tmp_path / "run" / "logs" / "scalars" / "train" / "loss.csv") as f:
        logged = [int(row[0]) for row in csv.reader(f)]
    assert logged == list(range(cfg["logger"]["log_every"], steps + 3, cfg["logger"]["log_every"]))
    # the checkpoint is a run like evf-rl train's
    run_script(["-m", "evf_rl.cli", "evaluate", "--data", "data", "--runs", "run", "--out", "eval", "--samples", "2",
                "--horizon", "3", "--clips-per-object", "1", "--support-size", "2", "--no-swap",
                "--bootstrap-resamples", "100", "--retrieval-sets", "2", "--no-progress"], cwd=tmp_path)
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert "EVF" in results["methods"]


def test_oracle_bound_example_runs(tmp_path):
    out = run_script([str(EXAMPLES / "oracle_bound.py"), "--steps", "2", "--pairs", "1", "--pushes", "4",
                      "--data", "data", "--out", "runs/ob"], cwd=tmp_path).stdout
    assert "SAVP: trained 2 steps" in out and "oracle: trained 2 steps" in out
    lines = out.strip().splitlines()
    assert lines[-2].startswith("oracle - SAVP: ") and lines[-1].startswith("oracle: own - twin's: ")
    assert "over 8 clips" in lines[-1]  # 2 unseen objects x 4 clips
    assert (tmp_path / "runs" / "ob").is_dir()


def test_visual_mpc_example_runs(tmp_path):
    out = run_script([str(EXAMPLES / "visual_mpc.py"), "--episodes", "2", "--candidates", "16", "--top-k", "4",
                      "--iterations", "1", "--pushes", "3", "--cost", "moments"], cwd=tmp_path).stdout
    lines = [ln for ln in out.strip().splitlines() if ln.startswith("episode ")]
    assert len(lines) == 2
    for line in lines:
        start, model, simulator = (float(x) for x in re.findall(r"([\d.]+) mm", line))
        assert start == 50.0 and model >= 0
        assert simulator < start  # the ceiling moves the object toward its goal (seeded)


def test_two_stage_evf_example_runs(tmp_path, tiny_dataset):
    """Stage 1: a tiny oracle; stage 2: the recipe; the result loads and imagines as an EVF run."""
    import torch

    from evf_rl.checkpoints import load_checkpoint, load_world_model
    from evf_rl.config import config_from_dict, preset
    from evf_rl.data import EpisodicDataset
    from evf_rl.training import train

    cfg = preset("debug", model="oracle")
    cfg.model.oracle_frame = "object"  # the synthetic dataset records one hidden property
    cfg.log.gif_every = 0
    train(cfg, data=tiny_dataset, out=tmp_path / "oracle", steps=2, progress=False)
    out = run_script([str(EXAMPLES / "two_stage_evf.py"), "--oracle-run", str(tmp_path / "oracle"),
                      "--data", str(tiny_dataset), "--out", str(tmp_path / "two-stage"), "--steps", "3"],
                     cwd=tmp_path).stdout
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
    assert "stage 3 (optional): evf-rl train" in out and "--context-dim 1 --context-mode mean" in out
    config = config_from_dict(load_checkpoint(tmp_path / "two-stage")["config"])
    assert train(config, data=tiny_dataset, out=tmp_path / "e2e", steps=1, init_from=tmp_path / "two-stage",
                 progress=False).steps == 1
