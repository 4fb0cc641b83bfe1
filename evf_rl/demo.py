"""``evf-rl demo`` / ``make demo``: the main job on a small default, end to end.

generate → (contact sheet) → train EVF and SAVP → evaluate (table, curves, GIFs, t-SNE) → plan one
re-positioning episode (GIF). Every stage writes into ``out/`` and is skipped when its result is
already there, so rerunning the demo after an interruption continues where it stopped.

The budgets are sized for 2 CPU cores (the whole demo in well under 15 minutes); they show that every
part works and what its outputs look like, not the paper's numbers — those need the ``cpu`` preset
(see the README's results section).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["DEMO_STEPS", "DemoSettings", "run_demo"]

log = logging.getLogger(__name__)

DEMO_STEPS = 150
"""Training steps per model in the demo (``cpu``-preset widths, short budget)."""


@dataclass(kw_only=True)
class DemoSettings:
    """What ``evf-rl demo`` takes: :func:`run_demo`'s arguments, with its defaults (the command's options
    are derived from these fields, :mod:`evf_rl.settings`)."""

    out: Path = Path("runs/demo")
    """Output directory (rerun to continue an interrupted demo)."""
    objects: int = 10
    """Objects in the demo dataset (30 % of them, at least one, from the unseen split)."""
    pushes_per_object: int = 20
    """Stitched pushes per object."""
    steps: int | None = None
    """Training steps per model (default: DEMO_STEPS = 150)."""
    seed: int = 0
    """Seeds the dataset, training and evaluation."""
    image_size: int = 64
    """Frame size of the demo dataset (the models work at the cpu preset's 32 px)."""


def _stage(name: str) -> float:
    log.info("demo: %s", name)
    return time.perf_counter()


def _contact_sheet(data: Path, path: Path, *, clips_per_object: int = 2, length: int = 12) -> Path:
    # lazy: the demo's stages load what they use when they run
    from evf_rl.data import EpisodicDataset
    from evf_rl.evaluation.plots import contact_sheet_png

    ds = EpisodicDataset(data, split="all", clip_length=length, support_size=0, support_length=length)
    rows = {}
    for oid in ds.object_ids:
        spec = ds.spec(oid)
        starts = ds.clips(oid, clip_length=length)[:clips_per_object]
        batch = ds.load([oid] * len(starts), starts, None, clip_length=length)
        for k, clip in enumerate(batch["query", "pixels"]):
            rows[f"{oid}: {spec.get('family', '?')} #{k}"] = clip
    return contact_sheet_png(rows, path)


def run_demo(
    *,
    out: str | Path = "runs/demo",
    objects: int = 10,
    pushes_per_object: int = 20,
    steps: int | None = None,
    seed: int = 0,
    image_size: int = 64,
) -> dict[str, Any]:
    """Run the demo pipeline; returns a summary dict (also written to ``out/summary.json``).

    Args:
        out: output directory.
        objects: objects in the demo dataset (30 % of them, at least one, from the unseen split).
        pushes_per_object: stitched pushes per object.
        steps: training steps per model (default :data:`DEMO_STEPS`).
        seed: seeds the dataset, training and evaluation.
        image_size: frame size.
    """
    # lazy: the demo's stages load what they use when they run
    from evf_rl.config import preset
    from evf_rl.data.generate import generate_dataset
    from evf_rl.envs.objects import catalogue
    from evf_rl.evaluation.plots import preview_gif
    from evf_rl.evaluation.prediction import evaluate_prediction
    from evf_rl.training import CHECKPOINT_NAME, load_checkpoint, train

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    steps = DEMO_STEPS if steps is None else steps
    summary: dict[str, Any] = {"out": str(out)}
    t_all = time.perf_counter()

    # 1. data: a mix of seen (training) and unseen (evaluation) objects
    t = _stage("generate")
    cat = catalogue("omnipush-sim")
    n_unseen = max(1, round(0.3 * objects))
    ids = cat.split("seen")[: objects - n_unseen] + cat.split("unseen")[:n_unseen]
    data = out / "data"
    manifest = generate_dataset(data, objects=ids, pushes_per_object=pushes_per_object, workers=2,
                                seed=seed, image_size=image_size)
    size = sum(e["bytes"] for e in manifest["shards"].values())
    summary["data"] = {"path": str(data), "objects": len(ids), "unseen": n_unseen,
                       "pushes_per_object": pushes_per_object, "megabytes": round(size / 1e6, 1),
                       "seconds": round(time.perf_counter() - t, 1)}
    summary["contact_sheet"] = str(_contact_sheet(data, out / "contact_sheet.png"))

    # 2. train EVF and SAVP with the cpu preset's widths on a short budget
    runs = {}
    for kind in ("evf", "savp"):
        t = _stage(f"train {kind}")
        run = out / f"train-{kind}"
        cfg = preset("cpu", model=kind)  # 32 px model on the 64 px data (downsampled at load)
        cfg.seed = seed
        cfg.log.gif_every = steps
        cfg.log.checkpoint_every = max(1, steps // 3)
        done = (run / CHECKPOINT_NAME).exists() and load_checkpoint(run)["step"] >= steps
        if not done:
            train(cfg, data=data, out=run, steps=steps, resume=(run / CHECKPOINT_NAME).exists(),
                  preview_writer=preview_gif)
        runs[kind] = run
        summary[f"train_{kind}"] = json.loads((run / "summary.json").read_text())
        summary[f"train_{kind}"]["seconds_this_call"] = round(time.perf_counter() - t, 1)

    # 3. evaluate on the unseen objects
    t = _stage("evaluate")
    results = evaluate_prediction(data=data, runs=[runs["evf"], runs["savp"]], out=out / "evaluation", split="unseen",
                                  samples=10, horizon=10, clips_per_object=2, finetune_steps=10,
                                  retrieval_sets=3, seed=seed)
    summary["evaluation"] = {
        "table": str(out / "evaluation" / "results.md"),
        "seconds": round(time.perf_counter() - t, 1),
        "methods": sorted(results.get("methods", {})),
    }

    # 4. one re-positioning episode with EVF
    t = _stage("plan")
    # lazy: the demo's stages load what they use when they run
    from evf_rl.evaluation.control import run_control

    control = run_control(runs=[runs["evf"]], task="reposition", split="unseen", seeds=1,
                          out=out / "control", methods=("EVF",), data=data, quick=True, seed=seed)
    summary["control"] = {"results": str(out / "control" / "results.md"),
                          "seconds": round(time.perf_counter() - t, 1),
                          "gifs": sorted(str(p) for p in (out / "control").glob("*.gif")),
                          "final_error_mm": control.get("summary", {})}
    summary["total_seconds"] = round(time.perf_counter() - t_all, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
