"""The ``evf-rl`` command line: generate · prepare-kth · train · evaluate · plan · report · demo.

One table, :data:`COMMANDS`, names every command: its help line, its settings dataclass and the
function that runs it, as ``"module:attribute"`` paths imported only when the command is used (so
``evf-rl --help`` starts at once and imports no torch). A command's options are derived from its
settings' fields (:mod:`evf_rl.settings`); :func:`main` parses them, builds the settings and calls
the run function, which returns the exit code. Bad input is reported on one line, ``error: evf-rl
CMD: ...``, with exit code 2 (``--verbose`` shows the traceback instead). Adding a command is one
entry in :data:`COMMANDS`.

The run functions below (``*_command``) are this layer's part of their commands: they call the
library and print its summary (library code logs, never prints). :func:`reference_markdown` writes
the command-line reference, ``docs/cli.md``, from the same table.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import logging
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from evf_rl import __version__
from evf_rl.settings import add_arguments_from, options_markdown, settings_from_arguments

if TYPE_CHECKING:
    from evf_rl.data.generate_settings import GenerateSettings
    from evf_rl.data.kth import PrepareKTHSettings
    from evf_rl.demo import DemoSettings
    from evf_rl.evaluation.adaptation_rule import EvaluateCommandSettings
    from evf_rl.evaluation.control import PlanSettings
    from evf_rl.evaluation.report import ReportSettings
    from evf_rl.train_settings import TrainSettings

__all__ = [
    "COMMANDS", "Command", "REFERENCE_COMMAND", "build_parser", "demo_command", "evaluate_command", "generate_command",
    "main", "plan_command", "prepare_kth_command", "reference_markdown", "report_command", "train_command", "version",
    "write_reference",
]

REFERENCE_COMMAND = "python -m evf_rl.cli --write-reference docs/cli.md"
"""The command that regenerates ``docs/cli.md`` (:func:`write_reference`)."""


@functools.cache
def _load(path: str) -> Any:
    """The attribute ``"module:attribute"`` names, importing its module."""
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class Command:
    """One ``evf-rl`` command.

    Args:
        help: the line ``evf-rl --help`` shows for it.
        settings: ``"module:Class"``, its settings dataclass; the options are derived from its fields.
        run: ``"module:function"``, called with the settings object; returns the exit code.

    Both paths are imported only when the command is used.
    """

    help: str
    settings: str
    run: str

    def __post_init__(self) -> None:
        for name in ("settings", "run"):
            module, colon, attribute = getattr(self, name).partition(":")
            if not (module and colon and attribute.isidentifier()):
                raise ValueError(f"Command {name}: expected 'module:attribute', got {getattr(self, name)!r}")

    def settings_class(self) -> type:
        """The settings dataclass (imports its module)."""
        return _load(self.settings)

    def run_function(self) -> Callable[[Any], int]:
        """The run function (imports its module)."""
        return _load(self.run)


COMMANDS: dict[str, Command] = {
    "generate": Command(help="simulate pushes and write the episodic dataset (one shard per object)",
                        settings="evf_rl.data.generate_settings:GenerateSettings", run="evf_rl.cli:generate_command"),
    "prepare-kth": Command(help="convert a local copy of KTH Action into the shard format (action-free)",
                           settings="evf_rl.data.kth:PrepareKTHSettings", run="evf_rl.cli:prepare_kth_command"),
    "train": Command(help="train an EVF or SAVP world model with the set-level ELBO",
                     settings="evf_rl.train_settings:TrainSettings", run="evf_rl.cli:train_command"),
    "evaluate": Command(help="video-prediction evaluation of trained runs and baselines",
                        settings="evf_rl.evaluation.adaptation_rule:EvaluateCommandSettings",
                        run="evf_rl.cli:evaluate_command"),
    "plan": Command(help="visual MPC: re-positioning / trajectory tracking with CEM",
                    settings="evf_rl.evaluation.control.settings:PlanSettings", run="evf_rl.cli:plan_command"),
    "reproduce": Command(help="run a study spec of experiments/: what is missing, skipping what is done",
                         settings="evf_rl.reproduce:ReproduceSettings", run="evf_rl.reproduce:main"),
    "report": Command(help="gather training runs and result files into one results/README.md",
                      settings="evf_rl.evaluation.report:ReportSettings", run="evf_rl.cli:report_command"),
    "demo": Command(help="the main job on a small default: generate → train → evaluate → plan",
                    settings="evf_rl.demo:DemoSettings", run="evf_rl.cli:demo_command"),
}
"""Every ``evf-rl`` command, in the order ``evf-rl --help`` lists them."""


# ----------------------------------------------------------------------------- parsing
class _Parser(argparse.ArgumentParser):
    """argparse reporting a usage error on one line, ``error: PROG: ...``, with exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


class _CommandParser(_Parser):
    """A command's parser; its options are added from the settings dataclass when it is first used."""

    def __init__(self, *args: Any, command: Command, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.command = command
        self._built = False

    def build(self) -> None:
        """Adds the options (imports the settings' module, once)."""
        if not self._built:
            self._built = True
            add_arguments_from(self, self.command.settings_class())

    def parse_known_args(self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
                         ) -> tuple[argparse.Namespace, list[str]]:
        self.build()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self.build()
        return super().format_help()


class _WriteReference(argparse.Action):
    """``--write-reference PATH``: writes the reference (:func:`write_reference`) and exits."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        parser.exit(0, f"wrote {write_reference(values)}\n")


def version() -> str:
    """The installed ``evf-rl`` version (the package's ``__version__`` when it is not installed)."""
    try:
        return metadata.version("evf-rl")
    except metadata.PackageNotFoundError:  # e.g. run from a source tree on PYTHONPATH
        return __version__


def _global_options() -> list[tuple[tuple[str, ...], dict[str, Any]]]:
    """``(flags, add_argument keywords)`` of the options before the command (the parser's and the reference's)."""
    return [
        (("-v", "--verbose"), {"action": "store_true", "dest": "evf_rl_verbose",
                               "help": "debug logging, and the traceback of an error instead of its one line"}),
        (("--version",), {"action": "version", "version": f"evf-rl {version()}",
                          "help": "print evf-rl and its version, and exit"}),
        (("--write-reference",), {"action": _WriteReference, "metavar": "PATH",
                                  "help": "write this command-line reference (Markdown) to PATH, and exit"}),
    ]


def build_parser(commands: Mapping[str, Command] | None = None) -> argparse.ArgumentParser:
    """The full ``evf-rl`` argument parser; each command's options are built when it is parsed.

    Args:
        commands: the commands (default :data:`COMMANDS`).
    """
    parser = _Parser(prog="evf-rl", description=__doc__.splitlines()[0].replace("``", ""))
    for flags, kw in _global_options():
        parser.add_argument(*flags, **kw)
    sub = parser.add_subparsers(dest="evf_rl_command", required=True, metavar="COMMAND",
                                parser_class=_CommandParser)
    for name, command in (COMMANDS if commands is None else commands).items():
        sub.add_parser(name, help=command.help, description=command.help, command=command)
    return parser


def _bad_input(err: BaseException) -> bool:
    """Whether ``err`` is the user's input being wrong (one line), not a bug (a traceback)."""
    # lazy: only read when a command failed
    from evf_rl.data.shards import ShardError

    return isinstance(err, (ValueError, KeyError, FileNotFoundError, FileExistsError, ShardError))


def main(argv: list[str] | None = None) -> int:
    """Run ``evf-rl``; returns the process exit code (0 also after ``--help`` / ``--version``)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:  # --help, --version, or a usage error already reported on one line
        return int(done.code or 0)
    logging.basicConfig(level=logging.DEBUG if args.evf_rl_verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    name = args.evf_rl_command
    command = COMMANDS[name]
    try:
        settings = settings_from_arguments(command.settings_class(), args)
        return int(command.run_function()(settings) or 0)
    except Exception as err:
        if args.evf_rl_verbose or not _bad_input(err):
            raise
        message = " ".join(line.strip() for line in str(err).splitlines())
        print(f"error: evf-rl {name}: {message}", file=sys.stderr)
        return 2


# ----------------------------------------------------------------------------- the reference
def _metavar(kw: dict[str, Any]) -> str:
    return f" {kw['metavar']}" if "metavar" in kw else ""


def reference_markdown(commands: Mapping[str, Command] | None = None) -> str:
    """The command-line reference in Markdown: every command's help and options, from its settings.

    Args:
        commands: the commands (default :data:`COMMANDS`).

    Returns:
        The text of ``docs/cli.md``.
    """
    commands = COMMANDS if commands is None else commands
    parts = [
        "# `evf-rl` command-line reference", "",
        "<!-- Generated from the commands' settings dataclasses by evf_rl.cli.reference_markdown(): do not edit. -->",
        "",
        f"Generated from the settings dataclasses of the commands; regenerate it with `{REFERENCE_COMMAND}` "
        "(`tests/test_cli.py` fails when it is stale). Each option's help is the docstring of its field.", "",
        "`evf-rl [options] COMMAND [command options]`; `python -m evf_rl COMMAND ...` is the same. Exit codes: 0 "
        "done, 2 bad input (one line, `error: evf-rl COMMAND: ...`), 3 `train` stopped on a non-finite loss.", "",
        "| Option | Description |", "|---|---|",
        *(f"| {', '.join(f'`{flag}{_metavar(kw)}`' for flag in flags)} | {kw['help']} |"
          for flags, kw in _global_options()), "",
        "| Command | What it does |", "|---|---|",
        *(f"| [`{name}`](#evf-rl-{name}) | {command.help} |" for name, command in commands.items()), "",
    ]
    for name, command in commands.items():
        cls = command.settings_class()
        parts += [f"## `evf-rl {name}`", "", f"{command.help[0].upper()}{command.help[1:]}.", "",
                  f"Settings: `{cls.__module__}.{cls.__qualname__}`.", "", options_markdown(cls), ""]
    return "\n".join(parts)


def write_reference(path: str | Path = "docs/cli.md") -> Path:
    """Writes :func:`reference_markdown` to ``path`` (atomically); returns the path."""
    # lazy: only the reference's writer needs the io helpers
    from evf_rl.utils.io import atomic_write_text

    path = Path(path)
    atomic_write_text(path, reference_markdown())
    return path


# ----------------------------------------------------------------------------- the run functions
def generate_command(settings: GenerateSettings) -> int:
    """``evf-rl generate``: generates the dataset (or merges parts into it, ``--merge``) and prints its size."""
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.data.generate import generate_dataset, merge_datasets

    manifest = merge_datasets(settings.out, settings.merge) if settings.merge else generate_dataset(settings)
    shards = manifest["shards"].values()
    frames = sum(e["num_frames"] for e in shards)
    size = sum(e["bytes"] for e in shards)
    print(f"{settings.out}: {len(manifest['shards'])} objects, {frames} frames, {size / 1e6:.1f} MB")
    return 0


def prepare_kth_command(settings: PrepareKTHSettings) -> int:
    """``evf-rl prepare-kth``: converts the KTH folder and prints its groups and frames."""
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.data.kth import prepare_kth

    manifest = prepare_kth(settings.src, settings.out, image_size=settings.image_size, progress=settings.progress)
    splits = [g["split"] for g in manifest["groups"].values()]
    frames = sum(e["num_frames"] for e in manifest["shards"].values())
    print(f"{settings.out}: {len(splits)} (person, action) groups ({splits.count('seen')} train, "
          f"{splits.count('unseen')} test), {frames} frames")
    return 0


def train_command(settings: TrainSettings) -> int:
    """``evf-rl train``: trains (or resumes) a run and prints its final metrics; 3 on a non-finite loss."""
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.plots import preview_gif
    from evf_rl.training import NonFiniteLossError, train

    cfg = settings.to_config()
    try:
        result = train(cfg, data=settings.data, out=settings.out, resume=settings.resume, steps=settings.steps,
                       init_from=settings.init_from, preview_writer=preview_gif, progress=settings.progress)
    except NonFiniteLossError as err:  # not bad input: the run stopped, its last finite checkpoint is kept
        print(f"error: evf-rl train: {err}", file=sys.stderr)
        return 3
    metrics = ", ".join(f"{k}={v:.4g}" for k, v in sorted(result.final_metrics.items()))
    print(f"trained {cfg.model.kind} ({cfg.preset}) for {result.steps} steps in {result.wall_time_s:.1f}s "
          f"({result.sequences_per_s:.2f} seq/s): {metrics}")
    print(f"checkpoint: {result.checkpoint}")
    if cfg.meta.algorithm != "none":
        print(f"inner rule (also the test-time adaptation, read by evf-rl evaluate): {cfg.meta.inner_optimizer}, "
              f"{cfg.meta.inner_steps} steps at lr {cfg.meta.inner_lr:g}")
    return 0


def evaluate_command(settings: EvaluateCommandSettings) -> int:
    """``evf-rl evaluate``: evaluates with the runs' adaptation rule (warning where it breaks) and prints the table."""
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.prediction import evaluate_prediction

    resolved, warnings = settings.resolved()
    for line in warnings:
        print(f"warning: {line}", file=sys.stderr)
    results = evaluate_prediction(resolved)
    print((Path(resolved.out) / "results.md").read_text())
    print(f"wrote {resolved.out} in {results['wall_time_s']:.1f}s")
    return 0


def plan_command(settings: PlanSettings) -> int:
    """``evf-rl plan``: runs the control task and prints its table."""
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.control import run_control

    results = run_control(settings)
    print((Path(settings.out) / "results.md").read_text())
    print(f"wrote {settings.out}: {', '.join(sorted(results.get('summary', {})))}")
    return 0


def report_command(settings: ReportSettings) -> int:
    """``evf-rl report``: writes the results index and prints its path."""
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.report import write_report

    index = write_report(settings.out, runs=settings.runs, sections=settings.sections, command=settings.command)
    print(f"wrote {index}")
    return 0


def demo_command(settings: DemoSettings) -> int:
    """``evf-rl demo``: runs the demo and prints its summary (JSON)."""
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.demo import run_demo

    summary = run_demo(**{f.name: getattr(settings, f.name) for f in fields(settings)})
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
