"""Command-line options derived from settings dataclasses (evf_rl.settings)."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from evf_rl.evaluation.control import PlanSettings
from evf_rl.settings import add_arguments_from, field_docs, settings_from_arguments


@dataclass(kw_only=True)
class _Example:
    out: Path
    """where to write"""
    mode: Literal["fast", "slow"] = "fast"
    """how to run"""
    sizes: tuple[int, ...] = (1, 2)
    """several sizes"""
    limit: int | None = None
    """an optional limit"""
    flag: bool = True
    """a switch"""
    renamed: float = field(default=0.5, metadata={"flag": "--other"})
    """a renamed option"""
    hidden: object = field(default=None, metadata={"cli": False})


def _parser(cls=_Example) -> argparse.ArgumentParser:
    return add_arguments_from(argparse.ArgumentParser(exit_on_error=False), cls)


def test_field_docs_are_the_strings_under_the_fields():
    docs = field_docs(_Example)
    assert docs["out"] == "where to write" and docs["renamed"] == "a renamed option"
    assert "hidden" not in docs


def test_parsed_options_give_the_dataclass_with_its_types():
    args = _parser().parse_args(["--out", "d", "--mode", "slow", "--sizes", "3", "4", "5", "--limit", "7",
                                 "--no-flag", "--other", "2.5"])
    s = settings_from_arguments(_Example, args)
    assert s == _Example(out=Path("d"), mode="slow", sizes=(3, 4, 5), limit=7, flag=False, renamed=2.5)


def test_defaults_come_from_the_fields_and_are_shown_in_the_help():
    s = settings_from_arguments(_Example, _parser().parse_args(["--out", "d"]))
    assert s == _Example(out=Path("d"))
    text = _parser().format_help()
    assert "how to run [default: fast]" in text and "several sizes [default: 1 2]" in text
    assert "--hidden" not in text and "--other" in text and "--renamed" not in text


@pytest.mark.parametrize("argv, needle", [([], "--out"), (["--out", "d", "--mode", "medium"], "--mode"),
                                          (["--out", "d", "--limit", "x"], "--limit")])
def test_bad_command_lines_name_the_option(argv, needle, capsys):
    with pytest.raises((SystemExit, argparse.ArgumentError)) as err:
        add_arguments_from(argparse.ArgumentParser(), _Example).parse_args(argv)
    assert needle in str(err.value) + capsys.readouterr().err


def test_a_field_without_a_command_line_form_is_refused_by_name():
    @dataclass
    class Bad:
        fn: dict = field(default_factory=dict)

    with pytest.raises(TypeError, match="'fn'"):
        _parser(Bad)


def test_plan_options_are_the_plan_settings_fields_with_their_defaults():
    parser = _parser(PlanSettings)
    s = settings_from_arguments(PlanSettings, parser.parse_args(["--out", "o"]))
    assert s == PlanSettings(out=Path("o"))  # every command-line default is the field's
    s = settings_from_arguments(PlanSettings, parser.parse_args(
        ["--out", "o", "--support", "dataset", "online", "--horizon", "2", "--no-stop-early", "--runs", "a", "b"]))
    assert s.support_modes == ("dataset", "online") and s.planning_horizon == 2 and not s.stop_early
    assert s.runs == (Path("a"), Path("b"))
    documented = field_docs(PlanSettings)
    assert all(documented.get(f.name) for f in dataclasses.fields(PlanSettings)), "every option has a help text"
    assert s.protocol().planning_horizon == 2 and not hasattr(s.protocol(), "runs")


def test_run_control_refuses_an_unknown_setting_by_name(tmp_path):
    from evf_rl.evaluation.control import run_control

    with pytest.raises(TypeError, match="num_candidats"):
        run_control(out=tmp_path, num_candidats=3)
