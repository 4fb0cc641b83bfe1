"""``evf-rl`` console entry point: ``generate`` · ``train`` · ``evaluate`` · ``plan`` · ``demo``.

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
    from evf_rl.data.generate import add_arguments

    add_arguments(p)
    p.set_defaults(func=_cmd_generate)


def _cmd_generate(args: argparse.Namespace) -> int:
    from evf_rl.data.generate import main as generate_main

    manifest = generate_main(args)
    shards = manifest["shards"].values()
    frames = sum(e["num_frames"] for e in shards)
    size = sum(e["bytes"] for e in shards)
    print(f"{args.out}: {len(manifest['shards'])} objects, {frames} frames, {size / 1e6:.1f} MB")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train an EVF or SAVP world model with the set-level ELBO")
    p.add_argument("--data", required=True, type=Path, help="dataset directory (evf-rl generate --out)")
    p.add_argument("--model", choices=("evf", "savp"), default="evf", help="world model kind")
    p.add_argument("--preset", choices=("debug", "cpu", "paper"), default="cpu", help="named configuration")
    p.add_argument("--out", required=True, type=Path, help="run directory (checkpoint, logs, GIFs)")
    p.add_argument("--steps", type=int, default=None, help="total optimisation steps (default: the preset's)")
    p.add_argument("--resume", action="store_true", help="continue from RUN/checkpoint.pt")
    p.add_argument("--seed", type=int, default=None, help="override the preset's seed")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 ... (default: CUDA when available)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--logger", choices=("csv", "tensorboard"), default=None, help="TorchRL logger backend")
    p.add_argument("--meta", choices=("none", "maml", "fomaml"), default="none",
                   help="meta-train with MAML (second order) or first-order MAML: the SAVP-MAML baseline")
    p.add_argument("--inner-steps", type=int, default=None, help="MAML inner adaptation steps")
    p.add_argument("--inner-lr", type=float, default=None, help="MAML inner learning rate")
    p.add_argument("--objects-per-batch", type=int, default=None,
                   help="objects (tasks) per batch (default: the preset's 1; MAML defaults to 4)")
    p.add_argument("--init-from", type=Path, default=None,
                   help="start from the weights of this run's checkpoint (e.g. MAML from a trained SAVP)")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    from evf_rl.config import preset
    from evf_rl.training import NonFiniteLossError, train

    cfg = preset(args.preset, model=args.model)
    if args.seed is not None:
        cfg.seed = args.seed
    if args.device is not None:
        cfg.device = args.device
    if args.threads is not None:
        cfg.threads = args.threads
    if args.logger is not None:
        cfg.log.logger = args.logger
    cfg.meta.algorithm = args.meta
    if args.objects_per_batch is not None:
        cfg.data.objects_per_batch = args.objects_per_batch
    elif args.meta != "none":
        cfg.data.objects_per_batch = 4  # a meta-batch of 4 tasks (objects), 2 query clips each
    if args.inner_steps is not None:
        cfg.meta.inner_steps = args.inner_steps
    if args.inner_lr is not None:
        cfg.meta.inner_lr = args.inner_lr
    try:
        result = train(cfg, data=args.data, out=args.out, resume=args.resume, steps=args.steps,
                       init_from=args.init_from)
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 3
    except (FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    metrics = ", ".join(f"{k}={v:.4g}" for k, v in sorted(result.final_metrics.items()))
    print(f"trained {args.model} ({args.preset}) for {result.steps} steps in {result.wall_time_s:.1f}s "
          f"({result.sequences_per_s:.2f} seq/s): {metrics}")
    print(f"checkpoint: {result.checkpoint}")
    return 0


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="video-prediction evaluation of trained runs and baselines")
    from evf_rl.evaluation.prediction import add_arguments

    add_arguments(p)
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from evf_rl.evaluation.prediction import main as evaluate_main

    results = evaluate_main(args)
    print((Path(args.out) / "results.md").read_text())
    print(f"wrote {args.out} in {results['wall_time_s']:.1f}s")
    return 0


def _add_plan(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="visual MPC: re-positioning / trajectory tracking with CEM")
    from evf_rl.evaluation.control import add_arguments

    add_arguments(p)
    p.set_defaults(func=_cmd_plan)


def _cmd_plan(args: argparse.Namespace) -> int:
    from evf_rl.evaluation.control import main as plan_main

    results = plan_main(args)
    print((Path(args.out) / "results.md").read_text())
    print(f"wrote {args.out}: {', '.join(sorted(results.get('summary', {})))}")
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
    from evf_rl.demo import run_demo

    summary = run_demo(out=args.out, objects=args.objects, pushes_per_object=args.pushes_per_object,
                       steps=args.steps, seed=args.seed)
    print(json.dumps(summary, indent=2))
    return 0


_COMMANDS = {
    "generate": _add_generate,
    "train": _add_train,
    "evaluate": _add_evaluate,
    "plan": _add_plan,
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
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
