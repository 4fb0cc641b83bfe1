"""The ``evf-rl`` command line: one table of commands, their options from settings, errors, version, reference."""

from __future__ import annotations

import dataclasses
import inspect
import re
import subprocess
import sys
import types
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import pytest

import evf_rl
from evf_rl import cli
from evf_rl.cli import COMMANDS, Command, main, reference_markdown
from evf_rl.settings import field_docs

ROOT = Path(__file__).resolve().parents[1]


def _flags(cls: type) -> list[str]:
    """The options of a settings class; a positional argument appears as its metavar (``SPEC``)."""
    return [f.name.upper() if f.metadata.get("positional") else f.metadata.get("flag", "--" + f.name.replace("_", "-"))
            for f in dataclasses.fields(cls) if f.metadata.get("cli", True)]


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_has_the_options_of_its_settings_and_a_help(name, capsys):
    assert main([name, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: evf-rl {name} ") and COMMANDS[name].help in out
    settings = COMMANDS[name].settings_class()
    assert dataclasses.is_dataclass(settings) and callable(COMMANDS[name].run_function())
    missing = [flag for flag in _flags(settings) if not re.search(rf"^\s+{re.escape(flag)}\b", out, re.M)]
    assert not missing, f"evf-rl {name} --help lacks {missing}"
    documented = field_docs(settings)
    assert all(documented.get(f.name) for f in dataclasses.fields(settings)), "every option has a help text"


def test_the_top_level_help_lists_every_command_and_imports_no_torch():
    code = ("import sys; from evf_rl.cli import main; rc = main(['--help']); "
            "print(rc, sorted(m for m in ('torch', 'numpy', 'evf_rl.train_settings') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.splitlines()[-1] == "0 []", done.stdout[-500:]
    assert all(f"    {name} " in done.stdout for name in COMMANDS)


def test_version_is_the_installed_one_and_the_packages(capsys, monkeypatch):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"evf-rl {metadata.version('evf-rl')}\n"
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^version = "([^"]+)"', pyproject, re.M).group(1) == evf_rl.__version__

    def not_installed(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(cli.metadata, "version", not_installed)
    assert cli.version() == evf_rl.__version__


def test_docs_cli_md_is_the_generated_reference():
    path = ROOT / "docs" / "cli.md"
    written = path.read_text() if path.exists() else ""
    assert written == reference_markdown(), (
        f"{path} is stale: the settings dataclasses changed; regenerate it with `{cli.REFERENCE_COMMAND}`")


def test_the_reference_documents_every_option_and_writes_atomically(tmp_path, capsys):
    text = reference_markdown()
    for name, command in COMMANDS.items():
        section = text.split(f"## `evf-rl {name}`")[1].split("\n## ")[0]
        assert all(f"| `{flag}`" in section for flag in _flags(command.settings_class())), name
    assert "| `--pushes-per-object` | int | `100` |" in text and "| `--horizon` | int (one or more) | `10 20` |" in text
    assert "| `--section` | `TITLE PATH`, repeatable | – |" in text and "| `--src` | path | required |" in text
    assert main(["--write-reference", str(tmp_path / "cli.md")]) == 0
    assert (tmp_path / "cli.md").read_text() == text and "wrote" in capsys.readouterr().err


@pytest.mark.parametrize("argv, starts", [
    (["train", "--data", "d", "--out", "o", "--steps", "many"], "error: evf-rl train: argument --steps: invalid int"),
    (["plan", "--out", "o", "--task", "fly"], "error: evf-rl plan: argument --task: invalid choice: 'fly'"),
    (["report"], "error: evf-rl report: the following arguments are required: --out"),
    (["fly"], "error: evf-rl: argument COMMAND: invalid choice: 'fly'"),
    ([], "error: evf-rl: the following arguments are required: COMMAND"),
])
def test_a_bad_command_line_gives_exit_2_and_one_error_line(argv, starts, capsys):
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(starts) and not captured.out, captured


def test_bad_input_found_by_the_library_is_one_line_and_verbose_shows_the_traceback(tmp_path, capsys):
    argv = ["report", "--out", str(tmp_path / "r"), "--section", "Gone", str(tmp_path / "gone.md")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: evf-rl report: ") and "gone.md" in err
    with pytest.raises(FileNotFoundError, match="gone.md"):
        main(["--verbose", *argv])


@dataclass(kw_only=True)
class _ReproduceSettings:
    spec: Path
    """the study to reproduce"""
    repeat: int = 1
    """how often"""


def _reproduce(settings: _ReproduceSettings) -> int:
    if settings.repeat < 1:
        raise ValueError(f"repeat must be >= 1, got {settings.repeat}")
    _reproduce.seen.append(settings)
    return 5


@pytest.fixture
def reproduce_entry(monkeypatch):
    module = types.ModuleType("evf_rl_test_reproduce")
    module.ReproduceSettings, module.main = _ReproduceSettings, _reproduce
    monkeypatch.setitem(sys.modules, module.__name__, module)
    _reproduce.seen = []
    monkeypatch.setitem(COMMANDS, "reproduce", Command(help="rerun a study from its spec",
                                                       settings="evf_rl_test_reproduce:ReproduceSettings",
                                                       run="evf_rl_test_reproduce:main"))


def test_a_new_command_is_one_table_entry(reproduce_entry, capsys):
    assert main(["reproduce", "--spec", "s.yaml", "--repeat", "2"]) == 5  # the run function's exit code
    assert _reproduce.seen == [_ReproduceSettings(spec=Path("s.yaml"), repeat=2)]
    assert main(["reproduce", "--spec", "s.yaml", "--repeat", "0"]) == 2
    assert capsys.readouterr().err == "error: evf-rl reproduce: repeat must be >= 1, got 0\n"
    assert main(["reproduce", "--help"]) == 0 and "the study to reproduce" in capsys.readouterr().out
    assert "| `--spec` | path | required | the study to reproduce |" in reference_markdown()


def test_a_command_names_its_settings_and_run_as_module_and_attribute():
    with pytest.raises(ValueError, match="settings: expected 'module:attribute', got 'evf_rl.demo.DemoSettings'"):
        Command(help="x", settings="evf_rl.demo.DemoSettings", run="evf_rl.cli:demo_command")
    with pytest.raises(ValueError, match="run: expected"):
        Command(help="x", settings="evf_rl.demo:DemoSettings", run="evf_rl.cli:")


@pytest.mark.parametrize("settings, function", [
    ("evf_rl.demo:DemoSettings", "evf_rl.demo:run_demo"),
    ("evf_rl.data.kth:PrepareKTHSettings", "evf_rl.data.kth:prepare_kth"),
    ("evf_rl.evaluation.report:ReportSettings", "evf_rl.evaluation.report:write_report"),
])
def test_command_settings_take_their_functions_defaults(settings, function):
    """The command passes every field; a default changed in one place only would change the command."""
    cls = Command(help="", settings=settings, run=function).settings_class()
    parameters = inspect.signature(Command(help="", settings=settings, run=function).run_function()).parameters
    for f in dataclasses.fields(cls):
        given = parameters[f.name].default
        if f.default is dataclasses.MISSING:
            assert given is inspect.Parameter.empty, f.name
        else:
            assert f.default == given or (f.default, given) in {((), ()), (Path("runs/demo"), "runs/demo")}, f.name


def test_the_demos_steps_help_names_its_default():
    from evf_rl.demo import DEMO_STEPS, DemoSettings

    assert str(DEMO_STEPS) in field_docs(DemoSettings)["steps"]


def test_report_sections_are_title_path_pairs_in_order(tmp_path):
    parser = cli.build_parser()
    args = parser.parse_args(["report", "--out", "r", "--section", "A", "a.md", "--section", "B b", "dir"])
    settings = COMMANDS["report"].settings_class()
    from evf_rl.settings import settings_from_arguments

    parsed = settings_from_arguments(settings, args)
    assert parsed.sections == (("A", Path("a.md")), ("B b", Path("dir"))) and parsed.runs == ()


def test_evaluate_leaves_the_adaptation_rule_to_the_runs_unless_given():
    from evf_rl.evaluation.adaptation_rule import EvaluateCommandSettings
    from evf_rl.evaluation.prediction_settings import EvaluateSettings

    names = [f.name for f in dataclasses.fields(EvaluateCommandSettings)]
    assert names == [f.name for f in dataclasses.fields(EvaluateSettings)]  # the same options, in order
    unset = EvaluateCommandSettings(data=Path("d"), out=Path("o"))
    assert (unset.finetune_steps, unset.finetune_lr) == (None, None)
    resolved, warnings = unset.resolved()  # no run: the paper's rule
    assert type(resolved) is EvaluateSettings and warnings == []
    assert resolved == EvaluateSettings(data=Path("d"), out=Path("o"), finetune_steps=50, finetune_lr=5e-4)
    given, _ = EvaluateCommandSettings(data=Path("d"), out=Path("o"), finetune_steps=3).resolved()
    assert (given.finetune_steps, given.finetune_lr) == (3, 5e-4)
    assert unset.finetune_steps is None  # resolving leaves the command's settings as parsed
