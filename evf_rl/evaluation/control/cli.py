"""``evf-rl plan``: the arguments, derived from :class:`ControlSettings`, and the command."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import torch

from evf_rl.evaluation.control.runner import run_control
from evf_rl.evaluation.control.settings import _DEFAULTS, CONTROL_METHODS, CONTROL_TASKS

logger = logging.getLogger(__name__)

def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the ``plan`` options to ``parser`` (used by ``evf-rl plan``)."""
    d = _DEFAULTS
    parser.add_argument("--runs", nargs="*", default=[], type=Path,
                        help="run directories (evf-rl train --out): EVF or SAVP by checkpoint kind")
    parser.add_argument("--task", choices=CONTROL_TASKS, default="reposition", help="control task")
    parser.add_argument("--split", choices=("seen", "unseen"), default="unseen", help="objects of this split")
    parser.add_argument("--seeds", type=int, default=5, help="number of seeds (paper: 5)")
    parser.add_argument("--out", required=True, type=Path, help="output directory (results merge across calls)")
    parser.add_argument("--methods", nargs="+", default=None,
                        help=f"subset of {', '.join(CONTROL_METHODS)} (default: all available)")
    parser.add_argument("--data", type=Path, default=None,
                        help="dataset directory: EVF support clips from it (default: recorded env pushes)")
    parser.add_argument("--quick", action="store_true", help="tiny budget (demo/smoke test)")
    parser.add_argument("--seed", type=int, default=0, help="base seed")
    parser.add_argument("--num-candidates", type=int, default=d.num_candidates, help="CEM candidates (paper 200)")
    parser.add_argument("--top-k", type=int, default=d.top_k, help="CEM elites (paper 10)")
    parser.add_argument("--optim-steps", type=int, default=d.optim_steps, help="CEM iterations per replan")
    parser.add_argument("--max-pushes", type=int, default=d.max_pushes, help="pushes per re-positioning episode")
    parser.add_argument("--horizon", type=int, default=d.planning_horizon, help="pushes per plan")
    parser.add_argument("--objects-per-seed", type=int, default=d.objects_per_seed, help="objects per seed")
    parser.add_argument("--goal-distance", type=float, default=d.goal_distance, help="re-positioning goal (m)")
    parser.add_argument("--goal-pushes", type=int, default=d.goal_pushes,
                        help="re-positioning: goal where this many random pushes take the object (0: --goal-distance)")
    parser.add_argument("--track-pushes", type=int, default=d.track_pushes, help="pushes of the tracking video")
    parser.add_argument("--support", nargs="+", choices=("dataset", "online", "none"), default=list(d.support_modes),
                        help="EVF support sets, one row each: dataset clips, online (its own pushes), none")
    parser.add_argument("--no-stop-early", action="store_true",
                        help="re-positioning: always execute --max-pushes pushes")
    parser.add_argument("--support-size", type=int, default=None, help="EVF support clips (default: run's)")
    parser.add_argument("--support-length", type=int, default=None, help="frames per support clip (default: run's)")
    parser.add_argument("--image-size", type=int, default=None, help="frame size without runs (default 64)")
    parser.add_argument("--render-size", type=int, default=None,
                        help="simulator rendering size, area-downsampled to the models' (default: as the data)")
    parser.add_argument("--device", default=None, help="cpu, cuda, ... (default: CUDA when available)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs :func:`run_control` from parsed :func:`add_arguments` options; returns its results."""
    if getattr(args, "threads", None) is not None:
        torch.set_num_threads(args.threads)
    results = run_control(
        runs=args.runs, task=args.task, split=args.split, seeds=args.seeds, out=args.out, methods=args.methods,
        data=args.data, quick=args.quick, seed=args.seed, num_candidates=args.num_candidates, top_k=args.top_k,
        optim_steps=args.optim_steps, max_pushes=args.max_pushes, planning_horizon=args.horizon,
        objects_per_seed=args.objects_per_seed, goal_distance=args.goal_distance,
        goal_pushes=args.goal_pushes, track_pushes=args.track_pushes, support_modes=tuple(args.support),
        stop_early=not args.no_stop_early, support_size=args.support_size, support_length=args.support_length,
        image_size=args.image_size, render_size=args.render_size,
        device=args.device, progress=False if args.no_progress else None,
    )
    logger.info("wrote %s", results["files"]["table"])
    return results
