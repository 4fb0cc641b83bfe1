"""Command-line options derived from settings dataclasses (evf_rl.settings)."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from evf_rl.evaluation.control import PlanSettings
from evf_rl.settings import add_arguments_from, field_docs, options_markdown, settings_from_arguments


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


def test_train_settings_override_only_what_is_given(tmp_path):
    from evf_rl.config import preset
    from evf_rl.train_settings import TrainSettings

    parser = _parser(TrainSettings)
    base = settings_from_arguments(TrainSettings, parser.parse_args(["--data", "d", "--out", str(tmp_path)]))
    assert base.to_config() == preset("cpu")  # nothing given: the cpu preset, untouched
    s = settings_from_arguments(TrainSettings, parser.parse_args(
        ["--data", "d", "--out", str(tmp_path), "--preset", "debug", "--model", "oracle", "--conditioning", "concat",
         "--no-context-query", "--property-weight", "0.5", "--logger", "tensorboard", "--inner-lr", "0.01",
         "--motion-weight", "4", "--ngf", "12", "--interaction-dim", "16", "--image-size", "64",
         "--oracle-properties", "constant"]))
    cfg = s.to_config()
    expected = preset("debug", model="oracle")
    expected.model.conditioning, expected.model.context_query = "concat", False
    expected.loss.property_weight, expected.log.logger, expected.meta.inner_lr = 0.5, "tensorboard", 0.01
    expected.loss.motion_weight, expected.model.ngf, expected.model.interaction_dim = 4.0, 12, 16
    expected.model.image_size, expected.model.oracle_properties = 64, "constant"
    assert cfg == expected
    assert cfg.model.world_model_kwargs(action_dim=4, properties_dim=3)["oracle_properties"] == "constant"
    pose = settings_from_arguments(TrainSettings, parser.parse_args(
        ["--data", "d", "--out", str(tmp_path), "--model", "oracle", "--oracle-properties", "pose"]))
    assert pose.to_config().model.oracle_properties == "pose"
    with pytest.raises(argparse.ArgumentError, match="invalid choice: 'yaw' .*'constant', 'pose'"):
        parser.parse_args(["--data", "d", "--out", str(tmp_path), "--oracle-properties", "yaw"])
    assert TrainSettings(data="d", out=tmp_path, meta="fomaml").to_config().data.objects_per_batch == 4
    paired = settings_from_arguments(TrainSettings, parser.parse_args(
        ["--data", "d", "--out", str(tmp_path), "--pair-twins"])).to_config().data
    assert paired.pair_twins and paired.objects_per_batch == 2  # one look-alike pair per batch
    assert TrainSettings(data="d", out=tmp_path, pair_twins=True, objects_per_batch=4).to_config().data.objects_per_batch == 4
    assert TrainSettings(data="d", out=tmp_path, pair_twins=True, twin_weight=1.0).to_config().loss.twin_weight == 1.0
    with pytest.raises(ValueError, match="--twin-weight needs --pair-twins"):
        TrainSettings(data="d", out=tmp_path, twin_weight=1.0).to_config()
    with pytest.raises(ValueError, match="micro-batches"):
        TrainSettings(data="d", out=tmp_path, pair_twins=True, twin_weight=1.0, grad_accumulation=2).to_config()
    with pytest.raises(ValueError, match="grad_accumulation"):
        TrainSettings(data="d", out=tmp_path, grad_accumulation=0).to_config()


def test_train_settings_resume_the_saved_config_and_refuse_a_different_preset(tmp_path):
    import json

    from evf_rl.config import preset
    from evf_rl.train_settings import TrainSettings

    saved = preset("debug", model="savp")
    saved.optim.lr = 3e-4
    (tmp_path / "config.json").write_text(json.dumps(saved.to_dict()))
    assert TrainSettings(data="d", out=tmp_path, resume=True).to_config() == saved
    assert TrainSettings(data="d", out=tmp_path, resume=True, seed=7).to_config().seed == 7
    with pytest.raises(ValueError, match="--preset cpu differs"):
        TrainSettings(data="d", out=tmp_path, resume=True, preset="cpu").to_config()
    assert TrainSettings(data="d", out=tmp_path, resume=True, image_size=32).to_config() == saved  # the same size
    with pytest.raises(ValueError, match="--image-size 64 differs"):
        TrainSettings(data="d", out=tmp_path, resume=True, image_size=64).to_config()


@dataclass(kw_only=True)
class _Grouped:
    pairs: tuple[tuple[str, Path], ...] = field(default=(), metadata={"flag": "--pair", "metavar": ("NAME", "PATH")})
    """a | piped <help> with 100 % and `a|b`"""
    sizes: tuple[tuple[int, int], ...] = ()
    """int groups"""


def test_a_group_field_is_a_repeatable_option_of_typed_values():
    parser = _parser(_Grouped)
    s = settings_from_arguments(_Grouped, parser.parse_args(["--pair", "a", "x/y", "--pair", "b", "z",
                                                             "--sizes", "3", "4"]))
    assert s == _Grouped(pairs=(("a", Path("x/y")), ("b", Path("z"))), sizes=((3, 4),))
    assert settings_from_arguments(_Grouped, parser.parse_args([])) == _Grouped()
    with pytest.raises(argparse.ArgumentError, match="--sizes"):
        parser.parse_args(["--sizes", "3", "x"])  # a homogeneous group is typed by argparse itself
    assert "100 % and" in parser.format_help()  # a % in a help text is not a format directive


def test_a_group_of_choices_is_refused_by_name():
    @dataclass
    class Bad:
        modes: tuple[tuple[Literal["a"], int], ...] = ()

    with pytest.raises(TypeError, match="'modes'"):
        _parser(Bad)


def test_options_markdown_is_one_row_per_option_as_the_parser_takes_it():
    assert options_markdown(_Example).splitlines() == [
        "| Option | Value | Default | Description |",
        "|---|---|---|---|",
        "| `--out` | path | required | where to write |",
        "| `--mode` | one of `fast`, `slow` | `fast` | how to run |",
        "| `--sizes` | int (one or more) | `1 2` | several sizes |",
        "| `--limit` | int | – | an optional limit |",
        "| `--flag`, `--no-flag` | switch | on | a switch |",
        "| `--other` | float | `0.5` | a renamed option |",
    ]
    rows = options_markdown(_Grouped).splitlines()
    assert rows[2] == (r"| `--pair` | `NAME PATH`, repeatable | – "
                       r"| a \| piped &lt;help> with 100 % and `a\|b` |")
    assert rows[3] == "| `--sizes` | `VALUE VALUE`, repeatable | – | int groups |"
