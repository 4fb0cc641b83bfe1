"""``evf-rl`` console entry point: ``generate`` · ``prepare-kth`` · ``train`` · ``evaluate`` · ``plan`` · ``report`` · ``demo``.

Each sub-command parses its arguments here and hands keyword arguments to library functions; nothing
below this file reads configuration. Heavy imports (MuJoCo, torch models) happen inside the command.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]


def _add_generate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="simulate pushes and write the episodic dataset (one shard per object)")
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.data.generate import add_arguments

    add_arguments(p)
    p.set_defaults(func=_cmd_generate)


def _cmd_generate(args: argparse.Namespace) -> int:
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.data.generate import main as generate_main

    manifest = generate_main(args)
    shards = manifest["shards"].values()
    frames = sum(e["num_frames"] for e in shards)
    size = sum(e["bytes"] for e in shards)
    print(f"{args.out}: {len(manifest['shards'])} objects, {frames} frames, {size / 1e6:.1f} MB")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train an EVF or SAVP world model with the set-level ELBO")
    # light: config and settings import no torch, so `evf-rl --help` still starts at once
    from evf_rl.settings import add_arguments_from
    from evf_rl.train_settings import TrainSettings

    add_arguments_from(p, TrainSettings)
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.plots import preview_gif
    from evf_rl.settings import settings_from_arguments
    from evf_rl.train_settings import TrainSettings
    from evf_rl.training import NonFiniteLossError, train

    settings = settings_from_arguments(TrainSettings, args)
    try:
        cfg = settings.to_config()
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        result = train(cfg, data=settings.data, out=settings.out, resume=settings.resume, steps=settings.steps,
                       init_from=settings.init_from, preview_writer=preview_gif,
                       progress=settings.progress)
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    except (FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    metrics = ", ".join(f"{k}={v:.4g}" for k, v in sorted(result.final_metrics.items()))
    print(f"trained {cfg.model.kind} ({cfg.preset}) for {result.steps} steps in {result.wall_time_s:.1f}s "
          f"({result.sequences_per_s:.2f} seq/s): {metrics}")
    print(f"checkpoint: {result.checkpoint}")
    if cfg.meta.algorithm != "none":
        print(f"inner rule (also the test-time adaptation, read by evf-rl evaluate): {cfg.meta.inner_optimizer}, "
              f"{cfg.meta.inner_steps} steps at lr {cfg.meta.inner_lr:g}")
    return 0


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="video-prediction evaluation of trained runs and baselines")
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.prediction import add_arguments

    add_arguments(p)
    # SAVP-MAML runs are adapted with the inner rule they were meta-trained with (read from their
    # checkpoints, see _resolve_adaptation_rule); unset flags mean "that rule, else 50 steps at 5e-4".
    p.set_defaults(func=_cmd_evaluate, finetune_steps=None, finetune_lr=None)


_PAPER_FINETUNE = {"steps": 50, "lr": 5e-4}  # SAVP-F: 5 support videos, 50 Adam steps at 5e-4


def _resolve_adaptation_rule(args: argparse.Namespace) -> list[str]:
    """Set ``args.finetune_steps`` / ``args.finetune_lr`` so SAVP-MAML runs adapt as they were meta-trained.

    A SAVP-MAML run's inner loop is :func:`evf_rl.adaptation.finetune`'s rule; its steps and lr are
    read from the run's checkpoint (:func:`evf_rl.adaptation.maml.finetune_rule`). Flags left unset
    take that rule (SAVP-F runs, which share the flags, then need the same rule or a separate call),
    else the paper's 50 steps at 5e-4. Explicit flags are kept.

    Returns:
        Warnings to print (an explicit flag or an old SGD-meta-trained run that breaks the match).

    Raises:
        ValueError: SAVP-MAML runs with different rules, or a SAVP-MAML rule that differs from the
            paper's while plain SAVP runs (SAVP-F) are evaluated in the same call.
    """
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.adaptation.maml import finetune_rule
    from evf_rl.training import load_checkpoint

    warnings: list[str] = []
    rules: dict[str, dict] = {}
    plain_savp = []
    for run in getattr(args, "runs", None) or []:
        state = load_checkpoint(run, map_location="cpu")
        meta = (state.get("config") or {}).get("meta") or {}
        if meta.get("algorithm", "none") in ("maml", "fomaml"):
            rule = finetune_rule(meta)
            if rule is None:
                warnings.append(f"{run}: meta-trained with an SGD inner loop ({meta.get('inner_steps')} steps at lr "
                                f"{meta.get('inner_lr')}); evaluation adapts with Adam, so its SAVP-MAML is not "
                                f"adapted as it was meta-trained (re-train it)")
            else:
                rules[str(run)] = rule
        elif state.get("model_hparams", {}).get("kind") == "savp":
            plain_savp.append(str(run))
    explicit = {"steps": args.finetune_steps, "lr": args.finetune_lr}
    distinct = {(r["steps"], r["lr"]) for r in rules.values()}
    if len(distinct) > 1 and None in explicit.values():
        raise ValueError(f"SAVP-MAML runs meta-trained with different inner rules {rules}: evaluate them separately "
                         f"(or pass --finetune-steps and --finetune-lr)")
    resolved = dict(_PAPER_FINETUNE)
    if distinct:
        steps, lr = next(iter(distinct))
        resolved = {"steps": steps, "lr": lr}
        if plain_savp and resolved != _PAPER_FINETUNE and None in explicit.values():
            raise ValueError(
                f"SAVP-MAML runs {sorted(rules)} adapt with {steps} Adam steps at lr {lr:g} (their inner rule), while "
                f"SAVP-F ({', '.join(plain_savp)}) uses the paper's {_PAPER_FINETUNE['steps']} at "
                f"{_PAPER_FINETUNE['lr']:g}: evaluate them in separate calls (or pass both flags)"
            )
    for name, value in explicit.items():
        if value is None:
            value = resolved[name]
        setattr(args, f"finetune_{name}", value)
    final = {"steps": args.finetune_steps, "lr": args.finetune_lr}
    for run, rule in rules.items():
        if rule != final:
            warnings.append(f"{run}: meta-trained with {rule['steps']} Adam steps at lr {rule['lr']:g}, but adapted "
                            f"with {final['steps']} at {final['lr']:g} (--finetune-steps/--finetune-lr)")
    return warnings


def _cmd_evaluate(args: argparse.Namespace) -> int:
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.prediction import main as evaluate_main

    try:
        warnings = _resolve_adaptation_rule(args)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for line in warnings:
        print(f"warning: {line}", file=sys.stderr)
    results = evaluate_main(args)
    print((Path(args.out) / "results.md").read_text())
    print(f"wrote {args.out} in {results['wall_time_s']:.1f}s")
    return 0


def _add_plan(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="visual MPC: re-positioning / trajectory tracking with CEM")
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.control import add_arguments

    add_arguments(p)
    p.set_defaults(func=_cmd_plan)


def _cmd_plan(args: argparse.Namespace) -> int:
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.control import main as plan_main

    results = plan_main(args)
    print((Path(args.out) / "results.md").read_text())
    print(f"wrote {args.out}: {', '.join(sorted(results.get('summary', {})))}")
    return 0


def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="gather training runs and result files into one results/README.md")
    p.add_argument("--out", required=True, type=Path, help="results directory (README.md is written there)")
    p.add_argument("--runs", nargs="*", default=[], type=Path, help="training run directories for the run table")
    p.add_argument("--section", nargs=2, action="append", default=[], metavar=("TITLE", "PATH"),
                   help="a section: a Markdown/text file, or a directory with results.md (repeatable)")
    p.add_argument("--command", default=None, help="the command that regenerates the directory")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.evaluation.report import write_report

    try:
        index = write_report(args.out, runs=args.runs, sections=[tuple(s) for s in args.section],
                             command=args.command)
    except FileNotFoundError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {index}")
    return 0


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job on a small default: generate → train → evaluate → plan")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output directory")
    p.add_argument("--objects", type=int, default=10, help="objects in the demo dataset")
    p.add_argument("--pushes-per-object", type=int, default=20, help="pushes per object")
    p.add_argument("--steps", type=int, default=None, help="training steps per model (default: the demo's)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.demo import run_demo

    summary = run_demo(out=args.out, objects=args.objects, pushes_per_object=args.pushes_per_object,
                       steps=args.steps, seed=args.seed)
    print(json.dumps(summary, indent=2))
    return 0


def _add_prepare_kth(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("prepare-kth", help="convert a local copy of KTH Action into the shard format (action-free)")
    p.add_argument("--src", required=True, type=Path,
                   help="the KTH folder: <action>/personNN_<action>_dK_uncomp.avi (or flat), optional 00sequences.txt")
    p.add_argument("--out", required=True, type=Path, help="dataset directory (created; rerun to resume)")
    p.add_argument("--image-size", type=int, default=64, help="frame size (centre-cropped square, area-resized)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_cmd_prepare_kth)


def _cmd_prepare_kth(args: argparse.Namespace) -> int:
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.data.kth import prepare_kth

    manifest = prepare_kth(args.src, args.out, image_size=args.image_size, progress=not args.no_progress)
    splits = [g["split"] for g in manifest["groups"].values()]
    frames = sum(e["num_frames"] for e in manifest["shards"].values())
    print(f"{args.out}: {len(splits)} (person, action) groups ({splits.count('seen')} train, "
          f"{splits.count('unseen')} test), {frames} frames")
    return 0


_COMMANDS = {
    "generate": _add_generate,
    "prepare-kth": _add_prepare_kth,
    "train": _add_train,
    "evaluate": _add_evaluate,
    "plan": _add_plan,
    "report": _add_report,
    "demo": _add_demo,
}


def build_parser() -> argparse.ArgumentParser:
    """The full ``evf-rl`` argument parser."""
    parser = argparse.ArgumentParser(prog="evf-rl", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in _COMMANDS.values():
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``evf-rl``; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    # lazy: each command loads only what it uses, so `evf-rl --help` starts at once
    from evf_rl.data.shards import ShardError

    try:
        return int(args.func(args) or 0)
    except (ValueError, KeyError, FileNotFoundError, FileExistsError, ShardError) as err:
        # bad input: one line naming what was wrong, not a traceback (--verbose shows it)
        if args.verbose:
            raise
        print(f"error: evf-rl {args.command}: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
