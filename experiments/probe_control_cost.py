"""Why does visual MPC push an object away from its goal? The planner's cost under the model against reality.

Visual MPC scores each candidate push by the masked pixel L2 between the model's imagined frame and
the goal image (the paper's objective). A push can be chosen badly for two reasons, and this probe
separates them at the first push of each re-positioning episode of an ``evf-rl plan`` result:

* **the cost itself is uninformative**: on the *real* outcome of each push, the pixel cost barely
  ranks pushes by their distance to the goal (e.g. while the object and the goal do not overlap,
  every miss costs about the same). Column ``real~dist``: the Spearman rank correlation of the real
  frame's reward with minus the distance to the goal after the push;
* **the model's imagination is exploited**: the planner picks the pushes whose *imagined* frame
  scores best, and a frame in which the model draws the object fainter or blurrier is nearer the
  goal image in L2 whenever the object and the goal do not overlap. Column ``pred~ink``: the rank
  correlation of the predicted reward with the imagined object's "ink" (the summed per-pixel
  deviation from the table colour, the pusher masked out); ``ink@pick``: the imagined ink of the
  model's best push over the real ink of the same push (1: drawn as it is; < 1: faded).
  ``pred~real``: the rank correlation of the predicted reward with the real one.

Every push of a grid (``--directions`` directions × the offsets ``--offsets``, in the env's push
unit) is imagined by each run (:meth:`VisualMPCPolicy.imagine`, the planner's own start: context
window, c, push starts on the observed mask) and executed in :class:`PushingEnv` from the same
start. The episodes are grouped by whether that run's episode in the result ended farther from the
goal than it started. ``mm@pick`` is the distance after the model's best push, ``mm@real`` after the
push that the real frames score best (what a perfect model with this cost would pick) and
``mm@best`` the grid's best distance.

``--cost moments`` scores both with the image-moment cost instead (``evf-rl plan --cost moments``).

``--after-best-push`` asks it at the second push instead: each problem first executes the grid's
push that really leaves the object nearest the goal, and the grid is imagined and executed from the
state that push leaves (the pusher beside the object, the push in the context window), as a control
episode's second decision is.

``--goal-distance MM`` asks the same question where control is decided late in an episode, near the
goal: each episode's goal is replaced by ``--goals-per-episode`` goals MM from its start (seeded
directions that keep the goal in view, the start's yaw), each one problem. Runs are paired on the same problems: for every run
after the first, the mean of ``mm@pick`` and of the regret ``mm@pick - mm@best`` minus the first run's,
and the ratio of the mean ``mm@pick``, with 95 % paired-bootstrap intervals over the problems. A run
whose control result is a labelled row (``evf-rl plan`` calls a second run of a kind ``"EVF (run)"``)
is matched by that label (a weight average's run ``RUN/ema`` by ``"EVF (RUN/ema)"``).

Usage: ``python experiments/probe_control_cost.py --results results/control/results.json
--runs runs/savp-cpu runs/oracle-cpu runs/evf-2stage-cpu --data data/omnipush-sim``. The last line
is ``pick_ink_ratio_failed=<mean ink@pick, failed episodes, all runs> pick_ink_ratio_other=<the same,
the other episodes> real_cost_rank=<mean real~dist>``.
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

# the names evf-rl plan gives each model kind's method row
METHOD_NAMES = {"savp": "SAVP", "oracle": "oracle", "evf": "EVF"}


def rank_corr(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (ties get their mean rank; NaN for a constant input)."""
    def ranks(x: np.ndarray) -> np.ndarray:
        order = np.argsort(x, kind="stable")
        r = np.empty(len(x))
        r[order] = np.arange(len(x))
        for v in np.unique(x):  # mean rank of ties
            tie = x == v
            r[tie] = r[tie].mean()
        return r

    ra, rb = ranks(np.asarray(a, float)), ranks(np.asarray(b, float))
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def object_ink(frames: torch.Tensor, pusher: torch.Tensor) -> np.ndarray:
    """Summed per-pixel deviation from the table colour (:func:`table_deviation`), outside the pusher
    (grown by a pixel, as :func:`object_mask` removes it).

    Args:
        frames: ``[N, 3, S, S]`` float in [0, 1].
        pusher: ``[N, 1, S, S]`` bool, True on the pusher.
    """
    from evf_rl.modules.planners import object_mask, table_deviation

    return (table_deviation(frames) * object_mask(frames, pusher, threshold=0.0)).sum(dim=(-3, -2, -1)).numpy()


def _goals(episode: dict, object_id: int, args) -> list[list[float]]:
    """The episode's own goal, or ``--goals-per-episode`` goals ``--goal-distance`` mm from its start
    (directions seeded by the seed and the object, the start's yaw)."""
    if args.goal_distance is None:
        return [list(episode["goal_pose"])]
    from evf_rl.envs import catalogue
    from evf_rl.envs.pushing import recentre_radius

    x, y, yaw = episode["start_pose"]
    limit = recentre_radius(catalogue().objects[object_id])  # where PushingEnv keeps its goals
    rng = np.random.default_rng([args.seed, object_id])
    r, goals = args.goal_distance / 1e3, []
    for _ in range(64 * args.goals_per_episode):
        a = rng.uniform(-math.pi, math.pi)
        if math.hypot(x + r * math.cos(a), y + r * math.sin(a)) <= limit:
            goals.append([x + r * math.cos(a), y + r * math.sin(a), yaw])
            if len(goals) == args.goals_per_episode:
                return goals
    raise SystemExit(f"--goal-distance {args.goal_distance:g}: no goal that far from object {object_id}'s start "
                     f"({1e3 * math.hypot(x, y):.0f} mm from the view centre) stays in view ({1e3 * limit:.0f} mm)")


def _start(env, start: TensorDict, first: torch.Tensor | None) -> TensorDict:
    """The observation a decision is taken from: ``start`` at rest, or after executing the push ``first``
    (the pusher beside the object, that push in the context window). The env is deterministic, so every
    call leaves it in the same state."""
    obs = env.reset(start.clone())
    if first is not None:
        obs["action"] = first.clone()
        obs = env.step(obs)["next"].clone()
    obs["is_init"] = torch.tensor([first is None])
    return obs


def _real_outcomes(env, start: TensorDict, first: torch.Tensor | None, actions: torch.Tensor):
    """Every push of ``actions`` executed from the same decision state (:func:`_start`): the frames and
    pusher masks it ends with, and the distance to the goal it leaves (mm, ``[N]``)."""
    frames, masks, dist = [], [], []
    for a in actions:
        td = _start(env, start, first)
        td["action"] = a.clone()
        nxt = env.step(td)["next"]
        frames.append(nxt["pixels"]), masks.append(nxt["pusher_mask"])
        dist.append(float(nxt["goal_distance"]))
    return frames, masks, np.array(dist)


def _print_pairs(rows: list[tuple], runs: list[str], n_problems: int) -> None:
    """Every run after the first against the first, paired over the problems: the distance after each
    one's pick and its regret over the grid's best (mm), and the ratio of the mean distances."""
    from evf_rl.evaluation.statistics import paired_bootstrap_ci, paired_ratio_ci

    if len(runs) < 2:
        return
    at = {(r[0], r[-1]): r for r in rows}
    base = np.array([at[runs[0], i][6] for i in range(n_problems)])
    best = np.array([at[runs[0], i][8] for i in range(n_problems)])
    print(f"\npaired over the {n_problems} problems against {runs[0]} ({base.mean():.1f} mm after its pick, "
          f"regret {np.mean(base - best):.1f} mm); 95 % paired-bootstrap intervals")
    print("| run | mm@pick | difference (mm) | regret (mm) | ratio of the means |")
    print("|---|---|---|---|---|")
    for run in runs[1:]:
        mine = np.array([at[run, i][6] for i in range(n_problems)])
        diff = paired_bootstrap_ci(mine, base)
        ratio, lo, hi = paired_ratio_ci(mine, base)
        print(f"| {run} | {mine.mean():.1f} | {diff.mean:+.1f} [{diff.ci_low:+.1f}, {diff.ci_high:+.1f}] | "
              f"{np.mean(mine - best):.1f} | {ratio:.2f} [{lo:.2f}, {hi:.2f}] |")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", type=Path, default=Path("results/control/results.json"),
                   help="an evf-rl plan --task reposition result: its episodes' objects, starts and goals")
    p.add_argument("--runs", nargs="+", type=Path, required=True, help="trained runs (savp, oracle or evf)")
    p.add_argument("--data", type=Path, default=None, help="dataset for EVF's support set (3 clips of 10 frames)")
    p.add_argument("--objects", nargs="*", type=int, default=None, help="only these episodes' objects")
    p.add_argument("--directions", type=int, default=24)
    p.add_argument("--offsets", nargs="+", type=float, default=[-2 / 3, 0.0, 2 / 3])
    p.add_argument("--cost", default="pixel", choices=["pixel", "moments"],
                   help="the planner's objective scored on the imagined and the real frames (evf-rl plan --cost)")
    p.add_argument("--goal-distance", type=float, default=None,
                   help="mm: replace each episode's goal by goals this far from its start (the near-goal question)")
    p.add_argument("--goals-per-episode", type=int, default=1, help="with --goal-distance: problems per episode")
    p.add_argument("--after-best-push", action="store_true",
                   help="ask the question at the second push: after the grid's best real first push")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.goal_distance is not None and not (math.isfinite(args.goal_distance) and args.goal_distance > 0):
        raise SystemExit(f"--goal-distance must be a positive distance in mm, got {args.goal_distance}")
    if args.goals_per_episode < 1:
        raise SystemExit(f"--goals-per-episode must be >= 1, got {args.goals_per_episode}")
    if args.goals_per_episode > 1 and args.goal_distance is None:
        raise SystemExit("--goals-per-episode needs --goal-distance (an episode has one goal of its own)")
    torch.set_num_threads(args.threads)

    from evf_rl.envs import PushingEnv
    from evf_rl.envs.rewards import resolve_reward
    from evf_rl.evaluation.results_file import load_plan_table
    from evf_rl.modules.planners import VisualMPCPolicy
    from evf_rl.utils.pixels import downsample_mask, downsample_pixels
    from evf_rl.training import load_world_model, run_name

    try:
        result = load_plan_table(args.results, task="reposition")
    except ValueError as err:
        raise SystemExit(f"expected a re-positioning result: {err}") from None
    models = {}
    for run in args.runs:
        wm = load_world_model(run).eval()
        kind_name = METHOD_NAMES.get(getattr(wm, "kind", ""), None)
        labelled = f"{kind_name} ({run_name(run)})"  # evf-rl plan's row for a second run of one kind
        name = labelled if labelled in result["methods"] else kind_name
        if name not in result["methods"]:
            raise SystemExit(f"{run}: its method {kind_name!r} (or {labelled!r}) is not in {args.results} "
                             f"({sorted(result['methods'])})")
        models[str(run)] = (wm, {e["object_id"]: e for e in result["methods"][name]["episodes"]})
    reference = next(iter(models.values()))[1]
    objects = sorted(reference) if args.objects is None else args.objects
    missing = [o for o in objects if o not in reference]
    if missing:
        raise SystemExit(f"--objects {missing}: no episode of these objects in {args.results}")
    support = None
    if args.data is not None:
        from evf_rl.data import EpisodicDataset

        support = EpisodicDataset(args.data, split=result["split"], clip_length=10, support_size=3,
                                  support_length=10, seed=args.seed)

    dirs = torch.linspace(-1.0, 1.0, args.directions + 1)[:-1]
    actions = torch.cartesian_prod(dirs, torch.tensor(args.offsets, dtype=torch.float32))  # [N, 2]
    env = PushingEnv(image_size=int(result["settings"].get("render_size", 64)), seed=args.seed)
    # imagine() leaves a policy's state alone: one policy per run serves every episode
    cost = resolve_reward(args.cost)
    policies = {run: VisualMPCPolicy(wm, planning_horizon=1, seed=args.seed, cost=cost)
                for run, (wm, _) in models.items()}
    rows = []  # (run, failed, real~dist, pred~real, pred~ink, ink@pick, mm@pick, mm@real, mm@best, problem)
    problems = [(oid, goal) for oid in objects for goal in _goals(reference[oid], oid, args)]
    for problem, (oid, goal) in enumerate(tqdm(problems, desc="problems")):
        ep = reference[oid]
        start = TensorDict({"object_id": torch.tensor(oid),
                            "init_object_pose": torch.tensor(ep["start_pose"], dtype=torch.float32),
                            "goal_pose": torch.tensor(goal, dtype=torch.float32)}, [])
        first = None
        if args.after_best_push:  # the grid's push that really leaves the object nearest the goal
            first = actions[int(np.argmin(_real_outcomes(env, start, None, actions)[2]))]
        obs = _start(env, start, first)
        real_frames, real_masks, dist = _real_outcomes(env, start, first, actions)
        real = {}  # model size -> the real frames, pusher masks, rewards and ink at that size
        for run, (wm, episodes) in models.items():
            if wm.image_size not in real:
                shrink = obs["pixels"].shape[-1] // wm.image_size
                frames = downsample_pixels(torch.stack(real_frames), shrink).float().div(255)
                masks = downsample_mask(torch.stack(real_masks), shrink).bool()
                goal = downsample_pixels(obs["goal_pixels"], shrink).float().div(255)
                real[wm.image_size] = (masks, cost(frames, goal.expand_as(frames), masks).reshape(-1).numpy(),
                                       object_ink(frames, masks))
            masks, real_r, real_ink = real[wm.image_size]
            policy = policies[run]
            if support is not None and getattr(wm, "kind", "") == "evf":
                policy.set_support(support.support_videos(oid, size=3, length=10,
                                                          generator=np.random.default_rng(args.seed)))
            seen = policy.imagine(obs, actions)
            pred_r = seen["reward"].numpy()
            pred_ink = object_ink(seen["pixels"], masks)
            pick, real_pick = int(pred_r.argmax()), int(real_r.argmax())
            failed = episodes[oid]["final_mm"] > episodes[oid]["initial_mm"]
            rows.append((run, failed, rank_corr(real_r, -dist), rank_corr(pred_r, real_r),
                         rank_corr(pred_r, pred_ink), pred_ink[pick] / max(real_ink[pick], 1e-6),
                         dist[pick], dist[real_pick], dist.min(), problem))
            print(f"{run} object {oid} ({'failed' if failed else 'other'}): real~dist {rows[-1][2]:+.2f} "
                  f"pred~real {rows[-1][3]:+.2f} pred~ink {rows[-1][4]:+.2f} ink@pick {rows[-1][5]:.2f} "
                  f"mm@pick {dist[pick]:.0f} mm@real {dist[real_pick]:.0f} mm@best {dist.min():.0f} "
                  f"(start {float(obs['goal_distance']):.0f})", flush=True)
    env.close()

    goals = ("the episode's goal" if args.goal_distance is None else
             f"{args.goals_per_episode} goal(s) {args.goal_distance:g} mm from the start")
    when = "second push (after the grid's best real first push)" if args.after_best_push else "first push"
    print(f"\ncost {args.cost}; {when} of each episode, {goals}, {len(actions)} pushes per problem "
          f"({args.directions} directions x offsets {[round(o, 2) for o in args.offsets]}); episodes grouped by "
          f"the run's control result in {args.results}")
    print("| run | episodes | n | real~dist | pred~real | pred~ink | ink@pick | mm@pick | mm@real | mm@best |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in models:
        for label, want in (("failed", True), ("other", False)):
            sel = np.array([r[2:] for r in rows if r[0] == run and r[1] == want], float)
            if len(sel) == 0:
                continue
            m = np.nanmean(sel[:, :-1], axis=0)
            print(f"| {run} | {label} | {len(sel)} | {m[0]:+.2f} | {m[1]:+.2f} | {m[2]:+.2f} | {m[3]:.2f} | "
                  f"{m[4]:.0f} | {m[5]:.0f} | {m[6]:.0f} |")
    _print_pairs(rows, list(models), len(problems))
    ink = {want: [r[5] for r in rows if r[1] == want] or [float("nan")] for want in (True, False)}
    print(f"pick_ink_ratio_failed={np.mean(ink[True]):.3f} pick_ink_ratio_other={np.mean(ink[False]):.3f} "
          f"real_cost_rank={float(np.nanmean([r[2] for r in rows])):.3f}")


if __name__ == "__main__":
    main()
