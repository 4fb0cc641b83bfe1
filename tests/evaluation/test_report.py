"""The results index: training table, sections included as written, missing files named."""

from __future__ import annotations

import json

import pytest

from evf_rl.cli import main as cli_main
from evf_rl.evaluation.report import training_table, write_report


def _run(path, kind, config=None, **model):
    path.mkdir(parents=True)
    (path / "summary.json").write_text(json.dumps({
        "steps": 40, "wall_time_s": 120.0, "sequences_per_s": 2.5, "parameters": 1234, "model": kind,
        "meta": "none", "final_metrics": {"kl_context_raw": 1.5}}))
    (path / "config.json").write_text(json.dumps({"model": {"kind": kind, **model}, **(config or {})}))
    return path


def test_training_table_lists_kind_options_and_speed(tmp_path):
    evf = _run(tmp_path / "evf", "evf", conditioning="film", context_query=True)
    oracle = _run(tmp_path / "oracle", "oracle", conditioning="concat", oracle_frame="object")
    table = training_table([evf, oracle])
    lines = table.splitlines()
    assert len(lines) == 4
    assert "| `evf` | evf | conditioning=film, context_query=True | 40 | 1,234 | 2.0 min | 2.50 | 1.50 |" == lines[2]
    assert "oracle_frame=object" in lines[3] and lines[3].endswith("| – |")  # no KL(c) for the oracle
    with pytest.raises(FileNotFoundError, match="summary.json"):
        training_table([tmp_path / "nope"])


def test_training_table_names_the_training_options_set_away_from_their_defaults(tmp_path):
    twin = _run(tmp_path / "twin", "oracle", conditioning="film", oracle_frame="image",
                config={"seed": 1, "data": {"pair_twins": True},
                        "loss": {"twin_weight": 10.0, "motion_weight": 0.0, "property_weight": 0.0}})
    plain = _run(tmp_path / "plain", "savp", conditioning="film", interaction_dim=0,
                 config={"seed": 0, "data": {"pair_twins": False}, "loss": {"twin_weight": 0.0}})
    lines = training_table([twin, plain]).splitlines()
    assert "| oracle | conditioning=film, oracle_frame=image, pair_twins, twin_weight=10, seed=1 |" in lines[2]
    control = _run(tmp_path / "control", "oracle", conditioning="film", oracle_frame="image", oracle_properties="constant")
    assert "| oracle | conditioning=film, oracle_frame=image, oracle_properties=constant | 40 |" in \
        training_table([control]).splitlines()[2]
    assert "| savp | conditioning=film | 40 |" in lines[3]
    mixed = _run(tmp_path / "mixed", "savp", conditioning="film", interaction_dim=32, config={"optim": {"lr": 1e-4}})
    assert "| savp | conditioning=film, interaction_dim=32, lr=0.0001 | 40 |" in training_table([mixed]).splitlines()[2]
    stepped = _run(tmp_path / "stepped", "savp", conditioning="film",
                   config={"optim": {"lr": 1e-3, "lr_milestones": [4000], "lr_decay": 0.1}})
    assert "| savp | conditioning=film, lr×0.1 from step 4000 | 40 |" in training_table([stepped]).splitlines()[2]
    averaged = _run(tmp_path / "averaged", "savp", conditioning="film", config={"optim": {"ema_decay": 0.999}})
    assert "| savp | conditioning=film, ema_decay=0.999 | 40 |" in training_table([averaged]).splitlines()[2]
    sized = _run(tmp_path / "sized", "savp", conditioning="film", image_size=64, ngf=16, config={"preset": "cpu"})
    assert "| savp | conditioning=film, image_size=64, ngf=16 | 40 |" in training_table([sized]).splitlines()[2]
    as_preset = _run(tmp_path / "as-preset", "savp", conditioning="film", image_size=32, ngf=8, config={"preset": "cpu"})
    assert "| savp | conditioning=film | 40 |" in training_table([as_preset]).splitlines()[2]
    trained_on = _run(tmp_path / "trained-on", "savp", conditioning="film")
    summary = json.loads((trained_on / "summary.json").read_text())
    (trained_on / "summary.json").write_text(json.dumps({**summary, "init_from": "runs/savp-cpu"}))
    assert "| savp | conditioning=film, from savp-cpu | 40 |" in training_table([trained_on]).splitlines()[2]
    (trained_on / "summary.json").write_text(json.dumps({**summary, "init_from": "runs/savp-cpu/ema"}))
    assert "| savp | conditioning=film, from savp-cpu/ema | 40 |" in training_table([trained_on]).splitlines()[2]


def test_report_includes_sections_verbatim_and_links_pictures(tmp_path):
    run = _run(tmp_path / "runs" / "savp", "savp")
    pred = tmp_path / "results" / "prediction"
    pred.mkdir(parents=True)
    (pred / "results.md").write_text("| method | PSNR |\n|---|---|\n| SAVP | 30.1 |\n")
    (pred / "curves.png").write_bytes(b"png")
    signal = tmp_path / "results" / "signal.txt"
    signal.write_text("twin_psnr32=29.01 frac_ge1px=0.907\n")
    (tmp_path / "results" / "signal.png").write_bytes(b"png")  # a text section's picture: beside it, its stem
    (tmp_path / "results" / "signal_other.png").write_bytes(b"png")  # another stem: not linked
    rc = cli_main(["report", "--out", str(tmp_path / "results"), "--runs", str(run),
                   "--section", "Signal", str(signal), "--section", "Prediction", str(pred),
                   "--command", "make results"])
    assert rc == 0
    text = (tmp_path / "results" / "README.md").read_text()
    assert "`make results`" in text and "| SAVP | 30.1 |" in text
    assert "```\ntwin_psnr32=29.01 frac_ge1px=0.907\n```" in text
    assert "[curves.png](prediction/curves.png)" in text
    assert "Pictures: [signal.png](signal.png)\n" in text and "signal_other" not in text
    assert text.index("## Signal") < text.index("## Prediction")
    with pytest.raises(FileNotFoundError, match="missing for section 'Gone'"):
        write_report(tmp_path / "results", sections=[("Gone", tmp_path / "none.md")])
