"""Reading ``evf-rl evaluate``'s output back (evf_rl.evaluation.results_file), and the run names it is filed under."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from evf_rl.evaluation.results_file import load_evaluation, single_psnr_per_clip
from evf_rl.run_dirs import run_name


def _results() -> dict:
    return {"clips": [{"object_id": 50, "start": 0}, {"object_id": 51, "start": 9}],
            "methods": {"SAVP": {"horizons": {"10": {"per_clip": {"psnr": {"single": [30.5, 31.0]}}}}}}}


def test_an_evaluation_is_read_from_its_directory_or_its_file(tmp_path):
    (tmp_path / "results.json").write_text(json.dumps(_results()))
    assert load_evaluation(tmp_path) == load_evaluation(tmp_path / "results.json") == _results()
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="empty/results.json: no results.json of evf-rl evaluate"):
        load_evaluation(tmp_path / "empty")


def test_a_rows_single_sample_psnr_per_clip_and_the_errors_that_name_what_is_missing():
    psnr = single_psnr_per_clip(_results(), "SAVP", "10")
    assert psnr.dtype == np.float64 and psnr.tolist() == [30.5, 31.0]
    with pytest.raises(KeyError, match=r"before: no single-sample PSNR of 'EVF' at horizon 10 \(its methods: \['SAVP'\]\)"):
        single_psnr_per_clip(_results(), "EVF", "10", source="before")
    with pytest.raises(KeyError, match="of 'SAVP' at horizon 20"):
        single_psnr_per_clip(_results(), "SAVP", "20")


def test_a_weight_averages_run_is_named_by_its_parent():
    assert run_name("runs/savp-a/ema") == "savp-a/ema" and run_name("runs/savp-a") == "savp-a"
    assert run_name("ema") == "ema"  # no parent to name it by


def test_reading_results_and_writing_the_report_start_without_torch():
    code = ("import sys, evf_rl.evaluation.results_file, evf_rl.evaluation.report, evf_rl.run_dirs; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_a_lead_is_pooled_clip_by_clip_over_the_trainings_and_other_clips_are_named():
    from evf_rl.evaluation.results_file import check_same_clips, pooled_lead

    def results(lead):  # SAVP 30.5 / 31.0 dB, the oracle `lead` dB above it on both clips
        r = _results()
        r["methods"]["oracle"] = {"horizons": {"10": {"per_clip": {"psnr": {"single": [30.5 + lead, 31.0 + lead]}}}}}
        return r

    lead = pooled_lead([(results(1.0), "oracle", "SAVP", "a"), (results(2.0), "oracle", "SAVP", "b")], "10")
    assert [e.mean for e in lead["each"]] == pytest.approx([1.0, 2.0])
    assert lead["pooled"].mean == pytest.approx(1.5) and lead["sd_between"] == pytest.approx(0.5 ** 0.5)
    assert lead["method"].shape == (2, 2)
    assert np.isnan(pooled_lead([(results(1.0), "oracle", "SAVP", "a")], "10")["sd_between"])
    check_same_clips([(results(1.0), "a"), (results(2.0), "b")])
    other = {**results(1.0), "clips": _results()["clips"][:1]}
    with pytest.raises(ValueError, match=r"c scores other clips than a \(at 4k\): evaluate both with the same --seed"):
        check_same_clips([(results(1.0), "a"), (other, "c")], note=" (at 4k)")


def test_the_first_clip_two_evaluations_differ_in_is_named():
    from evf_rl.evaluation.results_file import check_same_clips, clip_difference

    clips = _results()["clips"]
    assert clip_difference(clips, list(clips)) is None
    assert clip_difference(clips, clips[:1]) == "2 against 1 clips"
    assert clip_difference(clips, [clips[0], {"object_id": 51, "start": 0}]) == (
        "clip 1: {'object_id': 51, 'start': 9} against {'object_id': 51, 'start': 0}")
    with pytest.raises(ValueError, match=r"b scores other clips than a: .* \(first difference: 2 against 1 clips\)"):
        check_same_clips([({"clips": clips}, "a"), ({"clips": clips[:1]}, "b")])


def test_a_plan_table_is_read_by_task_and_split_from_a_directory_or_its_file(tmp_path):
    from evf_rl.evaluation.results_file import load_plan_table

    seen = {"task": "reposition", "split": "seen", "methods": {"SAVP": {"episodes": []}}}
    unseen = {**seen, "split": "unseen"}
    track = {**seen, "task": "track"}
    # a plan output: every table under results/<task>/<split>, the last call's at the top level
    (tmp_path / "results.json").write_text(json.dumps(
        {**unseen, "summary": {}, "results": {"reposition": {"seen": seen, "unseen": unseen}, "track": {"seen": track}}}))
    assert load_plan_table(tmp_path, task="reposition", split="seen") == seen
    assert load_plan_table(tmp_path / "results.json", task="track", split="seen") == track
    assert load_plan_table(tmp_path, task="reposition") == unseen  # the last call's split
    with pytest.raises(ValueError, match=r"results.json: no track/unseen table \(it holds reposition/unseen\)"):
        load_plan_table(tmp_path, task="track", split="unseen")
    (tmp_path / "one").mkdir()  # a single table at the top level (no "results")
    (tmp_path / "one" / "results.json").write_text(json.dumps(seen))
    assert load_plan_table(tmp_path / "one", task="reposition", split="seen") == seen
    with pytest.raises(FileNotFoundError, match="no results.json of evf-rl plan"):
        load_plan_table(tmp_path / "none", task="reposition", split="seen")
