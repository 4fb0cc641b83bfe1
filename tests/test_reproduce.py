"""``evf-rl reproduce`` (evf_rl.reproduce): spec checks, the dry run of every shipped spec, skip / resume /
``--only`` / ``--ship`` with a fake step runner, the claims and the headline file, the results-file helpers
the claims read with, and (slow) a tiny spec run end to end through the real commands."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import torch
import yaml

from evf_rl.checkpoints import run_steps
from evf_rl.config import preset
from evf_rl.evaluation.results_file import method_label, swap_difference
from evf_rl.reproduce import (
    ClaimError,
    Layout,
    ReproduceSettings,
    SpecError,
    compute_claims,
    load_spec,
    main,
    plan_steps,
    run_streaming,
    ship,
    write_claims,
)
from evf_rl.reproduce.options import parse_command

REPO = Path(__file__).resolve().parents[1]
SPECS = sorted((REPO / "experiments").glob("*.yaml"))

BASE = {
    "name": "tiny", "question": "Does the oracle beat SAVP on four objects?", "budget": "seconds",
    "data": {"tiny": {"options": "--objects 4 --pushes-per-object 6 --workers 1 --image-size 32"}},
    "trainings": {
        "savp": {"data": "tiny", "options": "--model savp --preset debug --ema-decay 0.9 --threads 1",
                 "seeds": [0], "steps": 8, "pretrained": [0]},
        "oracle": {"data": "tiny", "options": "--model oracle --preset debug --ema-decay 0.9 --threads 1",
                   "seeds": [0], "steps": 8},
    },
    "evaluations": {"pred": {"data": "tiny", "runs": ["savp-s0/ema", "oracle-s0/ema"],
                             "options": "--methods SAVP oracle --split seen --samples 2 --horizon 3 "
                                        "--clips-per-object 1 --support-size 2 --bootstrap-resamples 100 "
                                        "--retrieval-sets 0 --gif-clips 0 --threads 1"}},
    "claims": {"oracle_lead": {"what": "oracle - SAVP, 2 + 3 frames",
                               "lead": {"evaluations": ["pred"], "method": "oracle", "reference": "SAVP",
                                        "horizon": 3}}},
}


def _spec(tmp_path: Path, raw: dict | str, name: str = "tiny") -> Path:
    path = tmp_path / "experiments" / f"{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(raw if isinstance(raw, str) else yaml.safe_dump(raw, sort_keys=False))
    return path


def _with(change) -> dict:
    raw = copy.deepcopy(BASE)
    change(raw)
    return raw


# ------------------------------------------------------------------------------------------- spec checks

BAD = [
    (lambda r: r.update(colour="red"), r"tiny.yaml: unknown key 'colour'"),
    (lambda r: r.update(name="other"), r"name 'other' differs from the file's name 'tiny'"),
    (lambda r: r.pop("budget"), r"missing key 'budget'"),
    (lambda r: r["trainings"]["savp"].update(data="nowhere"), r"trainings.savp.data: no data 'nowhere'"),
    (lambda r: r["trainings"]["savp"].update(steps="many"), r"trainings.savp.steps: expected int, got str"),
    (lambda r: r["trainings"]["savp"].update(colour=1), r"trainings.savp: unknown key 'colour'"),
    (lambda r: r["trainings"]["savp"].update(pretrained=[3]), r"pretrained: seed 3 is not in seeds \[0\]"),
    (lambda r: r["evaluations"]["pred"].update(runs=["savp-s1/ema"]), r"run savp-s1/ema: seed 1 is not in savp's"),
    (lambda r: r["evaluations"]["pred"].update(runs=["evf-s0"]), r"run evf-s0: no training 'evf'"),
    (lambda r: r["evaluations"]["pred"].update(runs=["savp"]), r"expected a run TRAINING-sSEED"),
    (lambda r: r["trainings"]["oracle"].update(options="--model oracle --preset debug"),
     r"run oracle-s0/ema: training oracle keeps no weight average"),
    (lambda r: r["trainings"]["oracle"].update(options="--modle oracle"), r"unrecognized arguments: --modle"),
    (lambda r: r["trainings"]["oracle"].update(options="--model oracle --steps 5"), r"must not set --steps"),
    (lambda r: r["data"]["tiny"].update(options="--objects four"), r"data.tiny: evf-rl generate .*invalid int"),
    (lambda r: r["evaluations"]["pred"].update(options="--sample 2"), r"evaluations.pred: .*unrecognized"),
    (lambda r: r["claims"]["oracle_lead"]["lead"].update(evaluations=["pred", "gone"]),
     r"claims.oracle_lead: no evaluation 'gone'"),
    (lambda r: r["claims"]["oracle_lead"].update(swap={}), r"expected one kind among .*\['lead', 'swap'\]"),
    (lambda r: r["claims"]["oracle_lead"]["lead"].pop("horizon"), r"lead: missing key 'horizon'"),
    (lambda r: r["trainings"].update(a={"data": "tiny", "seeds": [0], "steps": 1, "init_from": "b-s0"},
                                     b={"data": "tiny", "seeds": [0], "steps": 1, "init_from": "a-s0"}),
     r"trainings in a cycle: a -> b -> a"),
    (lambda r: r.update(imports=["absent"]), r"absent.yaml: no such spec"),
]


@pytest.mark.parametrize("change, message", BAD)
def test_a_bad_spec_fails_to_load_naming_what_is_wrong(tmp_path, change, message):
    with pytest.raises(SpecError, match=message):
        load_spec(_spec(tmp_path, _with(change)))


def test_bad_yaml_and_a_key_written_twice_are_refused(tmp_path):
    with pytest.raises(SpecError, match="tiny.yaml: bad YAML"):
        load_spec(_spec(tmp_path, "name: [tiny\n"))
    with pytest.raises(SpecError, match="key 'name' written twice"):
        load_spec(_spec(tmp_path, "name: tiny\nname: tiny\nquestion: q\nbudget: b\n"))


def test_imports_lend_their_data_and_trainings_and_only_the_runs_used_are_planned(tmp_path):
    _spec(tmp_path, BASE)
    other = {"name": "more", "question": "q", "budget": "b", "imports": ["tiny"],
             "data": {"tiny": BASE["data"]["tiny"]},  # the same definition again: allowed
             "evaluations": {"again": {"data": "tiny", "runs": ["oracle-s0/ema"], "options": "--samples 1"}}}
    spec = load_spec(_spec(tmp_path, other, "more"))
    assert spec.own_trainings == () and set(spec.trainings) == {"savp", "oracle"}
    names = [s.name for s in plan_steps(spec, Layout(tmp_path))]
    assert names == ["data:tiny", "train:oracle-s0", "eval:again"]  # savp-s0 is the imported spec's business
    other["data"]["tiny"] = {"options": "--objects 5"}
    with pytest.raises(SpecError, match="more.yaml: data 'tiny' differs from its definition in .*tiny.yaml"):
        load_spec(_spec(tmp_path, other, "more"))



def test_an_importing_spec_may_add_seeds_to_a_training_but_not_change_it(tmp_path):
    _spec(tmp_path, BASE)
    savp = dict(BASE["trainings"]["savp"], seeds=[1])
    savp.pop("pretrained")
    replica = {"name": "replica", "question": "q", "budget": "b", "imports": ["tiny"], "trainings": {"savp": savp},
               "evaluations": {"s1": {"data": "tiny", "runs": ["savp-s1/ema"], "options": "--samples 1"}}}
    spec = load_spec(_spec(tmp_path, replica, "replica"))
    assert spec.trainings["savp"].seeds == (0, 1) and spec.trainings["savp"].pretrained == (0,)
    assert "train:savp-s1" in [s.name for s in plan_steps(spec, Layout(tmp_path))]
    replica["trainings"]["savp"] = dict(savp, steps=9)
    with pytest.raises(SpecError, match="replica.yaml: training 'savp' differs from its definition"):
        load_spec(_spec(tmp_path, replica, "replica"))


# ------------------------------------------------------------------------------------------- dry runs

@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_the_dry_run_of_every_spec_lists_its_steps_and_runs_nothing(tmp_path, capsys, path):
    calls = []
    code = main(ReproduceSettings(spec=path, dry_run=True, root=tmp_path, runner=calls.append))
    out, err = capsys.readouterr()
    assert code == 0, err
    steps = plan_steps(load_spec(path), Layout(tmp_path))
    assert calls == [] and not any(tmp_path.iterdir())
    for step in steps:  # an empty root: everything is missing, with its command
        assert f"  {step.name} " in out and step.status.state == "missing"
    if any(step.kind == "train" for step in steps):
        assert f"evf-rl train --data {tmp_path}/data/" in out


def test_the_dry_run_shows_a_two_stage_training_and_its_resolved_start(tmp_path, capsys):
    raw = _with(lambda r: r["trainings"].update(
        two={"data": "tiny", "seeds": [0], "steps": 5, "two_stage": {"oracle": "oracle-s0", "options": "--lr 1e-3"}},
        warm={"data": "tiny", "seeds": [0], "steps": 5, "init_from": "two-s0",
              "options": "--model evf --preset debug --context-dim 4 --context-mode mean"}))
    assert main(ReproduceSettings(spec=_spec(tmp_path, raw), dry_run=True, root=tmp_path)) == 0
    out = capsys.readouterr().out
    order = [line.split()[0] for line in out.splitlines()[1:]]
    assert order.index("train:oracle-s0") < order.index("train:two-s0") < order.index("train:warm-s0")
    assert (f"python examples/two_stage_evf.py --oracle-run {tmp_path}/runs/oracle-s0 --data {tmp_path}/data/tiny "
            f"--out {tmp_path}/runs/two-s0 --seed 0 --steps 5 --lr 1e-3") in out
    assert f"--init-from {tmp_path}/runs/two-s0" in out


# ----------------------------------------------------------------------------- a fake runner of the steps

def _fake_checkpoint(path: Path, step: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": "evf-rl-checkpoint", "version": 1, "step": step}, path)


PSNR = {"SAVP": [10.0, 11.0, 12.0, 13.0], "oracle": [11.0, 11.0, 13.0, 15.0]}  # oracle - SAVP: 1, 0, 1, 2


class FakeRunner:
    """Does what each command would leave on disk, without simulating or training; ``cap`` cuts a run off."""

    def __init__(self) -> None:
        self.calls: list[list[str]] = []
        self.cap: dict[str, int] = {}

    def __call__(self, argv: list[str]) -> int:
        self.calls.append(argv)
        command, args = argv[3], argv[4:]
        s = parse_command(command, args, where="fake")
        if command == "generate":
            ids = list(range(s.objects))
            manifest = {"catalogue": s.catalogue, "split": s.split, "seed": s.seed, "image_size": s.image_size,
                        "pushes_per_object": s.pushes_per_object, "object_ids": ids,
                        "shards": {f"{i:04d}": {} for i in ids}}
            s.out.mkdir(parents=True, exist_ok=True)
            (s.out / "manifest.json").write_text(json.dumps(manifest))
        elif command == "train":
            (s.out / "config.json").parent.mkdir(parents=True, exist_ok=True)
            (s.out / "config.json").write_text(json.dumps(s.to_config().to_dict()))
            steps = min(s.steps, self.cap.get(s.out.name, s.steps))
            _fake_checkpoint(s.out / "checkpoint.pt", steps)
            _fake_checkpoint(s.out / "ema" / "checkpoint.pt", steps)
        elif command == "evaluate":
            methods = {}
            for run in s.runs:
                config = json.loads(((run.parent if run.name == "ema" else run) / "config.json").read_text())
                base = {"savp": "SAVP", "oracle": "oracle"}[config["model"]["kind"]]
                methods[base] = {"base": base, "run": str(run), "horizons": {
                    "3": {"per_clip": {"psnr": {"single": PSNR[base]}}}}}
            s.out.mkdir(parents=True, exist_ok=True)
            (s.out / "results.json").write_text(json.dumps({"clips": [0, 1, 2, 3], "methods": methods}))
        return 0


def test_steps_run_once_cut_off_trainings_resume_and_only_runs_one_step(tmp_path, capsys):
    spec = _spec(tmp_path, BASE)
    fake = FakeRunner()
    settings = ReproduceSettings(spec=spec, root=tmp_path, runner=fake, progress=False)
    fake.cap["savp-s0"] = 4  # the training stops early: the run ends there
    assert main(settings) == 1
    assert "step train:savp-s0 ended but" in capsys.readouterr().err and len(fake.calls) == 2

    del fake.cap["savp-s0"]
    fake.calls.clear()
    assert main(settings) == 0
    assert [c[3] for c in fake.calls] == ["train", "train", "evaluate"]  # the dataset is done; savp resumes
    assert fake.calls[0][fake.calls[0].index("--out") + 1] == str(tmp_path / "runs" / "savp-s0")
    assert "--resume" in fake.calls[0] and "train:savp-s0: partial (4 of 8 steps)" in capsys.readouterr().out
    claims = json.loads((tmp_path / "results" / "tiny" / "claims.json").read_text())
    assert claims["oracle_lead"]["value"] == pytest.approx(1.0) and claims["oracle_lead"]["n"] == 4
    assert claims["oracle_lead"]["spec"] == "experiments/tiny.yaml" and claims["oracle_lead"]["unit"] == "dB"
    assert json.loads((tmp_path / "results" / "headline.json").read_text()) == claims

    fake.calls.clear()
    assert main(settings) == 0 and fake.calls == []  # a second call skips every step

    for ckpt in ("checkpoint.pt", "ema/checkpoint.pt"):  # a training cut off at step 6
        _fake_checkpoint(tmp_path / "runs" / "savp-s0" / ckpt, 6)
    only = ReproduceSettings(spec=spec, root=tmp_path, runner=fake, only="eval:pred")
    assert main(only) == 2 and fake.calls == []
    waiting = "--only eval:pred: its inputs are not done: train:savp-s0 (partial (6 of 8 steps))"
    assert waiting in capsys.readouterr().err
    assert main(ReproduceSettings(spec=spec, root=tmp_path, runner=fake, only="train:savp-s0")) == 0
    assert [c[3] for c in fake.calls] == ["train"]  # that step alone
    fake.calls.clear()
    assert main(settings) == 0 and fake.calls == []  # resumed exactly to the steps it was evaluated at

    raw = _with(lambda r: r["evaluations"]["pred"].update(options=r["evaluations"]["pred"]["options"] + " --seed 1"))
    _spec(tmp_path, raw)
    assert main(settings) == 0 and [c[3] for c in fake.calls] == ["evaluate"]  # its command changed

    config = tmp_path / "runs" / "oracle-s0" / "config.json"
    config.write_text(config.read_text().replace('"lr": 0.001', '"lr": 0.01'))
    fake.calls.clear()
    assert main(settings) == 2 and fake.calls == []  # never overwrites a run made with another config
    assert "optim.lr (the run's 0.01, the spec's 0.001)" in capsys.readouterr().err


def test_a_failing_step_stops_the_run_with_its_exit_code_and_names_it(tmp_path, capsys):
    calls = []

    def failing(argv: list[str]) -> int:
        calls.append(argv)
        return 3

    assert main(ReproduceSettings(spec=_spec(tmp_path, BASE), root=tmp_path, runner=failing)) == 3
    assert len(calls) == 1
    assert "step data:tiny failed with exit code 3: evf-rl generate --out" in capsys.readouterr().err
    assert not (tmp_path / "data" / "tiny" / "reproduce.json").exists()  # no record of a step that failed


def test_ship_copies_the_averaged_weights_and_later_calls_resolve_to_them(tmp_path, capsys):
    spec = _spec(tmp_path, BASE)
    fake = FakeRunner()
    with pytest.raises(SpecError, match=r"runs not finished, nothing shipped: savp-s0 \(missing\)"):
        ship(load_spec(spec), Layout(tmp_path))
    assert main(ReproduceSettings(spec=spec, root=tmp_path, runner=fake, progress=False)) == 0
    assert main(ReproduceSettings(spec=spec, root=tmp_path, ship=True)) == 0
    shipped = tmp_path / "pretrained" / "savp-s0"
    assert sorted(p.name for p in shipped.iterdir()) == ["checkpoint.pt", "config.json"]
    assert (shipped / "checkpoint.pt").read_bytes() == (tmp_path / "runs/savp-s0/ema/checkpoint.pt").read_bytes()
    assert "shipped savp-s0" in capsys.readouterr().out and not (tmp_path / "pretrained" / "oracle-s0").exists()

    steps = {s.name: s for s in plan_steps(load_spec(spec), Layout(tmp_path))}
    assert str(steps["train:savp-s0"].status) == f"pretrained ({shipped})"
    # the evaluation now reads the shipped copy, the same weights: it is not made again
    assert str(shipped) in steps["eval:pred"].command and steps["eval:pred"].status.state == "done"
    stamp = json.loads((tmp_path / "results/tiny/pred/reproduce.json").read_text())
    assert "savp-s0/ema" in stamp["command"] and set(stamp["runs"]) == {"savp-s0/ema", "oracle-s0/ema"}
    retrain = {s.name: s for s in plan_steps(load_spec(spec), Layout(tmp_path, retrain=True))}
    assert retrain["train:savp-s0"].status.state == "done" and retrain["eval:pred"].status.state == "done"
    assert main(ReproduceSettings(spec=spec, root=tmp_path, runner=fake, only="train:savp-s0")) == 2
    assert f"--only train:savp-s0: the run resolves to {shipped}; pass --retrain" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ claims

def _results(tmp_path: Path, name: str, results: dict) -> None:
    out = tmp_path / "results" / "kinds" / name
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results))


def _rows(**psnr) -> dict:
    return {label: {"base": label.split(" ")[0], "run": f"runs/{label.split('(')[-1].rstrip(')')}/ema",
                    "horizons": {"3": {"per_clip": {"psnr": {"single": v}}}}} for label, v in psnr.items()}


def test_each_claim_kind_is_computed_from_its_results(tmp_path):
    drop = {"mean": 0.5, "ci_low": 0.1, "ci_high": 0.9, "n": 2, "se": 0.2, "confidence": 0.95, "num_resamples": 10}
    _results(tmp_path, "a", {"clips": [1, 2], "methods": _rows(SAVP=[1.0, 1.0], EVF=[2.0, 2.0], oracle=[3.0, 3.0]),
                             "swap": {"methods": {"EVF": {"horizons": {"3": {"differences": {
                                 "own - twin": {"psnr": drop}}}}}}}, "bench": {"speed": [0.5, 2.5]}})
    episodes = lambda errs: [{"final_mm": e} for e in errs]  # noqa: E731
    _results(tmp_path, "plan", {"results": {"reposition": {"unseen": {"methods": {
        "EVF": {"base": "EVF", "run": "runs/e", "episodes": episodes([1.0, 2.0, 3.0])},
        "SAVP": {"base": "SAVP", "run": "runs/s", "episodes": episodes([2.0, 4.0, 6.0])}}}}}})
    raw = {"name": "kinds", "question": "q", "budget": "b",
           "evaluations": {n: {"command": "script", "script": "x.py"} for n in ("a", "plan")},
           "claims": {"share": {"what": "w", "share": {"evaluations": ["a"], "method": "EVF", "oracle": "oracle",
                                                       "reference": "SAVP", "horizon": 3}},
                      "swap": {"what": "w", "swap": {"evaluations": ["a"], "method": "EVF", "against": "twin",
                                                     "horizon": 3}},
                      "ratio": {"what": "w", "ratio": {"evaluation": "plan", "method": "EVF", "reference": "SAVP",
                                                       "metric": "final_error_mm"}},
                      "value": {"what": "w", "value": {"evaluation": "a", "key": "bench.speed.1", "unit": "x"}}}}
    spec = load_spec(_spec(tmp_path, raw, "kinds"))
    claims = compute_claims(spec, Layout(tmp_path))
    assert claims["share"]["value"] == pytest.approx(0.5) and claims["share"]["n"] == 2
    assert (claims["swap"]["value"], claims["swap"]["ci"], claims["swap"]["n"]) == (0.5, [0.1, 0.9], 2)
    assert claims["ratio"]["value"] == pytest.approx(0.5) and claims["ratio"]["ci"] == pytest.approx([0.5, 0.5])
    assert (claims["value"]["value"], claims["value"]["ci"], claims["value"]["unit"]) == (2.5, [None, None], "x")

    raw["claims"] = {"gone": {"what": "w", "lead": {"evaluations": ["a", "plan"], "method": "EVF",
                                                    "reference": "SAVP", "horizon": 3}}}
    (tmp_path / "results" / "kinds" / "plan" / "results.json").unlink()
    with pytest.raises(ClaimError, match=r"claim gone: evaluation plan has no results .*: run step eval:plan"):
        compute_claims(load_spec(_spec(tmp_path, raw, "kinds")), Layout(tmp_path))
    raw["claims"]["gone"]["lead"].update(evaluations=["a"], method="SAVP-F")
    no_row = r"claim gone: .*no method 'SAVP-F' \(its methods: \['EVF', 'SAVP', 'oracle'\]"
    with pytest.raises(ClaimError, match=no_row):
        compute_claims(load_spec(_spec(tmp_path, raw, "kinds")), Layout(tmp_path))


def test_the_headline_file_keeps_other_specs_claims_and_replaces_this_ones(tmp_path):
    spec = load_spec(_spec(tmp_path, BASE))
    headline = tmp_path / "results" / "headline.json"
    headline.parent.mkdir(parents=True)
    headline.write_text(json.dumps({"zeta": {"value": 1.0, "spec": "experiments/other.yaml"},
                                    "stale": {"value": 2.0, "spec": "experiments/tiny.yaml"}}))
    new = {"alpha": {"value": 3.0, "spec": "experiments/tiny.yaml"}}
    claims_path, _ = write_claims(spec, Layout(tmp_path), new)
    assert json.loads(claims_path.read_text()) == new
    text = headline.read_text()
    assert list(json.loads(text)) == ["alpha", "zeta"] and text.index('"alpha"') < text.index('"zeta"')
    with pytest.raises(ClaimError, match="claim zeta of experiments/tiny.yaml is already in .* from experiments/other"):
        write_claims(spec, Layout(tmp_path), {"zeta": {"value": 0.0}})


def test_a_label_names_a_row_by_method_and_run_or_training():
    rows = {"SAVP": {"base": "SAVP", "run": "runs/savp-s0/ema"},
            "oracle (oracle-s0/ema)": {"base": "oracle", "run": "runs/oracle-s0/ema"},
            "oracle (oracle-constant-s0)": {"base": "oracle", "run": "pretrained/oracle-constant-s0"}}
    assert method_label(rows, "SAVP") == "SAVP"
    assert method_label(rows, "SAVP (savp-s0)") == "SAVP"  # evaluate appended no name: the kind did not repeat
    assert method_label(rows, "oracle (oracle-s0)") == "oracle (oracle-s0/ema)"
    assert method_label(rows, "oracle (oracle-constant-s0/ema)") == "oracle (oracle-constant-s0)"  # shipped copy
    assert method_label(rows, "oracle (oracle)") == "oracle (oracle-s0/ema)"  # a training, any seed
    with pytest.raises(KeyError, match=r"'oracle' names 2 rows"):
        method_label(rows, "oracle", source="here")
    with pytest.raises(KeyError, match=r"here: no method 'EVF'"):
        method_label(rows, "EVF", source="here")


def test_the_swap_drop_is_read_as_evaluate_wrote_it_or_fails_naming_it():
    drop = {"mean": 0.7, "ci_low": 0.4, "ci_high": 1.0, "n": 80}
    results = {"swap": {"methods": {"oracle": {"horizons": {"10": {"differences": {
        "own - twin": {"psnr": drop}, "own - random": {"psnr": {"note": "fewer than 2 clips"}}}}}}}}}
    assert swap_difference(results, "oracle", "twin", "10") == drop
    with pytest.raises(KeyError, match="own - random of 'oracle': fewer than 2 clips"):
        swap_difference(results, "oracle", "random", "10")
    with pytest.raises(KeyError, match=r"r.json: no support-swap psnr drop own - twin of 'EVF' at horizon 10 "
                                       r"\(its swapped methods: \['oracle'\]\)"):
        swap_difference(results, "EVF", "twin", "10", source="r.json")


def test_run_steps_reads_the_step_a_checkpoint_was_saved_at(tmp_path):
    from evf_rl.checkpoints import save_checkpoint

    model = torch.nn.Linear(2, 2)
    model.hparams = {"kind": "savp"}
    save_checkpoint(tmp_path / "checkpoint.pt", model=model, optimizer=None, step=7, config=preset("debug"))
    assert run_steps(tmp_path) == 7 == run_steps(tmp_path / "checkpoint.pt")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        run_steps(tmp_path / "absent")


# ------------------------------------------------------------------------------------------- end to end

@pytest.mark.slow
def test_a_tiny_spec_runs_end_to_end_skips_resumes_and_ships(tmp_path, capsys):
    raw = _with(lambda r: [r["trainings"][t].update(steps=3) for t in ("savp", "oracle")])
    raw["claims"]["oracle_swap"] = {"what": "own - twin", "swap": {"evaluations": ["pred"], "method": "oracle (oracle-s0)",
                                                                   "against": "twin", "horizon": 3}}
    spec = _spec(tmp_path, raw)
    calls: list[list[str]] = []

    def runner(argv: list[str]) -> int:
        calls.append(argv)
        return run_streaming(argv)

    settings = ReproduceSettings(spec=spec, root=tmp_path, runner=runner, progress=False)
    assert main(settings) == 0, capsys.readouterr().err
    assert [c[3] for c in calls] == ["generate", "train", "train", "evaluate"]
    claims = json.loads((tmp_path / "results" / "tiny" / "claims.json").read_text())
    assert set(claims) == {"oracle_lead", "oracle_swap"} and claims["oracle_lead"]["n"] == 4
    calls.clear()
    assert main(settings) == 0 and calls == []  # every step is done

    raw["trainings"]["savp"]["steps"] = 6  # the same training asked for longer: it resumes at step 3
    _spec(tmp_path, raw)
    capsys.readouterr()
    assert main(ReproduceSettings(spec=spec, root=tmp_path, dry_run=True)) == 0
    out = capsys.readouterr().out
    assert "partial (3 of 6 steps)" in out and "its runs train on: train:savp-s0" in out
    assert main(ReproduceSettings(spec=spec, root=tmp_path, runner=runner, only="train:savp-s0")) == 0
    assert [c[3] for c in calls] == ["train"] and run_steps(tmp_path / "runs" / "savp-s0") == 6
    assert "resumed" in capsys.readouterr().out
    assert main(settings) == 0 and [c[3] for c in calls] == ["train", "evaluate"]

    assert main(ReproduceSettings(spec=spec, root=tmp_path, ship=True)) == 0
    assert run_steps(tmp_path / "pretrained" / "savp-s0") == 6
    calls.clear()
    assert main(settings) == 0 and [c[3] for c in calls] == ["evaluate"]  # now on the shipped weights
    results = json.loads((tmp_path / "results" / "tiny" / "pred" / "results.json").read_text())
    assert results["methods"]["SAVP"]["run"] == str(tmp_path / "pretrained" / "savp-s0")


def test_the_readme_headline_block_is_rewritten_from_the_headline_file():
    from evf_rl.reproduce.claims import format_claim
    from evf_rl.reproduce.headline import readme_table_is_current, render_readme

    headline = {"a": {"value": 0.5, "ci": [0.1, 0.9], "n": 80, "unit": "dB", "what": "A lead", "spec": "s"},
                "b": {"value": 0.5, "ci": [0.2, 0.8], "n": 20, "unit": "ratio", "what": "a ratio", "spec": "s"}}
    readme = "# x\n<!-- headline: b a -->\nstale\n<!-- /headline -->\ntail\n"
    fresh = render_readme(readme, headline)
    assert fresh.splitlines()[4:6] == ["| `b` | a ratio | 0.50x [0.20, 0.80] | 20 |",
                                       "| `a` | A lead | +0.50 [+0.10, +0.90] dB | 80 |"]
    assert fresh.endswith("<!-- /headline -->\ntail\n") and readme_table_is_current(fresh, headline)
    assert not readme_table_is_current(readme, headline)
    assert format_claim({"value": 28.0, "ci": [None, None], "unit": ""}) == "28.00"
    with pytest.raises(ValueError, match=r"lacks: \['c'\]"):
        render_readme(readme.replace("b a", "c"), headline)
    with pytest.raises(ValueError, match="no '<!-- headline"):
        render_readme("# x\n", headline)


def test_the_readme_carries_the_committed_headline_numbers():
    from evf_rl.reproduce.headline import readme_table_is_current

    headline = json.loads((REPO / "results" / "headline.json").read_text())
    for name, claim in headline.items():  # well-formed: each claim with its value, interval, n and spec
        assert {"value", "ci", "n", "unit", "what", "spec"} <= set(claim) and len(claim["ci"]) == 2, name
        assert (REPO / claim["spec"]).is_file(), f"{name}: its spec {claim['spec']} is missing"
    assert readme_table_is_current((REPO / "README.md").read_text(), headline), (
        "README.md's headline table differs from results/headline.json: run `python -m evf_rl.reproduce.headline "
        "README.md`")
