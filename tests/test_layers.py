"""The package's layers import one way: no cycle between its modules' packages, at any depth.

Every ``from evf_rl.X ... import`` (at module level or inside a function) is an edge from the
importing unit to ``X`` (a unit is a top-level module or subpackage of ``evf_rl``). The graph must
be acyclic, so each layer can be read, tested and replaced without the ones above it.
"""

from __future__ import annotations

import ast
import collections
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "evf_rl"


def _graph() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = collections.defaultdict(set)
    for f in ROOT.rglob("*.py"):
        unit = f.relative_to(ROOT).with_suffix("").parts[0]
        for node in ast.walk(ast.parse(f.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("evf_rl."):
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names if a.name.startswith("evf_rl.")]
            for name in names:
                target = name.split(".")[1]
                if target != unit:
                    edges[unit].add(target)
    return edges


def _find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 visiting, 2 done
    stack: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in sorted(edges.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state and (found := visit(v)):
                return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(edges):
        if u not in state and (found := visit(u)):
            return found
    return None


def test_no_import_cycles_between_layers():
    cycle = _find_cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_cycles():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": {"c"}}) is None


def test_the_low_layers_stay_low():
    edges = _graph()
    for low in ("utils", "config", "checkpoints"):
        above = {"training", "evaluation", "adaptation", "cli", "demo"} & edges.get(low, set())
        assert not above, f"evf_rl.{low} imports {sorted(above)}"
    assert not {"data", "training", "evaluation"} & edges.get("envs", set()), edges.get("envs")


def test_the_learning_layers_import_without_the_simulator():
    """Models, losses and data load without the simulator: no dm_control, no evf_rl.envs.pushing.

    (torchrl itself imports the ``mujoco`` bindings for its own envs, so that module is not checked.)
    """
    import subprocess
    import sys

    code = ("import sys, evf_rl.modules, evf_rl.objectives, evf_rl.data, evf_rl.training; "
            "print(sorted(m for m in ('dm_control', 'evf_rl.envs.pushing', 'evf_rl.envs.rendering') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_every_function_level_import_of_the_package_says_why():
    """A function-level ``from evf_rl... import`` (a lazy import) carries a comment on the line above its block."""
    missing = []
    for f in sorted(ROOT.rglob("*.py")):
        text = f.read_text()
        lines = text.splitlines()
        for node in ast.walk(ast.parse(text)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            prev_end = None
            for sub in ast.walk(node):
                if isinstance(sub, ast.ImportFrom) and sub.module and sub.module.startswith("evf_rl"):
                    in_block = prev_end is not None and sub.lineno == prev_end + 1
                    if not in_block and not lines[sub.lineno - 2].strip().startswith("#"):
                        missing.append(f"{f.relative_to(ROOT.parent)}:{sub.lineno} (from {sub.module})")
                    prev_end = sub.end_lineno
    assert not missing, "function-level imports without a reason:\n" + "\n".join(missing)


def _body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of a function's body, its docstring not counted (the signature is not body)."""
    body = node.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) and isinstance(
            body[0].value.value, str):
        body = body[1:]
    return 0 if not body else body[-1].end_lineno - body[0].lineno + 1


def test_no_module_over_450_lines_and_no_function_body_over_70():
    """One concept per file, functions in named steps (the architecture's size limits)."""
    long_files = {str(f.relative_to(ROOT)): n for f in ROOT.rglob("*.py") if (n := len(f.read_text().splitlines())) > 450}
    long_functions = {}
    for f in ROOT.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and (n := _body_lines(node)) > 70:
                long_functions[f"{f.relative_to(ROOT)}:{node.name}"] = n
    assert not long_files, f"modules over 450 lines: {long_files}"
    assert not long_functions, f"function bodies over 70 lines (docstring excluded): {long_functions}"


def test_no_module_imports_another_modules_private_names():
    """The package, its recipes, benchmarks and experiments use each module's public names only."""
    offenders = []
    for top in ("evf_rl", "examples", "benchmarks", "experiments"):
        for f in (ROOT.parent / top).rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    parts = node.module.split(".")
                    private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                    private += [node.module] if any(p.startswith("_") and p != "__main__" for p in parts[1:]) else []
                    offenders += [f"{f.relative_to(ROOT.parent)}:{node.lineno}: {name}" for name in private]
    assert not offenders, "private cross-module imports:\n" + "\n".join(offenders)
