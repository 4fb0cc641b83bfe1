"""The runs shipped under pretrained/: each loads as it is, and scores the clips of two unseen objects as the
committed evaluation recorded them (the data of those two objects regenerated here, byte for byte)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from evf_rl.checkpoints import load_world_model, run_steps
from evf_rl.evaluation.results_file import single_psnr_per_clip
from evf_rl.run_dirs import run_name

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p for p in (ROOT / "pretrained").glob("*") if (p / "checkpoint.pt").is_file())
OBJECTS = (50, 51)  # an unseen look-alike pair: the first 8 of the evaluations' 80 clips


def _recorded() -> dict[str, tuple[Path, str]]:
    """Each shipped run's first committed single-prediction record: run name -> (results.json, label)."""
    found = {}
    for path in sorted((ROOT / "results").glob("*/*/results.json")):
        results = json.loads(path.read_text())
        if results.get("protocol", {}).get("split") != "unseen":
            continue
        for label, row in results.get("methods", {}).items():
            if row.get("run") and not row.get("finetuned"):
                found.setdefault(run_name(row["run"]).removesuffix("/ema"), (path, label))
    return found


RECORDED = _recorded()


def _spec_steps() -> dict[str, int]:
    """The steps each spec's shipped runs train: run name -> steps."""
    from evf_rl.reproduce import load_spec

    steps = {}
    for path in (ROOT / "experiments").glob("*.yaml"):
        for t in load_spec(path).trainings.values():
            steps.update({f"{t.name}-s{seed}": t.steps for seed in t.pretrained})
    return steps


SPEC_STEPS = _spec_steps()


def test_pretrained_runs_ship_within_the_budget_and_each_has_its_config():
    assert SHIPPED, "pretrained/ holds no run"
    total = sum(f.stat().st_size for p in SHIPPED for f in p.iterdir())
    assert total <= 30 * 2**20, f"pretrained/ holds {total / 2**20:.1f} MB (at most 30)"
    for run in SHIPPED:
        assert sorted(f.name for f in run.iterdir()) == ["checkpoint.pt", "config.json"], run


@pytest.mark.parametrize("run", SHIPPED, ids=[p.name for p in SHIPPED])
def test_each_pretrained_run_loads_as_it_is(run):
    config = json.loads((run / "config.json").read_text())
    model = load_world_model(run)
    assert model.kind == config["model"]["kind"] and model.image_size == config["model"]["image_size"]
    assert run_steps(run) == SPEC_STEPS[run.name], "a shipped run holds the steps its spec trains"


def _rescore(run: Path, tmp_path: Path) -> None:
    from evf_rl.data import generate_dataset
    from evf_rl.evaluation import evaluate_prediction

    results_path, label = RECORDED[run.name]
    recorded = json.loads(results_path.read_text())
    protocol = recorded["protocol"]
    data = tmp_path / "data"
    generate_dataset(data, object_ids=list(OBJECTS), pushes_per_object=100, workers=1, progress=False)
    res = evaluate_prediction(
        data=data, runs=[run], out=tmp_path / "eval", methods=[recorded["methods"][label]["base"]],
        split="unseen", samples=1, horizon=list(protocol["horizons"]), clips_per_object=protocol["clips_per_object"],
        support_size=protocol["support_size"], support_length=protocol["support_length"], seed=protocol["seed"],
        swap=False, metrics=("psnr",), retrieval_sets=0, gif_clips=0, bootstrap_resamples=100, progress=False)
    n = len(res["clips"])
    assert res["clips"] == recorded["clips"][:n] and n == 4 * len(OBJECTS)
    (mine,) = res["methods"]
    h = str(protocol["horizons"][0])
    np.testing.assert_allclose(single_psnr_per_clip(res, mine, h), single_psnr_per_clip(recorded, label, h)[:n],
                               rtol=0, atol=1e-3)


def test_the_end_to_end_evf_rescores_its_recorded_clips(tmp_path):
    _rescore(ROOT / "pretrained" / "evf-warm-s0", tmp_path)


@pytest.mark.slow  # about 20 s a run
@pytest.mark.parametrize("run", [p for p in SHIPPED if p.name in RECORDED], ids=lambda p: p.name)
def test_every_pretrained_run_rescores_its_recorded_clips(run, tmp_path):
    _rescore(run, tmp_path)
