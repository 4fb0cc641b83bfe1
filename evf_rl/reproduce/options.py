"""The library commands' own options, read back from a spec: each command's settings dataclass parses the
argument list a step will run, so that an unknown or misspelt option fails when the spec is loaded, not
hours later when its step starts.
"""

from __future__ import annotations

import argparse
import shlex
from collections.abc import Sequence
from typing import Any, NoReturn

from evf_rl.settings import add_arguments_from, settings_from_arguments

__all__ = ["SpecError", "check_options", "parse_command", "split_options"]


class SpecError(ValueError):
    """A spec that cannot be run as written: the message names the file, the key and what was wrong."""


class _RaisingParser(argparse.ArgumentParser):
    """An argument parser that raises :class:`SpecError` instead of printing usage and exiting."""

    def error(self, message: str) -> NoReturn:
        raise SpecError(message)


def split_options(options: str | None, where: str) -> tuple[str, ...]:
    """``options`` split as a shell would (``None``: no options).

    Raises:
        SpecError: unbalanced quotes, naming ``where``.
    """
    try:
        return tuple(shlex.split(options or ""))
    except ValueError as err:
        raise SpecError(f"{where}: options {options!r}: {err}") from None


def check_options(options: Sequence[str], *, forbidden: Sequence[str], where: str) -> None:
    """Refuses options that the runner sets itself (e.g. ``--out``), in either ``--flag value`` or
    ``--flag=value`` form.

    Raises:
        SpecError: naming ``where`` and the flag.
    """
    for token in options:
        flag = token.split("=", 1)[0]
        if flag in forbidden:
            raise SpecError(f"{where}: options must not set {flag} (the runner sets {', '.join(forbidden)})")


def _settings_class(command: str) -> type:
    """The settings dataclass whose fields are ``evf-rl COMMAND``'s options."""
    if command == "generate":
        # lazy: each command's settings load only when a spec uses that command
        from evf_rl.data.generate_settings import GenerateSettings

        return GenerateSettings
    if command == "train":
        # lazy: each command's settings load only when a spec uses that command
        from evf_rl.train_settings import TrainSettings

        return TrainSettings
    if command == "evaluate":
        # lazy: each command's settings load only when a spec uses that command
        from evf_rl.evaluation.prediction_settings import EvaluateSettings

        return EvaluateSettings
    if command == "plan":
        # lazy: the control package loads torch and the planners; only a spec with a plan step needs it
        from evf_rl.evaluation.control.settings import PlanSettings

        return PlanSettings
    raise SpecError(f"no settings for command {command!r}")


def parse_command(command: str, argv: Sequence[str], *, where: str) -> Any:
    """The settings dataclass of ``evf-rl COMMAND ARGV`` (``GenerateSettings``, ``TrainSettings``,
    ``EvaluateSettings`` or ``PlanSettings``), parsed as the command would, abbreviations refused.

    Raises:
        SpecError: an unknown option, a bad value or a missing required one, naming ``where``.

    Examples:
        >>> parse_command("generate", ["--out", "d", "--objects", "4"], where="data:tiny").objects
        4
    """
    cls = _settings_class(command)
    parser = add_arguments_from(_RaisingParser(prog=f"evf-rl {command}", add_help=False, allow_abbrev=False), cls)
    try:
        namespace = parser.parse_args(list(argv))
        return settings_from_arguments(cls, namespace)
    except SpecError as err:
        raise SpecError(f"{where}: evf-rl {command} {shlex.join(argv)}: {err}") from None
    except (TypeError, ValueError) as err:  # a settings class that checks its values itself
        raise SpecError(f"{where}: evf-rl {command} {shlex.join(argv)}: {err}") from None
