"""Command-line options derived from a settings dataclass: one source for names, defaults and help.

Each ``evf-rl`` command has one settings dataclass. Its fields are the command's options;
:func:`add_arguments_from` turns them into argparse arguments, :func:`settings_from_arguments` turns
the parsed namespace back into the dataclass and :func:`options_markdown` writes them as the table of
the command-line reference, so a default or a help text is written once, on the field:

* the flag is ``--field-name`` (``metadata={"flag": "--other"}`` renames it);
* the help is the string literal written under the field (its attribute docstring);
* ``int`` / ``float`` / ``str`` / ``Path`` fields take one value, ``X | None`` ones too (``None``
  is the default), ``Literal[...]`` fields get ``choices``, ``tuple[X, ...]`` / ``list[X]`` fields
  take one or more values (``nargs="+"``, or ``"*"`` with ``metadata={"nargs": "*"}``),
  ``tuple[tuple[X, Y], ...]`` fields are a repeatable option of two values each (``--section TITLE
  PATH``, ``metadata={"metavar": ("TITLE", "PATH")}`` names them) and ``bool`` / ``bool | None``
  fields get ``--name`` / ``--no-name``;
* a field without a default is a required option; the help shows the others' defaults;
* ``metadata={"positional": True}`` makes a field without a default a positional argument;
* ``metadata={"cli": False}`` keeps a field out of the command line (e.g. a callable), and
  ``metadata={"cli_type": int}`` gives a field of a wider type (e.g. ``int | tuple[int, ...]``) the
  command-line form of a narrower one.

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass(kw_only=True)
    ... class Greet:
    ...     name: str
    ...     '''who to greet'''
    ...     times: int = 1
    ...     '''how often'''
    >>> import argparse
    >>> p = add_arguments_from(argparse.ArgumentParser(), Greet)
    >>> settings_from_arguments(Greet, p.parse_args(["--name", "Ada", "--times", "2"]))
    Greet(name='Ada', times=2)
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import re
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar

__all__ = ["add_arguments_from", "field_docs", "options_markdown", "settings_from_arguments"]

T = TypeVar("T")

_SCALARS = {int: "int", float: "float", str: "str", Path: "path"}


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field: the string literal written under it}`` for ``cls`` and its dataclass bases."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # no source (e.g. defined in a REPL): no help texts
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, nxt in zip(body, body[1:]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0], True
    return tp, False


def _scalar(tp: Any, name: str) -> dict[str, Any]:
    """argparse ``type`` / ``choices`` for one value of type ``tp``."""
    if typing.get_origin(tp) is Literal:
        values = typing.get_args(tp)
        return {"type": type(values[0]), "choices": values}
    if tp in _SCALARS:
        return {"type": tp}
    raise TypeError(f"settings field {name!r}: no command-line form for type {tp!r} (set metadata cli=False)")


def _group(tp: Any) -> tuple[Any, ...] | None:
    """The item types of a fixed-length ``tuple[X, Y]`` (one group of a repeatable option), else None."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple and args and Ellipsis not in args:
        return args
    return None


def _cli_type(f: dataclasses.Field, hints: dict[str, Any]) -> tuple[Any, bool]:
    return _unwrap_optional(f.metadata.get("cli_type", hints[f.name]))


def _sequence_form(f: dataclasses.Field, tp: Any, kw: dict[str, Any]) -> None:
    """``kw`` for a ``tuple[...]`` / ``list[...]`` field: several values, or a repeatable group of values."""
    item = typing.get_args(tp)[0]
    group = _group(item)
    if group is None:
        kw.update(_scalar(item, f.name), nargs=f.metadata.get("nargs", "+"))
    else:
        if not all(t in _SCALARS for t in group):
            raise TypeError(f"settings field {f.name!r}: a repeated group takes int / float / str / Path values, "
                            f"got {item!r}")
        types_ = set(group)
        # one argparse type converts every value of a group; mixed groups are converted per item later
        kw.update(action="append", nargs=len(group), type=types_.pop() if len(types_) == 1 else str)
    if isinstance(kw.get("default"), tuple):
        kw["default"] = list(kw["default"])


def _argument(f: dataclasses.Field, hints: dict[str, Any], docs: dict[str, str]) -> tuple[str, dict[str, Any]]:
    """``(flag, add_argument keywords)`` of one field; the help has no ``[default: ...]`` yet."""
    tp, optional = _cli_type(f, hints)
    if f.metadata.get("positional"):  # a required argument without a flag (e.g. the spec of `reproduce`)
        return f.name, {"help": docs.get(f.name, ""), "metavar": f.name.upper(), **_scalar(tp, f.name)}
    flag = f.metadata.get("flag", "--" + f.name.replace("_", "-"))
    kw: dict[str, Any] = {"dest": f.name, "help": docs.get(f.name, "")}
    if f.default is not dataclasses.MISSING:
        kw["default"] = f.default
    elif f.default_factory is not dataclasses.MISSING:
        kw["default"] = f.default_factory()
    else:
        kw["required"] = True
    if tp is bool:
        kw["action"] = argparse.BooleanOptionalAction
    elif typing.get_origin(tp) in (tuple, list):
        _sequence_form(f, tp, kw)
    else:
        kw.update(_scalar(tp, f.name))
        if optional and "default" not in kw:
            kw["default"] = None
    if "metavar" in f.metadata:
        kw["metavar"] = f.metadata["metavar"]
    return flag, kw


def _arguments(cls: type) -> list[tuple[str, dict[str, Any]]]:
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    return [_argument(f, hints, docs) for f in dataclasses.fields(cls) if f.metadata.get("cli", True)]


def _shown(value: Any) -> str:
    """A default as it is typed on the command line (``10 20`` for a sequence)."""
    if isinstance(value, (list, tuple)):
        return " ".join(_shown(v) for v in value)
    return str(value)


def add_arguments_from(parser: argparse.ArgumentParser, cls: type) -> argparse.ArgumentParser:
    """Adds one option per field of the dataclass ``cls`` to ``parser`` (module docstring)."""
    for flag, kw in _arguments(cls):
        kw["help"] = kw["help"].replace("%", "%%")  # argparse formats help texts with %
        default = kw.get("default")
        if default not in (None, (), []) and kw.get("action") is not argparse.BooleanOptionalAction:
            kw["help"] = f"{kw['help']} [default: {_shown(default)}]".strip()
        parser.add_argument(flag, **kw)
    return parser


def _converted(tp: Any, value: Any) -> Any:
    """A parsed value as the field's type: tuples for ``tuple[...]``, each group's items typed."""
    origin = typing.get_origin(tp)
    if value is None or origin not in (tuple, list):
        return value
    group = _group(typing.get_args(tp)[0])
    if group is not None:
        value = [tuple(t(v) for t, v in zip(group, items)) for items in value]
    return tuple(value) if origin is tuple else list(value)


def settings_from_arguments(cls: type[T], namespace: argparse.Namespace) -> T:
    """The dataclass ``cls`` filled from a namespace parsed by :func:`add_arguments_from`."""
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.metadata.get("cli", True) or not hasattr(namespace, f.name):
            continue
        values[f.name] = _converted(_cli_type(f, hints)[0], getattr(namespace, f.name))
    return cls(**values)


# ----------------------------------------------------------------------------- the reference
def _markdown(text: str) -> str:
    """``text`` safe in a Markdown table cell: pipes escaped, and ``<`` / ``*`` outside code spans."""
    parts = re.split(r"(`+[^`]*`+)", text)
    for i in range(0, len(parts), 2):  # the even parts are outside code spans
        parts[i] = parts[i].replace("<", "&lt;").replace("*", r"\*")
    return "".join(parts).replace("|", r"\|")


def _value_form(kw: dict[str, Any]) -> str:
    """The option's values in words: ``int``, ``one of `a`, `b```, ``one or more path`` ..."""
    if kw.get("action") is argparse.BooleanOptionalAction:
        return "switch"
    if kw.get("action") == "append":
        metavar = kw.get("metavar") or ("VALUE",) * kw["nargs"]
        return f"`{' '.join(metavar)}`, repeatable"
    many = {"+": "one or more", "*": "zero or more"}.get(kw.get("nargs"))
    if "choices" in kw:
        choices = ", ".join(f"`{c}`" for c in kw["choices"])
        return f"{many} of {choices}" if many else f"one of {choices}"
    return f"{_SCALARS[kw['type']]} ({many})" if many else _SCALARS[kw["type"]]


def _default_form(kw: dict[str, Any]) -> str:
    if kw.get("required"):
        return "required"
    default = kw.get("default")
    if default in (None, (), []):
        return "–"
    if isinstance(default, bool):
        return "on" if default else "off"
    return f"`{_shown(default)}`"


def options_markdown(cls: type) -> str:
    """The options of the settings dataclass ``cls`` as a Markdown table (flag, values, default, help).

    Every row is derived as :func:`add_arguments_from` derives the option, so the table is what the
    command line takes.

    Args:
        cls: a settings dataclass (module docstring).

    Returns:
        The table, one row per option, without a trailing newline.
    """
    rows = ["| Option | Value | Default | Description |", "|---|---|---|---|"]
    for flag, kw in _arguments(cls):
        flags = f"`{kw.get('metavar', flag)}`" if not flag.startswith("-") else f"`{flag}`"  # positional: SPEC
        if kw.get("action") is argparse.BooleanOptionalAction:
            flags += f", `--no-{flag[2:]}`"
        rows.append(f"| {flags} | {_markdown(_value_form(kw))} | {_markdown(_default_form(kw))} "
                    f"| {_markdown(kw['help'])} |")
    return "\n".join(rows)
