"""A spec expanded into steps (data, trainings in dependency order, evaluations, claims), each with its
command, its inputs and its status on disk, and how a run named in a spec resolves to a directory.

Statuses: ``done``; ``pretrained`` (the run resolves to its shipped weights, nothing to train);
``partial`` (a cut-off generation or training, which its command resumes); ``missing``; ``changed`` (an
evaluation whose command or runs differ from those it was made with: it runs again); ``conflict`` (a
dataset or run made with other settings than the spec asks, which the runner never overwrites).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from evf_rl.reproduce.options import parse_command
from evf_rl.reproduce.spec import EvaluationSpec, RunRef, Spec, TrainingSpec
from evf_rl.run_dirs import CHECKPOINT_NAME, EMA_RUN

__all__ = ["STAMP_NAME", "Layout", "Status", "Step", "expected_object_ids", "plan_steps", "read_stamp", "run_steps"]

STAMP_NAME = "reproduce.json"
"""The record a finished data or evaluation step leaves in its directory: the command it ran (and, for an
evaluation, the steps its runs held)."""
TWO_STAGE_SCRIPT = "examples/two_stage_evf.py"


@dataclass(frozen=True)
class Status:
    """A step's state on disk and a detail (``partial (750 of 4000 steps)``)."""

    state: Literal["done", "pretrained", "partial", "missing", "changed", "conflict"]
    detail: str = ""

    @property
    def satisfied(self) -> bool:
        """Whether the step has nothing left to do (done, or resolved to pretrained weights)."""
        return self.state in ("done", "pretrained")

    def __str__(self) -> str:
        return f"{self.state} ({self.detail})" if self.detail else self.state


@dataclass(frozen=True)
class Step:
    """One step: ``data:NAME``, ``train:NAME-sSEED``, ``eval:NAME`` or ``claims``."""

    name: str
    kind: Literal["data", "train", "eval", "claims"]
    command: tuple[str, ...]
    """As a user would type it (``evf-rl train ...``, ``python SCRIPT ...``); empty for claims."""
    inputs: tuple[str, ...]
    """The steps that must be satisfied before this one runs."""
    status: Status
    output: Path
    """The dataset, run or results directory (claims: ``claims.json``)."""
    steps: int | None = None
    """Trainings: the steps the run must hold when done."""
    record: dict[str, Any] | None = None
    """Data and evaluations: what :data:`STAMP_NAME` records once the step succeeded (an evaluation's runs
    by their spec names, ``savp-s0/ema``, whether they resolve to ``runs/`` or to ``pretrained/``)."""
    run_paths: dict[str, Path] | None = None
    """Evaluations: each run's spec name and the directory it resolves to."""

    def argv(self) -> list[str]:
        """The process to start: ``evf-rl X`` as ``python -m evf_rl X``, scripts with this interpreter."""
        head, *rest = self.command
        return [sys.executable, "-m", "evf_rl", *rest] if head == "evf-rl" else [sys.executable, *rest]


@dataclass(frozen=True)
class Layout:
    """Where a spec's files live (``data/``, ``runs/``, ``pretrained/``, ``results/`` under ``root``), and
    whether shipped weights stand in for trainings (not with ``retrain``)."""

    root: Path = Path(".")
    retrain: bool = False

    def data(self, name: str) -> Path:
        """``data/NAME``."""
        return self.root / "data" / name

    def run(self, name: str) -> Path:
        """``runs/NAME`` (``NAME``: ``TRAINING-sSEED``)."""
        return self.root / "runs" / name

    def pretrained(self, name: str) -> Path:
        """``pretrained/NAME``: a run's shipped averaged weights and config."""
        return self.root / "pretrained" / name

    def results(self, spec: str) -> Path:
        """``results/SPEC``: the spec's evaluations (one directory each) and ``claims.json``."""
        return self.root / "results" / spec

    def uses_pretrained(self, training: TrainingSpec, seed: int) -> bool:
        """Whether ``training``'s run of ``seed`` resolves to ``pretrained/`` (listed, shipped, no retrain)."""
        name = f"{training.name}-s{seed}"
        return (not self.retrain and seed in training.pretrained
                and (self.pretrained(name) / CHECKPOINT_NAME).is_file())

    def resolve(self, spec: Spec, ref: RunRef) -> Path:
        """The directory a run named in ``spec`` stands for: ``pretrained/NAME`` (both forms) when shipped,
        else ``runs/NAME`` or ``runs/NAME/ema``."""
        if self.uses_pretrained(spec.trainings[ref.training], ref.seed):
            return self.pretrained(ref.name)
        run = self.run(ref.name)
        return run / EMA_RUN if ref.ema else run


def run_steps(run: Path) -> int | None:
    """The completed steps a run directory's checkpoint holds; ``None`` without a checkpoint."""
    if not (run / CHECKPOINT_NAME).is_file():
        return None
    # lazy: torch loads only when a run exists to read
    from evf_rl.checkpoints import run_steps as checkpoint_steps

    return checkpoint_steps(run)


def read_stamp(path: Path) -> dict[str, Any] | None:
    """A step's :data:`STAMP_NAME` record in directory ``path``, or ``None`` (absent or unreadable)."""
    try:
        return json.loads((path / STAMP_NAME).read_text())
    except (OSError, ValueError):
        return None


def expected_object_ids(settings: Any) -> list[int]:
    """The object ids whose shards ``evf-rl generate`` writes for ``settings`` (a ``GenerateSettings``)."""
    if settings.catalogue == "walkers":
        # lazy: the walkers' sizes only for a walkers dataset
        from evf_rl.data.walkers import NUM_PERSONS, WALKER_MOTIONS

        return list(range((settings.objects or NUM_PERSONS) * len(WALKER_MOTIONS)))
    # lazy: building a catalogue takes seconds (a minute for omnipush-sim:1260); only without a stamp
    from evf_rl.envs.objects import catalogue

    ids = catalogue(settings.catalogue).split(settings.split)
    if settings.object_ids is not None:
        ids = sorted(set(settings.object_ids))
    elif isinstance(settings.objects, int):
        ids = ids[:settings.objects]
    return list(ids)[settings.shard_index::settings.num_shards]


def _manifest_clash(manifest: dict[str, Any], s: Any) -> dict[str, tuple[Any, Any]]:
    """The settings in which a dataset's manifest differs from ``s``: ``{key: (made with, asked)}``."""
    if s.catalogue == "walkers":
        asked = {"catalogue": "walkers", "image_size": s.image_size, "seed": s.seed,
                 "frames_per_video": s.frames_per_video}
    else:
        asked = {"catalogue": s.catalogue, "split": s.split, "seed": s.seed, "image_size": s.image_size,
                 "pushes_per_object": s.pushes_per_object, "paired_twins": s.paired_twins}
    made = {**manifest, "paired_twins": manifest.get("paired_twins", 0)}
    return {k: (made.get(k), v) for k, v in asked.items() if made.get(k) != v}


def _data_status(out: Path, command: tuple[str, ...]) -> Status:
    """Done when the manifest lists every shard the options ask for (the stamp saves rebuilding the catalogue)."""
    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except FileNotFoundError:
        return Status("missing")
    except ValueError as err:
        return Status("partial", f"unreadable manifest: {err}")
    settings = parse_command("generate", command[2:], where=str(out))
    clash = _manifest_clash(manifest, settings)
    if clash:
        return Status("conflict", f"{out} was made with other settings (key: (made with, asked)) {clash}")
    listed = set(manifest.get("shards", {}))
    stamp = read_stamp(out)
    if stamp is not None and stamp.get("command") == list(command):
        ids = manifest.get("object_ids") or []
    else:
        ids = expected_object_ids(settings)
    have = sum(f"{i:04d}" in listed for i in ids)
    return Status("done") if ids and have == len(ids) else Status("partial", f"{have} of {len(ids)} shards")


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def _config_conflict(run: Path, command: tuple[str, ...]) -> str | None:
    """How ``run/config.json`` differs from the config the training command asks for (``None``: alike)."""
    # lazy: the config module only for a run that exists
    from evf_rl.config import config_from_dict

    settings = parse_command("train", command[2:], where=str(run))
    asked = _flat(dataclasses.replace(settings, resume=False).to_config().to_dict())
    try:
        made = _flat(config_from_dict(json.loads((run / "config.json").read_text())).to_dict())
    except (OSError, ValueError) as err:
        return f"{run}/config.json is unreadable ({err})"
    diffs = [f"{k} (the run's {made.get(k)!r}, the spec's {asked.get(k)!r})"
             for k in sorted(set(asked) | set(made)) if made.get(k) != asked.get(k)]
    if not diffs:
        return None
    return (f"{run} was trained with another config than the spec asks: {'; '.join(diffs)}. The runner never "
            f"overwrites a run: move {run} away or change the spec")


def _train_status(layout: Layout, t: TrainingSpec, seed: int, command: tuple[str, ...]) -> Status:
    name = f"{t.name}-s{seed}"
    run = layout.pretrained(name) if layout.uses_pretrained(t, seed) else layout.run(name)
    if t.two_stage is None and (run / "config.json").is_file():
        conflict = _config_conflict(run, command)
        if conflict:
            return Status("conflict", conflict)
    steps = run_steps(run)
    if layout.uses_pretrained(t, seed):
        if steps != t.steps:
            return Status("conflict", f"{run} holds {steps} steps, the spec asks {t.steps}: ship it again or --retrain")
        return Status("pretrained", str(run))
    if steps is None:
        return Status("missing")
    if steps > t.steps:
        return Status("conflict", f"{run} holds {steps} steps, more than the spec's {t.steps}")
    if steps < t.steps and t.two_stage is not None:
        return Status("conflict", f"{run} holds {steps} steps, not the spec's {t.steps} (a two-stage run does not "
                                  f"resume: move it away)")
    return Status("done") if steps == t.steps else Status("partial", f"{steps} of {t.steps} steps")


def _train_step(spec: Spec, layout: Layout, t: TrainingSpec, seed: int) -> Step:
    name = f"{t.name}-s{seed}"
    data, out = str(layout.data(t.data)), str(layout.run(name))
    if t.two_stage is not None:
        oracle = t.two_stage.oracle
        command = ("python", TWO_STAGE_SCRIPT, "--oracle-run", str(layout.resolve(spec, oracle)), "--data", data,
                   "--out", out, "--seed", str(seed), "--steps", str(t.steps), *t.two_stage.options)
        starts = (oracle,)
    else:
        init = ("--init-from", str(layout.resolve(spec, t.init_from))) if t.init_from else ()
        command = ("evf-rl", "train", "--data", data, "--out", out, "--seed", str(seed), "--steps", str(t.steps),
                   "--resume", *t.options, *init)
        starts = (t.init_from,) if t.init_from else ()
    inputs = (f"data:{t.data}", *(f"train:{r.name}" for r in starts))
    return Step(f"train:{name}", "train", command, inputs, _train_status(layout, t, seed, command),
                layout.run(name), steps=t.steps)


def _eval_step(spec: Spec, layout: Layout, e: EvaluationSpec, trainings: dict[str, Status]) -> Step:
    """The evaluation's step; ``trainings``: the statuses of the training steps, by step name."""
    out = layout.results(spec.name) / e.name
    runs = [layout.resolve(spec, r) for r in e.runs]
    head = ("python", e.script) if e.command == "script" else ("evf-rl", e.command)
    data = ("--data", str(layout.data(e.data))) if e.data else ()
    command = (*head, *data, *(("--runs", *map(str, runs)) if runs else ()), "--out", str(out), *e.options)
    # the stamp names each run by its spec name, so that a run and its shipped copy (the same weights) are
    # the same input: shipping a run does not make its evaluations run again
    named = {str(path): str(ref) for ref, path in zip(e.runs, runs)}
    record = {"command": [named.get(arg, arg) for arg in command],
              "runs": {str(ref): run_steps(path) for ref, path in zip(e.runs, runs)}}
    stamp = read_stamp(out)
    unfinished = [f"train:{r.name}" for r in e.runs if not trainings[f"train:{r.name}"].satisfied]
    if not (out / "results.json").is_file():
        status = Status("missing")
    elif unfinished:
        status = Status("changed", f"its runs train on: {', '.join(unfinished)}")
    elif stamp == record:
        status = Status("done")
    elif stamp is None or stamp.get("command") != record["command"]:
        status = Status("changed", "its command differs from the one that made it")
    else:
        status = Status("changed", f"its runs hold other steps than when it was made ({stamp.get('runs')})")
    run_needs = [n for n in e.needs if isinstance(n, RunRef)]
    inputs = ((f"data:{e.data}",) if e.data else ()) + tuple(dict.fromkeys(
        [f"train:{r.name}" for r in (*e.runs, *run_needs)] + [f"eval:{n}" for n in e.needs if isinstance(n, str)]))
    return Step(f"eval:{e.name}", "eval", command, inputs, status, out, record=record,
                run_paths={str(ref): path for ref, path in zip(e.runs, runs)})


def _used_runs(spec: Spec) -> list[RunRef]:
    """The runs a spec trains, in dependency order: its own trainings' seeds, and the imported runs that its
    evaluations use or that its runs start from."""
    wanted = [RunRef(t, s) for t in spec.own_trainings for s in spec.trainings[t].seeds]
    for e in spec.evaluations.values():
        wanted += [r for r in (*e.runs, *e.needs) if isinstance(r, RunRef)]
    ordered: dict[str, RunRef] = {}

    def visit(ref: RunRef) -> None:
        ref = RunRef(ref.training, ref.seed)
        if ref.name in ordered:
            return
        t = spec.trainings[ref.training]
        for start in filter(None, (t.init_from, t.two_stage and t.two_stage.oracle)):
            visit(start)
        ordered[ref.name] = ref

    for ref in wanted:
        visit(ref)
    return list(ordered.values())


def _ordered_evaluations(spec: Spec) -> list[EvaluationSpec]:
    ordered: dict[str, EvaluationSpec] = {}

    def visit(e: EvaluationSpec) -> None:
        for need in e.needs:
            if isinstance(need, str) and need not in ordered:
                visit(spec.evaluations[need])
        ordered.setdefault(e.name, e)

    for e in spec.evaluations.values():
        visit(e)
    return list(ordered.values())


def plan_steps(spec: Spec, layout: Layout) -> list[Step]:
    """Every step of ``spec`` in the order they run, with its status in ``layout``.

    Data first (the spec's own and the data its trainings and evaluations use), then the trainings in
    dependency order (a run after those it starts from), the evaluations (after those they need), and a
    ``claims`` step when the spec has claims.
    """
    runs = _used_runs(spec)
    evaluations = _ordered_evaluations(spec)
    data_names = list(dict.fromkeys([*spec.own_data, *(spec.trainings[r.training].data for r in runs),
                                     *(e.data for e in evaluations if e.data)]))
    steps = []
    for name in data_names:
        out = layout.data(name)
        command = ("evf-rl", "generate", "--out", str(out), *spec.data[name].options, "--no-progress")
        steps.append(Step(f"data:{name}", "data", command, (), _data_status(out, command), out,
                          record={"command": list(command)}))
    trainings = [_train_step(spec, layout, spec.trainings[r.training], r.seed) for r in runs]
    statuses = {s.name: s.status for s in trainings}
    steps += trainings + [_eval_step(spec, layout, e, statuses) for e in evaluations]
    if spec.claims:
        path = layout.results(spec.name) / "claims.json"
        try:
            have = set(json.loads(path.read_text()))
        except (OSError, ValueError):
            have = set()
        status = Status("done") if set(spec.claims) <= have else Status("missing")
        inputs = tuple(dict.fromkeys(f"eval:{e}" for c in spec.claims.values() for e in c.evaluations))
        steps.append(Step("claims", "claims", (), inputs, status, path))
    return steps
