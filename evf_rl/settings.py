"""Command-line options derived from a settings dataclass: one source for names, defaults and help.

Each command (``generate``, ``evaluate``, ``plan``) has one settings dataclass. Its fields are the
command's options; :func:`add_arguments_from` turns them into argparse arguments and
:func:`settings_from_arguments` turns the parsed namespace back into the dataclass, so a default or a
help text is written once, on the field:

* the flag is ``--field-name`` (``metadata={"flag": "--other"}`` renames it);
* the help is the string literal written under the field (its attribute docstring);
* ``int`` / ``float`` / ``str`` / ``Path`` fields take one value, ``X | None`` ones too (``None``
  is the default), ``Literal[...]`` fields get ``choices``, ``tuple[X, ...]`` / ``list[X]`` fields
  take one or more values (``nargs="+"``, or ``"*"`` with ``metadata={"nargs": "*"}``), and
  ``bool`` / ``bool | None`` fields get ``--name`` / ``--no-name``;
* a field without a default is a required option; the help shows the others' defaults;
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
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar

__all__ = ["add_arguments_from", "field_docs", "settings_from_arguments"]

T = TypeVar("T")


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
    if tp in (int, float, str, Path):
        return {"type": tp}
    raise TypeError(f"settings field {name!r}: no command-line form for type {tp!r} (set metadata cli=False)")


def add_arguments_from(parser: argparse.ArgumentParser, cls: type) -> argparse.ArgumentParser:
    """Adds one option per field of the dataclass ``cls`` to ``parser`` (module docstring)."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if not f.metadata.get("cli", True):
            continue
        flag = f.metadata.get("flag", "--" + f.name.replace("_", "-"))
        tp, optional = _unwrap_optional(f.metadata.get("cli_type", hints[f.name]))
        kw: dict[str, Any] = {"dest": f.name, "help": docs.get(f.name, "")}
        if f.default is not dataclasses.MISSING:
            kw["default"] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            kw["default"] = f.default_factory()
        else:
            kw["required"] = True
        origin = typing.get_origin(tp)
        if tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif origin in (tuple, list):
            item = typing.get_args(tp)[0]
            kw.update(_scalar(item, f.name), nargs=f.metadata.get("nargs", "+"))
            if isinstance(kw.get("default"), tuple):
                kw["default"] = list(kw["default"])
        else:
            kw.update(_scalar(tp, f.name))
            if optional and "default" not in kw:
                kw["default"] = None
        default = kw.get("default")
        if default not in (None, (), []) and tp is not bool:
            shown = " ".join(map(str, default)) if isinstance(default, (list, tuple)) else default
            kw["help"] = f"{kw['help']} [default: {shown}]".strip()
        if "metavar" in f.metadata:
            kw["metavar"] = f.metadata["metavar"]
        parser.add_argument(flag, **kw)
    return parser


def settings_from_arguments(cls: type[T], namespace: argparse.Namespace) -> T:
    """The dataclass ``cls`` filled from a namespace parsed by :func:`add_arguments_from`."""
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.metadata.get("cli", True) or not hasattr(namespace, f.name):
            continue
        value = getattr(namespace, f.name)
        tp, _ = _unwrap_optional(f.metadata.get("cli_type", hints[f.name]))
        if typing.get_origin(tp) is tuple and value is not None:
            value = tuple(value)
        values[f.name] = value
    return cls(**values)
