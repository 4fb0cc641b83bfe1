"""Loading and checking ``experiments/NAME.yaml``: every key known, every name defined, every option one
the command takes. A spec that loads is one that can run as written.
"""

from __future__ import annotations

import dataclasses

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml

from evf_rl.reproduce.options import SpecError, check_options, parse_command, split_options

__all__ = ["CLAIM_KINDS", "ClaimSpec", "DataSpec", "EvaluationSpec", "RunRef", "Spec", "TrainingSpec", "TwoStage",
           "load_spec", "parse_run"]

_TOP = {"name": str, "question": str, "budget": str, "protocol": str, "imports": list, "data": dict,
        "trainings": dict, "evaluations": dict, "claims": dict}
_TOP_REQUIRED = ("name", "question", "budget")
_DATA = {"options": str, "walkers": bool}
_TRAINING = {"data": str, "options": str, "seeds": list, "steps": int, "init_from": str, "pretrained": list,
             "two_stage": dict}
_TWO_STAGE = {"oracle": str, "options": str}
_EVALUATION = {"command": str, "data": str, "runs": list, "options": str, "script": str, "needs": list}
CLAIM_KINDS: dict[str, dict[str, type]] = {
    "lead": {"evaluations": list, "method": str, "reference": str, "horizon": int},
    "swap": {"evaluations": list, "method": str, "against": str, "horizon": int},
    "share": {"evaluations": list, "method": str, "oracle": str, "reference": str, "horizon": int},
    "ratio": {"evaluation": str, "method": str, "reference": str, "metric": str, "task": str, "split": str},
    "value": {"evaluation": str, "key": str, "unit": str},
}
"""Each claim kind's keys and their types (``ratio``'s ``task``/``split`` and ``value``'s ``unit`` are optional)."""
_CLAIM_OPTIONAL = {"task", "split", "unit"}
_RUN = re.compile(r"^(?P<training>[A-Za-z0-9][A-Za-z0-9_.-]*)-s(?P<seed>\d+)(?P<ema>/ema)?$")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
# options the runner sets itself, per command
_RUNNER_SETS = {"generate": ("--out",), "train": ("--data", "--out", "--seed", "--steps", "--resume", "--init-from"),
                "evaluate": ("--data", "--runs", "--out"), "plan": ("--data", "--runs", "--out"),
                "script": ("--data", "--runs", "--out")}


@dataclass(frozen=True)
class RunRef:
    """A run named in a spec: ``TRAINING-sSEED``, or ``TRAINING-sSEED/ema`` for its averaged weights."""

    training: str
    seed: int
    ema: bool = False

    @property
    def name(self) -> str:
        """The run directory's name, ``TRAINING-sSEED``."""
        return f"{self.training}-s{self.seed}"

    def __str__(self) -> str:
        return self.name + ("/ema" if self.ema else "")


@dataclass(frozen=True)
class DataSpec:
    """A dataset: ``evf-rl generate`` options (without ``--out``)."""

    name: str
    options: tuple[str, ...]


@dataclass(frozen=True)
class TwoStage:
    """A two-stage EVF made from a trained oracle by ``examples/two_stage_evf.py`` (instead of ``evf-rl train``)."""

    oracle: RunRef
    options: tuple[str, ...]


@dataclass(frozen=True)
class TrainingSpec:
    """A training, one run per seed (``runs/NAME-sSEED``)."""

    name: str
    data: str
    options: tuple[str, ...]
    seeds: tuple[int, ...]
    steps: int
    init_from: RunRef | None = None
    pretrained: tuple[int, ...] = ()
    two_stage: TwoStage | None = None
    ema: bool = False
    """Whether the training keeps a weight average (``RUN/ema``), from its options and preset."""


@dataclass(frozen=True)
class EvaluationSpec:
    """An ``evf-rl evaluate`` / ``evf-rl plan`` call or a script, written to ``results/SPEC/NAME``."""

    name: str
    command: Literal["evaluate", "plan", "script"]
    data: str | None
    runs: tuple[RunRef, ...]
    options: tuple[str, ...]
    script: str | None = None
    needs: tuple[RunRef | str, ...] = ()
    """Runs and evaluations (by name) this one needs besides its ``runs``."""


@dataclass(frozen=True)
class ClaimSpec:
    """A number the README may quote: its kind (``lead``, ``swap``, ``share``, ``ratio``, ``value``) and inputs."""

    name: str
    what: str
    kind: str
    params: dict[str, Any]

    @property
    def evaluations(self) -> tuple[str, ...]:
        """The evaluations it is computed from."""
        return tuple(self.params["evaluations"]) if "evaluations" in self.params else (self.params["evaluation"],)


@dataclass(frozen=True)
class Spec:
    """A loaded spec. ``data`` and ``trainings`` hold its own and its imports' (by name); ``own_data`` and
    ``own_trainings`` say which are its own."""

    name: str
    path: Path
    question: str
    budget: str
    protocol: str | None
    imports: tuple[str, ...]
    data: dict[str, DataSpec]
    trainings: dict[str, TrainingSpec]
    evaluations: dict[str, EvaluationSpec]
    claims: dict[str, ClaimSpec]
    own_data: tuple[str, ...] = ()
    own_trainings: tuple[str, ...] = ()


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key written twice in one mapping (plain YAML keeps the last)."""


def _unique_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    keys = [loader.construct_object(k, deep=deep) for k, _ in node.value]
    twice = sorted({str(k) for k in keys if keys.count(k) > 1})
    if twice:
        raise yaml.constructor.ConstructorError(None, None, f"key {twice[0]!r} written twice", node.start_mark)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _unique_mapping)


def parse_run(text: Any, where: str) -> RunRef:
    """``"savp-s0"`` / ``"savp-s0/ema"`` as a :class:`RunRef`.

    Raises:
        SpecError: not of the form ``TRAINING-sSEED[/ema]``, naming ``where``.

    Examples:
        >>> parse_run("oracle-constant-s0/ema", "runs")
        RunRef(training='oracle-constant', seed=0, ema=True)
    """
    match = _RUN.match(text) if isinstance(text, str) else None
    if match is None:
        raise SpecError(f"{where}: expected a run TRAINING-sSEED or TRAINING-sSEED/ema, got {text!r}")
    return RunRef(match["training"], int(match["seed"]), bool(match["ema"]))


def _mapping(value: Any, schema: dict[str, type], where: str, required: tuple[str, ...] = ()) -> dict[str, Any]:
    """``value`` checked as a mapping with ``schema``'s keys and types."""
    if not isinstance(value, dict):
        raise SpecError(f"{where}: expected a mapping, got {type(value).__name__} {value!r}")
    unknown = sorted(set(value) - set(schema))
    if unknown:
        raise SpecError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(schema)})")
    for key in required:
        if key not in value:
            raise SpecError(f"{where}: missing key {key!r}")
    for key, typ in schema.items():
        v = value.get(key)
        if key in value and (not isinstance(v, typ) or (typ is int and isinstance(v, bool))):
            raise SpecError(f"{where}.{key}: expected {typ.__name__}, got {type(v).__name__} {v!r}")
    return value


def _names(value: dict[str, Any], where: str) -> None:
    for name in value:
        if not isinstance(name, str) or not _NAME.match(name):
            raise SpecError(f"{where}: bad name {name!r} (letters, digits, '-', '_', '.')")


def _int_list(value: list, where: str) -> tuple[int, ...]:
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value):
        raise SpecError(f"{where}: expected a list of seeds (integers >= 0), got {value!r}")
    if len(set(value)) != len(value):
        raise SpecError(f"{where}: a seed is listed twice in {value!r}")
    return tuple(value)


def _str_list(value: list, where: str) -> tuple[str, ...]:
    if not all(isinstance(v, str) for v in value):
        raise SpecError(f"{where}: expected a list of names, got {value!r}")
    return tuple(value)


def _data(name: str, raw: Any, where: str) -> DataSpec:
    d = _mapping(raw, _DATA, where)
    options = split_options(d.get("options"), where)
    check_options(options, forbidden=_RUNNER_SETS["generate"], where=where)
    settings = parse_command("generate", ["--out", f"data/{name}", *options], where=where)
    if d.get("walkers") and settings.catalogue != "walkers":
        raise SpecError(f"{where}: walkers: true needs --catalogue walkers in its options, got {d.get('options')!r}")
    return DataSpec(name, options)


def _training(name: str, raw: Any, where: str) -> TrainingSpec:
    t = _mapping(raw, _TRAINING, where, required=("data", "seeds", "steps"))
    seeds = _int_list(t["seeds"], f"{where}.seeds")
    if not seeds:
        raise SpecError(f"{where}.seeds: expected at least one seed")
    if t["steps"] < 1:
        raise SpecError(f"{where}.steps: expected a positive number of steps, got {t['steps']}")
    pretrained = _int_list(t.get("pretrained", []), f"{where}.pretrained")
    stray = sorted(set(pretrained) - set(seeds))
    if stray:
        raise SpecError(f"{where}.pretrained: seed {stray[0]} is not in seeds {list(seeds)}")
    options = split_options(t.get("options"), where)
    init_from = parse_run(t["init_from"], f"{where}.init_from") if "init_from" in t else None
    two_stage, ema = None, False
    if "two_stage" in t:
        ts = _mapping(t["two_stage"], _TWO_STAGE, f"{where}.two_stage", required=("oracle",))
        if options or init_from is not None:
            raise SpecError(f"{where}: a two_stage training takes no options or init_from (its options go "
                            f"under two_stage.options)")
        two_stage = TwoStage(parse_run(ts["oracle"], f"{where}.two_stage.oracle"),
                             split_options(ts.get("options"), f"{where}.two_stage"))
        check_options(two_stage.options, forbidden=("--oracle-run", "--data", "--out", "--seed", "--steps"),
                      where=f"{where}.two_stage")
    else:
        check_options(options, forbidden=_RUNNER_SETS["train"], where=where)
        settings = parse_command("train", ["--data", f"data/{t['data']}", "--out", f"runs/{name}-s0", *options],
                                 where=where)
        try:
            ema = settings.to_config().optim.ema_decay > 0
        except ValueError as err:
            raise SpecError(f"{where}: options {t.get('options')!r}: {err}") from None
    return TrainingSpec(name, t["data"], options, seeds, t["steps"], init_from, pretrained, two_stage, ema)


def _evaluation(name: str, raw: Any, where: str) -> EvaluationSpec:
    e = _mapping(raw, _EVALUATION, where)
    command = e.get("command", "evaluate")
    if command not in ("evaluate", "plan", "script"):
        raise SpecError(f"{where}.command: expected evaluate, plan or script, got {command!r}")
    if (command == "script") != ("script" in e):
        raise SpecError(f"{where}: the script key goes with command: script, and command: script needs it")
    if command == "evaluate" and "data" not in e:
        raise SpecError(f"{where}: missing key 'data'")
    runs = tuple(parse_run(r, f"{where}.runs") for r in _str_list(e.get("runs", []), f"{where}.runs"))
    needs = tuple(parse_run(n, f"{where}.needs") if _RUN.match(n) else n
                  for n in _str_list(e.get("needs", []), f"{where}.needs"))
    options = split_options(e.get("options"), where)
    check_options(options, forbidden=_RUNNER_SETS[command], where=where)
    if command in ("evaluate", "plan"):
        data = ["--data", f"data/{e['data']}"] if "data" in e else []
        parse_command(command, [*data, "--out", f"results/{name}", *options], where=where)
    return EvaluationSpec(name, command, e.get("data"), runs, options, e.get("script"), needs)


def _claim(name: str, raw: Any, where: str) -> ClaimSpec:
    if not isinstance(raw, dict):
        raise SpecError(f"{where}: expected a mapping, got {type(raw).__name__} {raw!r}")
    kinds = [k for k in raw if k in CLAIM_KINDS]
    unknown = sorted(set(raw) - set(CLAIM_KINDS) - {"what"})
    if unknown:
        raise SpecError(f"{where}: unknown key {unknown[0]!r} (known: what, {', '.join(CLAIM_KINDS)})")
    if "what" not in raw or not isinstance(raw["what"], str):
        raise SpecError(f"{where}: missing key 'what' (one line saying what the number is)")
    if len(kinds) != 1:
        raise SpecError(f"{where}: expected one kind among {', '.join(CLAIM_KINDS)}, got {kinds or 'none'}")
    kind = kinds[0]
    schema = CLAIM_KINDS[kind]
    required = tuple(k for k in schema if k not in _CLAIM_OPTIONAL)
    params = _mapping(raw[kind], schema, f"{where}.{kind}", required=required)
    if "evaluations" in params:
        _str_list(params["evaluations"], f"{where}.{kind}.evaluations")
        if not params["evaluations"]:
            raise SpecError(f"{where}.{kind}.evaluations: expected at least one evaluation")
    if kind == "swap" and params["against"] not in ("twin", "random"):
        raise SpecError(f"{where}.swap.against: expected twin or random, got {params['against']!r}")
    if kind == "ratio" and params["metric"] not in ("final_error_mm", "mean_error_mm"):
        raise SpecError(f"{where}.ratio.metric: expected final_error_mm or mean_error_mm, got {params['metric']!r}")
    return ClaimSpec(name, raw["what"], kind, dict(params))


def _read(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec") from None
    try:
        raw = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a safe loader that refuses repeated keys
    except yaml.YAMLError as err:
        raise SpecError(f"{path}: bad YAML: {err}") from None
    if not isinstance(raw, dict):
        raise SpecError(f"{path}: expected a mapping with the keys {', '.join(_TOP)}, got {type(raw).__name__}")
    return _mapping(raw, _TOP, str(path), required=_TOP_REQUIRED)


def _merge(scope: dict[str, Any], origin: dict[str, str], items: dict[str, Any], source: str, what: str) -> None:
    """Adds ``items`` (defined in ``source``) to ``scope``; one name defined twice must be defined alike,
    except that a training may add seeds (a replication spec trains seed 1 of an imported training)."""
    for name, item in items.items():
        if name in scope and scope[name] != item:
            known = scope[name]
            if not (isinstance(item, TrainingSpec) and _same_but_seeds(known, item)):
                raise SpecError(f"{source}: {what} {name!r} differs from its definition in {origin[name]}")
            item = dataclasses.replace(known, seeds=tuple(sorted({*known.seeds, *item.seeds})),
                                       pretrained=tuple(sorted({*known.pretrained, *item.pretrained})))
            scope[name] = item
        scope.setdefault(name, item)
        origin.setdefault(name, source)


def _same_but_seeds(a: TrainingSpec, b: TrainingSpec) -> bool:
    """Whether two definitions of a training differ at most in their seeds and shipped seeds."""
    return dataclasses.replace(a, seeds=(), pretrained=()) == dataclasses.replace(b, seeds=(), pretrained=())


def _check_run(ref: RunRef, trainings: dict[str, TrainingSpec], where: str) -> None:
    t = trainings.get(ref.training)
    if t is None:
        raise SpecError(f"{where}: run {ref}: no training {ref.training!r} in the spec or its imports "
                        f"(trainings: {', '.join(trainings) or 'none'})")
    if ref.seed not in t.seeds:
        raise SpecError(f"{where}: run {ref}: seed {ref.seed} is not in {t.name}'s seeds {list(t.seeds)}")
    if ref.ema and not t.ema:
        raise SpecError(f"{where}: run {ref}: training {t.name} keeps no weight average (add --ema-decay to its "
                        f"options, or name the run without /ema)")


def _check_references(spec: Spec) -> None:
    """Every data, training, run and evaluation a spec names exists; trainings do not start from each other
    in a cycle."""
    where = str(spec.path)
    for t in spec.trainings.values():
        if t.data not in spec.data:
            raise SpecError(f"{where}: trainings.{t.name}.data: no data {t.data!r} in the spec or its imports "
                            f"(data: {', '.join(spec.data) or 'none'})")
        for ref in filter(None, (t.init_from, t.two_stage and t.two_stage.oracle)):
            _check_run(ref, spec.trainings, f"{where}: trainings.{t.name}")
    for e in spec.evaluations.values():
        if e.data is not None and e.data not in spec.data:
            raise SpecError(f"{where}: evaluations.{e.name}.data: no data {e.data!r} in the spec or its imports "
                            f"(data: {', '.join(spec.data) or 'none'})")
        for ref in e.runs:
            _check_run(ref, spec.trainings, f"{where}: evaluations.{e.name}.runs")
        for need in e.needs:
            if isinstance(need, RunRef):
                _check_run(need, spec.trainings, f"{where}: evaluations.{e.name}.needs")
            elif need not in spec.evaluations or need == e.name:
                raise SpecError(f"{where}: evaluations.{e.name}.needs: {need!r} is neither a run nor another "
                                f"evaluation of the spec (evaluations: {', '.join(spec.evaluations)})")
    for c in spec.claims.values():
        for name in c.evaluations:
            if name not in spec.evaluations:
                raise SpecError(f"{where}: claims.{c.name}: no evaluation {name!r} in the spec (evaluations: "
                                f"{', '.join(spec.evaluations) or 'none'})")
    _refuse_cycles(spec)


def _refuse_cycles(spec: Spec) -> None:
    """Trainings that start from each other's runs, or evaluations that need each other, in a cycle."""
    def starts_from(t: TrainingSpec) -> list[str]:
        return [r.training for r in filter(None, (t.init_from, t.two_stage and t.two_stage.oracle))]

    graphs = {"trainings": {n: starts_from(t) for n, t in spec.trainings.items()},
              "evaluations": {n: [x for x in e.needs if isinstance(x, str)] for n, e in spec.evaluations.items()}}
    for what, graph in graphs.items():
        state: dict[str, int] = {}

        def visit(node: str, path: list[str]) -> None:
            if state.get(node) == 1:
                raise SpecError(f"{spec.path}: {what} in a cycle: {' -> '.join(path[path.index(node):] + [node])}")
            if state.get(node) == 2:
                return
            state[node] = 1
            for nxt in graph.get(node, ()):
                visit(nxt, path + [node])
            state[node] = 2

        for node in graph:
            visit(node, [])


def load_spec(path: str | Path, *, _importing: tuple[str, ...] = ()) -> Spec:
    """Reads and checks a spec (the keys and forms of ``docs/experiments.md``) and the specs it imports,
    found beside it as ``NAME.yaml``.

    Args:
        path: ``experiments/NAME.yaml``.

    Returns:
        The :class:`Spec`; its ``data`` and ``trainings`` include those of its imports.

    Raises:
        SpecError: bad YAML, an unknown or missing key, a value of the wrong type, a name that differs from
            the file's, a data/training/run/evaluation name defined nowhere, a seed not in its training's
            seeds, an option its command does not take (or one the runner sets), or an import cycle; the
            message names the file and the key.
    """
    path = Path(path)
    raw = _read(path)
    where = str(path)
    if raw["name"] != path.stem:
        raise SpecError(f"{where}: name {raw['name']!r} differs from the file's name {path.stem!r}")
    imports = _str_list(raw.get("imports", []), f"{where}: imports")
    sections = {key: raw.get(key) or {} for key in ("data", "trainings", "evaluations", "claims")}
    for key, value in sections.items():
        _names(value, f"{where}: {key}")
    own_data = {n: _data(n, v, f"{where}: data.{n}") for n, v in sections["data"].items()}
    own_trainings = {n: _training(n, v, f"{where}: trainings.{n}") for n, v in sections["trainings"].items()}
    data: dict[str, DataSpec] = {}
    trainings: dict[str, TrainingSpec] = {}
    origin_d: dict[str, str] = {}
    origin_t: dict[str, str] = {}
    for name in imports:
        if name in _importing or name == raw["name"]:
            raise SpecError(f"{where}: imports: {name!r} imports this spec back ({' -> '.join(_importing + (name,))})")
        other = load_spec(path.parent / f"{name}.yaml", _importing=_importing + (raw["name"],))
        _merge(data, origin_d, other.data, str(other.path), "data")
        _merge(trainings, origin_t, other.trainings, str(other.path), "training")
    _merge(data, origin_d, own_data, where, "data")
    _merge(trainings, origin_t, own_trainings, where, "training")
    spec = Spec(
        name=raw["name"], path=path, question=raw["question"], budget=raw["budget"], protocol=raw.get("protocol"),
        imports=imports, data=data, trainings=trainings,
        evaluations={n: _evaluation(n, v, f"{where}: evaluations.{n}") for n, v in sections["evaluations"].items()},
        claims={n: _claim(n, v, f"{where}: claims.{n}") for n, v in sections["claims"].items()},
        own_data=tuple(own_data), own_trainings=tuple(own_trainings),
    )
    _check_references(spec)
    return spec
