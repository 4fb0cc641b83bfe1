"""``evf-rl reproduce SPEC``: the settings, the run over a spec's steps, and the dry run's listing."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tqdm.auto import tqdm

from evf_rl.reproduce.claims import compute_claims, write_claims
from evf_rl.reproduce.options import SpecError
from evf_rl.reproduce.ship import ship
from evf_rl.reproduce.spec import Spec, load_spec
from evf_rl.reproduce.steps import STAMP_NAME, Layout, Status, Step, plan_steps, read_stamp, run_steps
from evf_rl.settings import add_arguments_from
from evf_rl.utils.io import atomic_write_text

__all__ = ["ReproduceSettings", "add_arguments", "describe", "main", "run_streaming", "settings_from_namespace"]


@dataclass(kw_only=True)
class ReproduceSettings:
    """What ``evf-rl reproduce`` takes (its options are derived from these fields)."""

    spec: Path = field(metadata={"positional": True})
    """The study's spec, experiments/NAME.yaml."""
    dry_run: bool = False
    """List every step with its status and command; run nothing."""
    only: str | None = None
    """Run this one step (data:NAME, train:NAME-sSEED, eval:NAME or claims); its inputs must be done."""
    retrain: bool = False
    """Train the runs that ship under pretrained/ into runs/ instead of using the shipped weights."""
    ship: bool = False
    """Copy the finished runs listed under pretrained: (averaged weights and config) into pretrained/ and
    print their sizes; nothing else runs."""
    root: Path = Path(".")
    """The directory that holds data/, runs/, results/ and pretrained/."""
    progress: bool | None = None
    """tqdm bar over the steps (default: only on a terminal)."""
    runner: Callable[[list[str]], int] | None = field(default=None, metadata={"cli": False})
    """Runs one step's process (its argv) and returns its exit code (default: run_streaming); tests
    inject a fake."""


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds ``reproduce``'s arguments to ``parser``: the spec (positional) and one option per other
    :class:`ReproduceSettings` field."""
    return add_arguments_from(parser, ReproduceSettings)


def settings_from_namespace(namespace: argparse.Namespace) -> ReproduceSettings:
    """The :class:`ReproduceSettings` of arguments parsed by :func:`add_arguments`."""
    names = [f.name for f in dataclasses.fields(ReproduceSettings) if hasattr(namespace, f.name)]
    return ReproduceSettings(**{n: getattr(namespace, n) for n in names})


def _echo(line: str) -> None:
    tqdm.write(line)  # above the bar, on stdout


def _error(line: str) -> None:
    tqdm.write(f"error: reproduce: {line}", file=sys.stderr)


def run_streaming(argv: list[str]) -> int:
    """Runs ``argv``, its output (stdout and stderr) streamed line by line above the progress bar; returns
    its exit code. Interrupted, it stops the process before passing the interrupt on."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1, env=env)
    try:
        for line in proc.stdout or ():
            _echo(line.rstrip("\n"))
        return proc.wait()
    except BaseException:
        proc.terminate()
        proc.wait()
        raise


def _shown(step: Step) -> str:
    if step.kind == "claims":
        return f"-> {step.output}"
    if step.status.state == "pretrained":
        return f"uses {step.status.detail}"
    return shlex.join(step.command)


def describe(spec: Spec, steps: list[Step]) -> list[str]:
    """The dry run's listing: a header, then one line per step with its name, status and command."""
    counts: dict[str, int] = {}
    for s in steps:
        counts[s.status.state] = counts.get(s.status.state, 0) + 1
    lines = [f"{spec.path}: {len(steps)} steps ({', '.join(f'{n} {k}' for k, n in counts.items())})"]
    name_w = max((len(s.name) for s in steps), default=0)
    status_w = max((len(str(s.status)) for s in steps if s.status.state != "conflict"), default=0)
    for s in steps:
        status = "pretrained" if s.status.state == "pretrained" else str(s.status)
        lines.append(f"  {s.name:<{name_w}}  {status:<{status_w}}  {_shown(s)}")
    return lines


def _only(steps: list[Step], name: str) -> list[Step]:
    """``[the step named name]``, once its inputs are satisfied."""
    by_name = {s.name: s for s in steps}
    if name not in by_name:
        raise SpecError(f"--only {name}: no such step (steps: {', '.join(by_name)})")
    step = by_name[name]
    if step.status.state == "pretrained":
        raise SpecError(f"--only {name}: the run resolves to {step.status.detail}; pass --retrain to train it")
    waiting = [f"{i} ({by_name[i].status})" for i in step.inputs if not by_name[i].status.satisfied]
    if waiting:
        raise SpecError(f"--only {name}: its inputs are not done: {', '.join(waiting)}")
    return [step]


def _eval_record(step: Step) -> dict:
    """An evaluation's record now: its command and the steps its runs hold (after this call's trainings)."""
    record = dict(step.record or {})
    paths = step.run_paths or {}
    record["runs"] = {r: run_steps(paths.get(r, Path(r))) for r in record.get("runs", {})}
    return record


def _current(step: Step) -> Status:
    """A step's status when its turn comes: an evaluation's runs may have trained meanwhile."""
    if step.kind != "eval" or not (step.output / "results.json").is_file():
        return step.status
    same = read_stamp(step.output) == _eval_record(step)
    return Status("done") if same else Status("changed", "its runs changed since it was made")


def _finish(step: Step) -> str | None:
    """Checks what a step left and records its stamp; returns a problem, or ``None``."""
    if step.kind == "train":
        steps = run_steps(step.output)
        if steps != step.steps:
            return f"step {step.name} ended but {step.output} holds {steps} of {step.steps} steps"
        return None
    if step.kind == "eval" and not (step.output / "results.json").is_file():
        return f"step {step.name} ended without writing {step.output}/results.json"
    record = _eval_record(step) if step.kind == "eval" else step.record
    if record is not None and read_stamp(step.output) != record:
        atomic_write_text(step.output / STAMP_NAME, json.dumps(record, indent=2) + "\n")
    return None


def _claims(spec: Spec, layout: Layout) -> None:
    claims = compute_claims(spec, layout)
    claims_path, headline = write_claims(spec, layout, claims)
    for name, c in sorted(claims.items()):
        lo, hi = c["ci"]
        ci = f" [{lo:.3g}, {hi:.3g}]" if lo is not None and hi is not None else ""
        _echo(f"claim {name}: {c['value']:.3g}{ci} {c['unit']} (n={c['n']})")
    _echo(f"wrote {claims_path} and {headline}")


def _run(spec: Spec, layout: Layout, steps: list[Step], settings: ReproduceSettings) -> int:
    runner = settings.runner or run_streaming
    disable = None if settings.progress is None else not settings.progress  # None: only on a terminal
    bar = tqdm(total=len(steps), desc=f"reproduce {spec.name}", unit="step", disable=disable, dynamic_ncols=True)
    current = "the first step"
    try:
        for step in steps:
            current = step.name
            bar.set_postfix_str(step.name)
            status = _current(step)
            if step.kind == "claims":
                _claims(spec, layout)
            elif status.satisfied:
                _echo(f"{step.name}: {status}, skipped")
                if step.kind == "data":
                    _finish(step)  # a dataset made by hand gets its stamp: the next check is quick
            else:
                _echo(f"{step.name}: {status} -> {shlex.join(step.command)}")
                code = runner(step.argv())
                if code != 0:
                    _error(f"step {step.name} failed with exit code {code}: {shlex.join(step.command)}")
                    return code
                problem = _finish(step)
                if problem:
                    _error(problem)
                    return 1
            bar.update(1)
    except KeyboardInterrupt:
        _error(f"interrupted during {current}: run the same command again to resume")
        return 130
    finally:
        bar.close()
    return 0


def main(settings: ReproduceSettings) -> int:
    """Runs what ``settings.spec`` is missing, in order (module docstring of :mod:`evf_rl.reproduce`);
    returns the exit code: 0, a failing step's own code, or 2 for a spec, claim or conflict error (the
    message names the file, step or claim)."""
    layout = Layout(settings.root, settings.retrain)
    try:
        spec = load_spec(settings.spec)
        if settings.ship:
            shipped = ship(spec, layout, dry_run=settings.dry_run)
            for s in shipped:
                _echo(f"{'would ship' if settings.dry_run else 'shipped'} {s.run}: {s.source} -> {s.target} "
                      f"({s.bytes / 1e6:.2f} MB)")
            total = sum(s.bytes for s in shipped) / 1e6
            _echo(f"{len(shipped)} run{'' if len(shipped) == 1 else 's'}, {total:.2f} MB in all")
            return 0
        steps = plan_steps(spec, layout)
        if settings.only is not None:
            steps = _only(steps, settings.only)
        if settings.dry_run:
            for line in describe(spec, steps):
                _echo(line)
            return 0
        conflicts = [s for s in steps if s.status.state == "conflict"]
        for s in conflicts:
            _error(f"step {s.name}: {s.status.detail}")
        return 2 if conflicts else _run(spec, layout, steps, settings)
    except ValueError as err:  # SpecError, ClaimError: bad input, one line naming what was wrong
        _error(str(err))
        return 2
