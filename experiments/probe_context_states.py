"""Does EVF's c hold up during a control episode? Its error against the true properties, at rest and after pushes.

An EVF whose experience encoder reads the query's context frames (``context_query``; the two-stage
EVF's tracking encoder takes the object's orientation in the query's first frame as the reference for
the centre of mass) estimates the oracle's c anew from every observation of an episode. At the
episode's start the context window is the still start (the pusher parked 2 cm away); from the second
decision on it is the end of the last push (the pusher against the object). This probe asks whether
the estimate is worse there.

For each episode of one or more ``evf-rl plan --task reposition`` results (their objects, starts and
goals; episodes repeated across tables are refused), it resets :class:`PushingEnv`, then executes
``--pushes`` pushes, each toward the episode's goal within ±``--spread`` degrees at a random lateral
offset (seeded by the episode: a controller's kind of push, drawn alike for every run). At each state
it asks every run's :class:`VisualMPCPolicy` for the c it would plan with (:meth:`VisualMPCPolicy.context`,
the support set drawn from ``--data`` as ``probe_control_cost.py`` draws it, 3 videos of 10
frames unless ``--support-size`` / ``--support-length`` say otherwise) and the oracle run's
policy for the true c at the same observation (the normalised properties, the centre of mass turned
into the picture).

Printed per run and state: the R² of each property over the episodes (1 − MSE / variance of the
truth; 0 is predicting the mean), and the squared error summed over the properties, with the paired
difference to the state at rest and its 95 % paired-bootstrap interval over the episodes.

Usage: ``python experiments/probe_context_states.py --results results/control-moments/results.json
--runs runs/evf-2stage-twin-cpu --oracle-run runs/oracle-twin-cpu --data data/omnipush-sim``. The
last line is ``context_r2_rest=<mean R² over the properties and runs at rest>
context_r2_pushed=<the same after the pushes, all states pooled> error_ratio=<mean squared error
after the pushes / at rest>``.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tqdm import tqdm

os.environ.setdefault("MUJOCO_GL", "egl")

PROPERTIES = ("com_u/R", "com_v/R", "weight ratio/4", "pusher friction")


def episodes_of(paths: list[Path]) -> tuple[str, list[dict]]:
    """The split and the episodes (object, start and goal) of re-positioning results, pooled.

    Raises:
        SystemExit: a result is not a re-positioning one, the splits differ, or an episode repeats.
    """
    from evf_rl.evaluation.results_file import load_plan_table

    split, seen, out = None, set(), []
    for path in paths:
        try:
            result = load_plan_table(path, task="reposition")
        except ValueError as err:
            raise SystemExit(f"expected a re-positioning result: {err}") from None
        if split is not None and result["split"] != split:
            raise SystemExit(f"{path}: split {result['split']!r}, the first result's is {split!r}")
        split = result["split"]
        method = next(iter(result["methods"].values()))
        for ep in method["episodes"]:
            key = (ep["seed"], ep["object_id"])
            if key in seen:
                raise SystemExit(f"{path}: episode (seed {key[0]}, object {key[1]}) is in an earlier result too")
            seen.add(key)
            out.append(ep)
    return split, out


def push_toward_goal(pose: np.ndarray, goal: np.ndarray, rng: np.random.Generator, spread_deg: float) -> torch.Tensor:
    """A push in the env's unit: the direction from the object to the goal ± ``spread_deg``, a random offset."""
    direction = math.atan2(goal[1] - pose[1], goal[0] - pose[0]) + math.radians(rng.uniform(-spread_deg, spread_deg))
    direction = (direction + math.pi) % (2 * math.pi) - math.pi
    return torch.tensor([direction / math.pi, rng.uniform(-1.0, 1.0)], dtype=torch.float32)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", nargs="+", type=Path, required=True,
                   help="evf-rl plan --task reposition results (their episodes' objects, starts and goals)")
    p.add_argument("--runs", nargs="+", type=Path, required=True, help="trained EVF runs")
    p.add_argument("--oracle-run", type=Path, required=True, help="a trained oracle run: the true c")
    p.add_argument("--data", type=Path, required=True, help="dataset for EVF's support set")
    p.add_argument("--support-size", type=int, default=3, help="support videos (the cpu preset's)")
    p.add_argument("--support-length", type=int, default=10, help="frames per support video")
    p.add_argument("--pushes", type=int, default=3, help="pushes executed after the state at rest")
    p.add_argument("--spread", type=float, default=60.0, help="degrees around the direction to the goal")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    for name in ("pushes", "support_size", "support_length"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(args.threads)

    from evf_rl.data import EpisodicDataset
    from evf_rl.envs import PushingEnv
    from evf_rl.evaluation.statistics import paired_bootstrap_ci, r_squared
    from evf_rl.modules.planners import VisualMPCPolicy
    from evf_rl.training import load_world_model

    split, episodes = episodes_of(args.results)
    oracle = load_world_model(args.oracle_run).eval()
    if getattr(oracle, "kind", "") != "oracle" or getattr(oracle, "oracle_properties", "true") != "true":
        raise SystemExit(f"--oracle-run {args.oracle_run}: expected an oracle run of the true properties")
    truth_policy = VisualMPCPolicy(oracle, planning_horizon=1)
    policies = {}
    for run in args.runs:
        wm = load_world_model(run).eval()
        if getattr(wm, "kind", "") != "evf":
            raise SystemExit(f"{run}: expected an EVF run, got a {getattr(wm, 'kind', '?')} model")
        if wm.context_dim != oracle.context_dim:
            raise SystemExit(f"{run}: c has {wm.context_dim} entries, the oracle's {oracle.context_dim}")
        policies[str(run)] = VisualMPCPolicy(wm, planning_horizon=1)
    m, length = args.support_size, args.support_length
    support = EpisodicDataset(args.data, split=split, clip_length=length, support_size=m, support_length=length,
                              seed=args.seed)
    env = PushingEnv(image_size=64, seed=args.seed)
    states = args.pushes + 1
    est = {run: np.full((len(episodes), states, oracle.context_dim), np.nan) for run in policies}
    truth = np.full((len(episodes), states, oracle.context_dim), np.nan)
    for i, ep in enumerate(tqdm(episodes, desc="episodes")):
        oid = int(ep["object_id"])
        videos = support.support_videos(oid, size=m, length=length, generator=np.random.default_rng(args.seed))
        for policy in policies.values():
            policy.set_support(videos)
        obs = env.reset(TensorDict({"object_id": torch.tensor(oid),
                                    "init_object_pose": torch.tensor(ep["start_pose"], dtype=torch.float32),
                                    "goal_pose": torch.tensor(ep["goal_pose"], dtype=torch.float32)}, []))
        rng = np.random.default_rng([args.seed, int(ep["seed"]) % 2**32, oid])
        goal = np.asarray(ep["goal_pose"])
        for k in range(states):
            if k > 0:
                obs["action"] = push_toward_goal(obs["object_pose"].numpy(), goal, rng, args.spread)
                obs = env.step(obs)["next"].clone()
            truth[i, k] = truth_policy.context(obs).numpy()
            for run, policy in policies.items():
                est[run][i, k] = policy.context(obs).numpy()
    env.close()

    print(f"\n{len(episodes)} episodes ({split} objects) of {', '.join(map(str, args.results))}; state 0 at rest, "
          f"then {args.pushes} pushes toward the goal (±{args.spread:g}°, random offset, seed {args.seed}); "
          f"truth: {args.oracle_run}'s c at the same observation")
    names = [n[:15] for n in PROPERTIES[:oracle.context_dim]] + [f"c{j}" for j in range(len(PROPERTIES), oracle.context_dim)]
    print("| run | state | " + " | ".join(f"R² {n}" for n in names) + " | squared error | minus at rest |")
    print("|---|---|" + "---|" * len(names) + "---|---|")
    r2_rest, r2_pushed, ratios = [], [], []
    for run in policies:
        err = ((est[run] - truth) ** 2).sum(-1)  # [n, states]
        for k in range(states):
            scores = r_squared(est[run][:, k], truth[:, k])
            (r2_rest if k == 0 else r2_pushed).append(scores.mean())
            diff = "–" if k == 0 else (lambda d: f"{d.mean:+.3f} [{d.ci_low:+.3f}, {d.ci_high:+.3f}]")(
                paired_bootstrap_ci(err[:, k], err[:, 0]))
            print(f"| {run} | {'rest' if k == 0 else f'after push {k}'} | "
                  + " | ".join(f"{s:+.2f}" for s in scores) + f" | {err[:, k].mean():.3f} | {diff} |")
        ratios.append(err[:, 1:].mean() / max(err[:, 0].mean(), 1e-12))
    print(f"context_r2_rest={np.mean(r2_rest):.3f} context_r2_pushed={np.mean(r2_pushed):.3f} "
          f"error_ratio={np.mean(ratios):.3f}")


if __name__ == "__main__":
    main()
