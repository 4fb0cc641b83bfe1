"""Visual-MPC control tasks (paper Table 1): re-positioning and trajectory tracking.

An episode puts one object of the split in :class:`~evf_rl.envs.pushing_env.PushingEnv` at a start
pose with a goal pose (its goal image, pusher hidden, is the env's ``"goal_pixels"`` observation).
Every method is a :class:`~evf_rl.modules.planners.VisualMPCPolicy` that sees the env's observation:
at every replan it finds the object in the frame, optimises push actions
``[direction / pi, lateral offset / 0.03 m]`` (the env's own action unit) with CEM against the
masked pixel L2 between the model's last predicted frame of each push and the goal, and the env
executes the first push of the plan; then it replans from the new frames (MPC).
Two protocol details the paper leaves open: the executed plan is the better (by the model's own
imagined reward) of CEM's elite mean and its best sample, because the mean of elites on both sides
of the direction's wrap at ±pi points the wrong way; and a re-positioning episode ends early when
the model predicts that its best push is worse than not pushing (every action is a ~5 cm push, so
a method that reached the goal would otherwise have to push the object away again).

* **Re-positioning**: the goal pose is ``goal_distance`` (5 cm) from the start in a random
  direction, same yaw; ``max_pushes`` replans; error = final distance (mm) between the object
  centre and the goal centre (yaw error reported too).
* **Trajectory tracking**: a reference video of ``track_pushes`` random pushes of the object from
  the start pose is recorded with the simulator first; the goal of replan ``k`` is the (pusher-free)
  image of the object after reference push ``k``; errors = mean over the ``k`` of the distance to the
  reference position, and the final offset (mm).

Methods (the model is the only thing that differs):

* ``"no-motion"``: no push; the error of doing nothing (the initial distance).
* ``"SAVP"`` / ``"EVF"``: a trained world model (from a run directory, by checkpoint kind) in
  :class:`~evf_rl.envs.video_model_env.VideoModelEnv`. Push starts come from the image: a ray cast
  on the object's pixel mask (:class:`~evf_rl.modules.planners.MaskPushStart`), not from simulator
  state. EVF first gets a support set of the object's earlier pushes: clips of that object
  from the dataset (``data``) when given (the same generator and push statistics as in training),
  otherwise ``support_size`` random pushes recorded by ``PushingEnv`` from the view centre before
  the start pose is set (not part of the task). An EVF model whose encoder reads the query's
  context frames (``context_query``) re-encodes its support set with the current context frames at
  every replan.
* ``"oracle"``: a model trained with the true hidden properties as its context; it reads them from
  the env's privileged ``"object_properties"`` observation (the upper bound of any context), turned
  into the image frame by the object's current yaw (``"object_pose"``) when it was trained so.
* ``"simulator"``: :meth:`VisualMPCPolicy.simulator_ceiling`, the physics itself as the planner's
  model (privileged: the env's ``"sim_state"``): the same CEM over the same push actions, each
  candidate simulated from an exact copy of the current physics state and scored with the same
  masked pixel L2 on its rendered final frame (the ceiling).

Outputs (``out/``): ``results.json`` (per task, split and method: the episodes, mean/median mm, the
seeds, the planner settings, ms per replan, wall time; runs into the same ``out`` with another split
or task are merged), ``results.md`` (Table 1 layout) and one GIF per method/task/split (rows
``executed``, ``imagined``, ``goal``: one column per push, the imagined frame being the model's
prediction of the push it chose).

Dimension legend: ``N`` candidates, ``S`` image size, ``K`` pushes per episode, ``M`` support
clips, ``T_s`` frames per support clip, ``Tc`` context frames.

Reference: EVF paper §Real World Pushing and Table 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDict

from evf_rl._atomic import atomic_write_text, locked_output
from evf_rl.evaluation.methods import Method as _Method, methods_from_runs
from evf_rl.pixels import downsample_pixels

__all__ = [
    "CONTROL_METHODS",
    "CONTROL_TASKS",
    "ControlSettings",
    "add_arguments",
    "main",
    "run_control",
]

logger = logging.getLogger(__name__)

CONTROL_TASKS = ("reposition", "track")
"""Task names of :func:`run_control`."""

CONTROL_METHODS = ("no-motion", "SAVP", "EVF", "oracle", "simulator")
"""Method names, in table order (SAVP/EVF come from run directories)."""



# ------------------------------------------------------------------------------------ settings


@dataclass
class ControlSettings:
    """The budget and protocol of a control evaluation (recorded in ``results.json``)."""

    num_candidates: int = 200
    """CEM candidates per iteration (paper: 200)."""
    top_k: int = 10
    """CEM elites (paper: 10)."""
    optim_steps: int = 3
    """CEM iterations per replan (not given in the paper; 3 is the visual-foresight default)."""
    planning_horizon: int = 1
    """Pushes per candidate plan (each push is ``FRAMES_PER_PUSH`` model steps)."""
    max_pushes: int = 5
    """Replans (executed pushes) per re-positioning episode."""
    objects_per_seed: int = 4
    """Objects of the split drawn per seed."""
    goal_distance: float = 0.09
    """Re-positioning: metres between the start and the goal position (the paper's scale: its
    no-motion error is ~90 mm)."""
    goal_pushes: int = 0
    """Re-positioning: 0 puts start and goal ``goal_distance`` apart along a random direction; ``n > 0``
    puts the goal where ``n`` random pushes from the start take the object (reachable goals, the
    pose's yaw included)."""
    support_modes: tuple[str, ...] = ("dataset",)
    """EVF's support set, one method row per mode: ``"dataset"`` (clips of the object from the data,
    or recorded env pushes), ``"online"`` (starts empty and grows with the episode's own executed
    pushes) and ``"none"`` (c = 0, the prior's mean)."""
    start_radius: float = 0.02
    """Re-positioning: the midpoint of start and goal (tracking: the start) is drawn uniformly within
    this radius (m) of the view centre."""
    track_pushes: int = 10
    """Tracking: pushes of the reference video (the paper's 10 s video at 1 push per second)."""
    stop_early: bool = True
    """Re-positioning: end the episode when the model predicts that its best push scores worse
    than not pushing (the same model imagining a still pusher for one push; the simulator: the
    observed frame). Every action is a ~5 cm push, so without this a method that reached the goal
    is forced to push it away again."""
    support_size: int | None = None
    """EVF support clips (default: the run's training value)."""
    support_length: int | None = None
    """Frames per support clip (default: the run's training value)."""
    z_mode: Literal["zero", "sample"] = "zero"
    """Latent z during planning: the prior mean (deterministic) or a sample per frame."""
    render_size: int | None = None
    """Simulator rendering size, a multiple of the models' size; frames are area-downsampled to it as
    ``EpisodicDataset`` does (default: the dataset's stored size with ``data``, else 64 px when
    the models are smaller and divide it, i.e. as the default 64 px dataset is served to them)."""
    quick: bool = False
    """Whether the tiny ``quick`` budget was used."""


_QUICK = {"num_candidates": 16, "top_k": 4, "optim_steps": 1, "max_pushes": 2, "objects_per_seed": 1,
          "track_pushes": 2}
_DEFAULTS = ControlSettings()
_PROTOCOL = ("VisualMPCPolicy: CEM over push actions [direction/pi, offset/0.03 m], push starts ray-cast on the "
             "object's pixel mask; cost = masked pixel L2 of the last predicted frame of each push to the pusher-free "
             "goal image; executed plan = the better of the elite mean and the best sample (by the model's imagined "
             "reward); first push executed, then replan")


# ------------------------------------------------------------------------------------ helpers


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _seed(*ints: int) -> int:
    return int(np.random.SeedSequence([int(i) & 0xFFFFFFFF for i in ints]).generate_state(1, np.uint32)[0])


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", label).strip("-").lower() or "method"


# ------------------------------------------------------------------------------------ methods


def _plan_bases(kind: str | None, algorithm: str, run: Path) -> list[str]:
    """plan's method of a run: the model kind (a meta-trained SAVP plans as SAVP)."""
    if kind not in ("evf", "savp", "oracle"):
        raise ValueError(f"{run}: cannot plan with model kind {kind!r} (expected 'evf', 'savp' or 'oracle')")
    return [{"evf": "EVF", "savp": "SAVP", "oracle": "oracle"}[kind]]


def _methods_from_runs(runs: Sequence[str | os.PathLike], *, device: torch.device) -> list[_Method]:
    return methods_from_runs(runs, device=device, bases=_plan_bases)


# ------------------------------------------------------------------------------------ episodes


@dataclass
class _Episode:
    seed: int
    object_id: int
    start_pose: np.ndarray
    goal_poses: np.ndarray  # [K, 3] (re-positioning: the same goal K = max_pushes times)
    goal_images: torch.Tensor  # uint8 [K, 3, R, R] at the env's (render) size
    support: tuple[torch.Tensor, torch.Tensor] | None = None  # uint8 [M, T_s, 3, S, S], float [M, T_s, 4]


def _record_support(env: Any, *, size: int, length: int, rng: np.random.Generator, k: int = 1
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """``size`` clips of ``length`` frames from random pushes of the env's object from the centre."""
    from evf_rl.envs.pushing import FRAMES_PER_PUSH

    num_pushes = max(1, math.ceil(size * length / FRAMES_PER_PUSH))
    td = env.reset(TensorDict({"object_id": torch.tensor(env.object_id),
                               "init_object_pose": torch.tensor([0.0, 0.0, rng.uniform(-math.pi, math.pi)])}, []))
    pixels, actions = [], []
    for _ in range(num_pushes):
        pose = env.object_pose()
        direction = _inward_direction(pose, rng)
        td["action"] = torch.tensor([direction / math.pi, 0.0])
        td = env.step(td)
        pixels.append(downsample_pixels(td["next", "push", "pixels"], k)), actions.append(td["next", "push", "action"])
        td = td["next"]
    pixels_t, actions_t = torch.cat(pixels), torch.cat(actions)
    n = size * length
    return pixels_t[:n].reshape(size, length, *pixels_t.shape[1:]), actions_t[:n].reshape(size, length, -1)


def _inward_direction(pose: np.ndarray, rng: np.random.Generator, *, radius: float = 0.07,
                      distance: float = 0.05) -> float:
    """A random push direction whose nominal end stays within ``radius`` of the view centre."""
    for _ in range(64):
        d = rng.uniform(-math.pi, math.pi)
        end = pose[:2] + distance * np.array([math.cos(d), math.sin(d)])
        if np.linalg.norm(end) <= radius:
            return float(d)
    return float(math.atan2(-pose[1], -pose[0]))  # toward the centre


def _dataset_support(dataset: Any, oid: int, *, size: int, length: int, rng: np.random.Generator
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    starts = dataset.support_for(oid, size=size, length=length, generator=rng)
    batch = dataset.load([oid], [int(starts[0])], [starts], clip_length=length, support_length=length)
    return batch["support", "pixels"][0].cpu(), batch["support", "action"][0].float().cpu()


def _make_episode(env: Any, *, task: str, seed: int, oid: int, settings: ControlSettings, k: int = 1) -> _Episode:
    rng = np.random.default_rng(_seed(seed, oid, 1))
    r = settings.start_radius * math.sqrt(rng.uniform())
    phi = rng.uniform(-math.pi, math.pi)
    start = np.array([r * math.cos(phi), r * math.sin(phi), rng.uniform(-math.pi, math.pi)])
    if task == "reposition" and settings.goal_pushes == 0:
        # start and goal goal_distance apart, on either side of a point near the view centre (so a
        # 9 cm goal, the paper's scale, keeps both in view), same yaw
        d = rng.uniform(-math.pi, math.pi)
        half = 0.5 * settings.goal_distance * np.array([math.cos(d), math.sin(d)])
        centre = start[:2].copy()
        start[:2] = centre - half
    if task == "reposition":
        goal = start.copy()
        if settings.goal_pushes > 0:  # a reachable goal: where random pushes take the object
            td = env.reset(TensorDict({"object_id": torch.tensor(oid), "init_object_pose": torch.as_tensor(start)}, []))
            for _ in range(settings.goal_pushes):
                td["action"] = torch.tensor([_inward_direction(env.object_pose(), rng) / math.pi, 0.0])
                td = env.step(td)["next"]
            goal = env.object_pose().copy()
        else:
            goal[:2] = centre + half
        goals = np.repeat(goal[None], settings.max_pushes, axis=0)
        img = env.render_goal(goal).cpu()
        images = img[None].expand(settings.max_pushes, *img.shape).clone()
    else:  # record the reference video with the simulator
        td = env.reset(TensorDict({"object_id": torch.tensor(oid), "init_object_pose": torch.as_tensor(start)}, []))
        poses = []
        for _ in range(settings.track_pushes):
            td["action"] = torch.tensor([_inward_direction(env.object_pose(), rng) / math.pi, 0.0])
            td = env.step(td)["next"]
            poses.append(env.object_pose())
        goals = np.stack(poses)
        images = torch.stack([env.render_goal(p).cpu() for p in goals])
    return _Episode(seed=seed, object_id=oid, start_pose=start, goal_poses=goals, goal_images=images)


def _choose_objects(ids: Sequence[int], *, seed: int, split: str, count: int) -> list[int]:
    rng = np.random.default_rng(_seed(seed, 0 if split == "seen" else 1, 2))
    ids = list(ids)
    return [int(i) for i in rng.choice(ids, size=min(count, len(ids)), replace=False)]


# ------------------------------------------------------------------------------------ MPC loop


def _policy(method: _Method, *, settings: ControlSettings, image_size: int, device: torch.device,
            support_length: int = 10) -> Any:
    """The method's :class:`~evf_rl.modules.planners.VisualMPCPolicy` (None for no-motion)."""
    from evf_rl.modules.planners import VisualMPCPolicy

    if method.base == "no-motion":
        return None
    budget = dict(planning_horizon=settings.planning_horizon, optim_steps=settings.optim_steps,
                  num_candidates=settings.num_candidates, top_k=settings.top_k, noop_check=settings.stop_early)
    if method.base == "simulator":
        return VisualMPCPolicy.simulator_ceiling(image_size=image_size, render_size=settings.render_size, **budget)
    return VisualMPCPolicy(method.model, z_mode=settings.z_mode, device=device,
                           online_support=method.support_mode == "online", support_length=support_length, **budget)


def _run_episode(policy: Any, episode: _Episode, *, env: Any, task: str, seed: int, stop_early: bool,
                 shrink: int = 1) -> dict[str, Any]:
    """One episode: the policy sees the env's observation (images, its own pusher) and pushes."""
    t0 = time.perf_counter()
    stopped_at = None
    executed_pushes = 0
    goal = episode.goal_poses
    td = env.reset(TensorDict({"object_id": torch.tensor(episode.object_id),
                               "init_object_pose": torch.as_tensor(episode.start_pose, dtype=torch.float32),
                               "goal_pose": torch.as_tensor(goal[-1], dtype=torch.float32)}, []))
    if policy is not None:
        policy.reset()
        policy.seed = seed
        policy.choices = {"elite_mean": 0, "best_sample": 0}
        if episode.support is not None:
            policy.set_support(episode.support)
    frame = downsample_pixels(td["pixels"], shrink)
    executed, imagined, poses = [frame.clone()], [frame.float() / 255.0], [env.object_pose()]
    replan_ms = []
    td["is_init"] = torch.ones(1, dtype=torch.bool)
    for k in range(len(goal)):
        if policy is None:  # no-motion: the object stays where it is
            executed.append(executed[-1]), imagined.append(imagined[-1]), poses.append(poses[-1])
            continue
        td["goal_pixels"] = episode.goal_images[k]  # tracking: reference image k; re-positioning: the goal
        t = time.perf_counter()
        td = policy(td)
        replan_ms.append(1e3 * (time.perf_counter() - t))
        if stop_early and bool(td["mpc_stop"].any()):
            # the model predicts that its best push makes things worse than staying put: the episode
            # ends (MPC's no-op). A tie (pixel L2 is flat while the object and the goal do not overlap)
            # keeps pushing.
            stopped_at = k
            break
        td = env.step(td)["next"]
        td["is_init"] = torch.zeros(1, dtype=torch.bool)
        executed_pushes += 1
        executed.append(downsample_pixels(td["pixels"], shrink)), imagined.append(policy.last_imagined)
        poses.append(env.object_pose())
    for _ in range(len(poses) - 1, len(goal)):  # stopped early: the object stays
        executed.append(executed[-1]), imagined.append(imagined[-1]), poses.append(poses[-1])
    poses_np = np.stack(poses)
    if task == "reposition":
        dist = np.linalg.norm(poses_np[:, :2] - goal[-1, :2], axis=-1) * 1e3  # every step vs the goal
        errors = {"final_mm": float(dist[-1]), "initial_mm": float(dist[0]), "min_mm": float(dist.min()),
                  "yaw_deg": abs(math.degrees(_wrap(poses_np[-1, 2] - goal[-1, 2]))), "errors_mm": dist.tolist()}
    else:
        dist = np.linalg.norm(poses_np[1:, :2] - goal[:, :2], axis=-1) * 1e3  # after push k vs reference k
        errors = {"mean_mm": float(dist.mean()), "final_mm": float(dist[-1]), "errors_mm": dist.tolist(),
                  "yaw_deg": abs(math.degrees(_wrap(poses_np[-1, 2] - goal[-1, 2])))}
    goal_video = downsample_pixels(episode.goal_images, shrink)
    return {
        "seed": seed, "object_id": episode.object_id, "start_pose": episode.start_pose.tolist(),
        "goal_pose": goal[-1].tolist(), "final_pose": poses_np[-1].tolist(), **errors,
        "pushes": executed_pushes, "stopped_at": stopped_at,
        "replans": len(replan_ms),
        "executed_plan": dict(policy.choices) if policy is not None else {"elite_mean": 0, "best_sample": 0},
        "ms_per_replan": float(np.mean(replan_ms)) if replan_ms else 0.0,
        "wall_s": time.perf_counter() - t0,
        "_video": {"executed": torch.stack(executed), "imagined": torch.stack(imagined),
                   "goal": torch.cat([goal_video[:1], goal_video])},
    }


# ------------------------------------------------------------------------------------ reporting


def _aggregate(task: str, episodes: list[dict[str, Any]]) -> dict[str, Any]:
    from evf_rl.evaluation.statistics import bootstrap_ci

    final = np.array([e["final_mm"] for e in episodes], dtype=float)
    out: dict[str, Any] = {"episodes": episodes, "num_episodes": len(episodes)}
    if len(final) >= 2:
        key = final if task == "reposition" else np.array([e["mean_mm"] for e in episodes], dtype=float)
        out["mean_ci"] = list(bootstrap_ci(key)[1:])
        out["median_ci"] = list(bootstrap_ci(key, statistic="median")[1:])
    # the error after each push (re-positioning: index 0 is the start), for the curve over pushes
    per_push = np.array([e["errors_mm"] for e in episodes], dtype=float)
    out["mean_mm_per_push"] = per_push.mean(axis=0).tolist()
    if task == "reposition":
        out.update(mean_mm=float(final.mean()), median_mm=float(np.median(final)))
        out["mean_yaw_deg"] = float(np.mean([e["yaw_deg"] for e in episodes]))
    else:
        over_time = np.array([e["mean_mm"] for e in episodes], dtype=float)
        out.update(mean_mm=float(over_time.mean()), final_mm=float(final.mean()),
                   median_mm=float(np.median(over_time)), median_final_mm=float(np.median(final)))
    replans = [e["ms_per_replan"] for e in episodes if e["replans"]]
    out["ms_per_replan"] = float(np.mean(replans)) if replans else 0.0
    out["ms_per_episode"] = float(1e3 * np.mean([e["wall_s"] for e in episodes]))
    return out


def _markdown(results: dict[str, Any]) -> str:
    lines = ["# Visual MPC on the pushing benchmark (paper Table 1 layout)", ""]
    order = {m: i for i, m in enumerate(CONTROL_METHODS)}
    for task, title, types in (("reposition", "Re-positioning", (("mean", "mean_mm"), ("median", "median_mm"))),
                               ("track", "Trajectory tracking", (("mean", "mean_mm"), ("final", "final_mm")))):
        block = results.get("results", {}).get(task)
        if not block:
            continue
        labels = sorted({m for split in block.values() for m in split["methods"]},
                        key=lambda m: (order.get(m.split(" ")[0], 99), m))
        what = "final position error" if task == "reposition" else "mean over time / final offset"
        lines += [f"**{title}** (mm; {what})",
                  "", "| Method | Type | Seen | Unseen |", "|---|---|---|---|"]
        for label in labels:
            for name, key in types:
                cells = []
                for split in ("seen", "unseen"):
                    entry = block.get(split, {}).get("methods", {}).get(label)
                    ci = None if entry is None else entry.get({"mean": "mean_ci", "median": "median_ci"}.get(name, ""))
                    cells.append("–" if entry is None else f"{entry[key]:.1f}"
                                 + (f" [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else ""))
                lines.append(f"| {label} | {name} | {cells[0]} | {cells[1]} |")
        lines.append("")
        lines.append("Brackets: 95 % bootstrap interval over episodes.")
        lines.append("")
        for split, entry in sorted(block.items()):
            comp = entry.get("comparisons") or {}
            ref = comp.get("reference")
            rows = [(label, c) for label, c in comp.items() if label != "reference"]
            if rows:
                lines += [f"*{title}, {split}: each method against {ref} on the same episodes* (paired 95 % "
                          "bootstrap intervals; a ratio below 1 is a smaller final error)", "",
                          f"| Method | mean final error / {ref}'s | difference (mm) |", "|---|---|---|"]
                lines += [f"| {label} | {c['ratio']:.2f} [{c['ratio_ci'][0]:.2f}, {c['ratio_ci'][1]:.2f}] | "
                          f"{c['diff_mm']:+.1f} [{c['diff_ci'][0]:+.1f}, {c['diff_ci'][1]:+.1f}] |" for label, c in rows]
                lines.append("")
            curves = {m: v["mean_mm_per_push"] for m, v in entry["methods"].items() if v.get("mean_mm_per_push")}
            if curves and task == "reposition":
                n = max(len(c) for c in curves.values())
                lines += [f"*{title}, {split}: mean distance to the goal (mm) after each push*", "",
                          "| Method | " + " | ".join("start" if i == 0 else str(i) for i in range(n)) + " |",
                          "|---|" + "---|" * n]
                lines += [f"| {m} | " + " | ".join(f"{x:.1f}" for x in c) + " |" for m, c in curves.items()]
                lines.append("")
        for split, entry in sorted(block.items()):
            s = entry["settings"]
            n = {m: v["num_episodes"] for m, v in entry["methods"].items()}
            ms = ", ".join(f"{m} {v['ms_per_replan']:.0f} ms/replan" for m, v in entry["methods"].items()
                           if v["ms_per_replan"])
            lines.append(
                f"*{title}, {split}*: seeds {entry['seeds']}, {s['objects_per_seed']} object(s) per seed, episodes "
                f"{n}; CEM {s['num_candidates']} candidates, top {s['top_k']}, {s['optim_steps']} iteration(s), "
                f"horizon {s['planning_horizon']} push(es); "
                + (f"up to {s['max_pushes']} pushes"
                   + (" (stop when the best push is predicted to hurt)" if s.get("stop_early") else "")
                   + (f", goal {s['goal_pushes']} random push(es) away" if s.get("goal_pushes")
                      else f", goal {1e3 * s['goal_distance']:.0f} mm away")
                   if task == "reposition" else f"reference video of {s['track_pushes']} pushes")
                + f"; {entry['support_source']}; image {entry['image_size']} px (rendered at {s['render_size']})"
                + (" (quick budget)" if s.get("quick") else "") + (f"; {ms}" if ms else "") + ".")
        lines.append("")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ entry point


@locked_output("evf-rl plan")
def run_control(
    *,
    runs: Sequence[str | os.PathLike] = (),
    task: Literal["reposition", "track"] = "reposition",
    split: Literal["seen", "unseen"] = "unseen",
    seeds: int = 5,
    out: str | os.PathLike,
    methods: Sequence[str] | None = None,
    data: str | os.PathLike | None = None,
    quick: bool = False,
    seed: int = 0,
    num_candidates: int = 200,
    top_k: int = 10,
    optim_steps: int = 3,
    max_pushes: int = 5,
    planning_horizon: int = 1,
    objects_per_seed: int = 4,
    goal_distance: float = 0.09,
    goal_pushes: int = 0,
    support_modes: Sequence[str] = ("dataset",),
    track_pushes: int = 10,
    stop_early: bool = True,
    support_size: int | None = None,
    support_length: int | None = None,
    image_size: int | None = None,
    render_size: int | None = None,
    catalogue: str = "omnipush-sim",
    device: str | torch.device | None = None,
    progress: bool | None = None,
    make_env: Callable[..., Any] | None = None,
) -> dict[str, Any]:
    """Runs the re-positioning or tracking task for every method; writes results and GIFs to ``out``.

    Args:
        runs: run directories (``evf-rl train --out``); each gives ``"EVF"`` or ``"SAVP"`` by the
            checkpoint's model kind (labels get the run name when a kind repeats).
        task: ``"reposition"`` or ``"track"``.
        split: objects of the catalogue's ``"seen"`` or ``"unseen"`` split.
        seeds: number of seeds (``seed, seed + 1, ...``); each draws ``objects_per_seed`` objects
            and their start/goal poses.
        out: output directory.
        methods: subset of ``"no-motion"``, ``"SAVP"``, ``"EVF"``, ``"simulator"`` (or run labels);
            default all (SAVP/EVF only where a run provides them).
        data: a dataset directory of the same catalogue: EVF's support clips are drawn from it and
            objects are restricted to the split's objects it holds; without it the support comes
            from random pushes recorded by the env before the episode.
        quick: a tiny budget for demos and tests: every budget argument left at its default becomes
            16 candidates, top 4, 1 iteration, 2 pushes, 1 object per seed, 2 reference pushes.
        seed: base seed (objects, poses, support, planner).
        num_candidates: CEM candidates (paper 200).
        top_k: CEM elites (paper 10).
        optim_steps: CEM iterations per replan.
        max_pushes: executed pushes per re-positioning episode.
        planning_horizon: pushes per plan.
        objects_per_seed: objects drawn per seed.
        goal_distance: re-positioning goal distance (m).
        goal_pushes: ``n > 0``: the goal is where ``n`` random pushes take the object instead.
        support_modes: EVF support sets, one method row each (see :class:`ControlSettings`):
            ``"dataset"``, ``"online"``, ``"none"``.
        track_pushes: pushes of the tracking reference video.
        stop_early: re-positioning episodes end once the model predicts that its best push is worse
            than not pushing.
        support_size: EVF support clips (default: the run's training value).
        support_length: frames per support clip (default: the run's training value).
        image_size: frame size without any run (default 64); must match the runs' models.
        render_size: simulator rendering size (see :class:`ControlSettings`).
        catalogue: object catalogue.
        device: model device (default CUDA when available).
        progress: tqdm bar over episodes (None: only on a TTY).
        make_env: ``make_env(image_size=...) -> PushingEnv`` (tests may inject a smaller env).

    Returns:
        The results dict written to ``out/results.json`` (this call's ``task`` and ``split`` under
        ``"methods"`` and ``"summary"``; every task/split in ``out`` under ``"results"``), with
        ``"files"``.

    Examples:
        >>> res = run_control(task="reposition", split="unseen", seeds=1, out="runs/control",
        ...                   methods=("no-motion", "simulator"), quick=True)  # doctest: +SKIP
        >>> res["summary"]["simulator"]["median_mm"] < res["summary"]["no-motion"]["median_mm"]  # doctest: +SKIP
        True

    Reference: EVF §Real World Pushing, Table 1 (5 seeds; mean/median; mean over time/final offset).
    """
    from tqdm.auto import tqdm

    from evf_rl.envs.objects import catalogue as get_catalogue
    from evf_rl.envs.pushing_env import PushingEnv
    from evf_rl.checkpoints import resolve_device

    if task not in CONTROL_TASKS:
        raise ValueError(f"task: expected one of {CONTROL_TASKS}, got {task!r}")
    if split not in ("seen", "unseen"):
        raise ValueError(f"split: expected 'seen' or 'unseen', got {split!r}")
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    bad = [m for m in support_modes if m not in ("dataset", "online", "none")]
    if bad or not support_modes:
        raise ValueError(f"support_modes: expected a non-empty subset of 'dataset', 'online', 'none', got {list(support_modes)}")
    t_all = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dev = resolve_device(device)
    settings = ControlSettings(num_candidates=num_candidates, top_k=top_k, optim_steps=optim_steps,
                               planning_horizon=planning_horizon, max_pushes=max_pushes,
                               objects_per_seed=objects_per_seed, goal_distance=goal_distance, goal_pushes=goal_pushes,
                               track_pushes=track_pushes, stop_early=stop_early, support_size=support_size,
                               support_length=support_length, render_size=render_size, quick=quick,
                               support_modes=tuple(support_modes))
    if quick:
        left = {k: v for k, v in _QUICK.items() if getattr(settings, k) == getattr(_DEFAULTS, k)}
        settings = replace(settings, **left)

    all_methods = _with_support_modes(_select_methods(runs, methods, device=dev), settings.support_modes)
    model_sizes = {m.model.image_size for m in all_methods if m.model is not None}
    if len(model_sizes) > 1:
        raise ValueError(f"the runs' models have different image sizes {sorted(model_sizes)}")
    S = next(iter(model_sizes)) if model_sizes else (image_size or 64)
    if image_size is not None and image_size != S:
        raise ValueError(f"image_size={image_size} does not match the models' image size {S}")

    ids = get_catalogue(catalogue).split(split)
    dataset = None
    if data is not None:
        dataset = _support_dataset(data, catalogue=catalogue, split=split, image_size=S)
        if settings.render_size is None:  # render as the dataset was rendered, then area-downsample like it
            settings = replace(settings, render_size=dataset.stored_image_size)
        ids = [i for i in ids if i in set(dataset.object_ids)]
        if not ids:
            raise ValueError(f"{data}: holds none of the {split!r} objects of {catalogue!r}")
    evf = [m for m in all_methods if m.model is not None and m.model.kind == "evf"]
    sup_size = {m.label: settings.support_size or int(m.config.get("data", {}).get("support_size", 5)) for m in evf}
    sup_len = {m.label: settings.support_length or int(m.config.get("data", {}).get("support_length", 12)) for m in evf}
    support_source = "no support"
    if evf:
        given = "dataset clips" if dataset is not None else "env pushes"
        support_source = "EVF support: " + ", ".join(
            {"dataset": given, "online": "online (the episode's own pushes)", "none": "none (c = 0)"}[mode]
            for mode in settings.support_modes)

    if settings.render_size is None:  # the default dataset is rendered at 64 px (smaller models downsample it)
        settings = replace(settings, render_size=64 if S < 64 and 64 % S == 0 else S)
    R = settings.render_size
    if R % S:
        raise ValueError(f"render_size={R} must be a multiple of the models' image size {S}")
    k = R // S
    env = PushingEnv(image_size=R, catalogue=catalogue) if make_env is None else make_env(image_size=R)
    seed_list = [seed + i for i in range(seeds)]
    plan = [(s, oid) for s in seed_list for oid in _choose_objects(ids, seed=s, split=split,
                                                                   count=settings.objects_per_seed)]
    policies: dict[str, Any] = {}
    episodes: dict[str, list[dict[str, Any]]] = {m.label: [] for m in all_methods}
    videos: dict[str, dict[str, torch.Tensor]] = {}
    try:
        env.set_object(plan[0][1])
        for m in all_methods:
            policies[m.label] = _policy(m, settings=settings, image_size=S, device=dev,
                                        support_length=sup_len.get(m.label, 10))
        bar = tqdm(total=len(plan) * len(all_methods), desc=f"plan {task}/{split}", unit="episode",
                   disable=False if progress else None if progress is None else True)
        for s, oid in plan:
            env.set_object(oid)
            base = _make_episode(env, task=task, seed=s, oid=oid, settings=settings, k=k)
            for m in all_methods:
                episode = base
                if m.label in sup_size and m.support_mode == "dataset":
                    rng = np.random.default_rng(_seed(s, oid, 4))
                    if dataset is not None:
                        support = _dataset_support(dataset, oid, size=sup_size[m.label], length=sup_len[m.label],
                                                   rng=rng)
                    else:
                        support = _record_support(env, size=sup_size[m.label], length=sup_len[m.label], rng=rng,
                                                  k=k)
                    episode = replace(base, support=support)
                result = _run_episode(policies[m.label], episode, env=env, task=task, seed=_seed(s, oid, 5),
                                      stop_early=settings.stop_early and task == "reposition", shrink=k)
                video = result.pop("_video")
                videos.setdefault(m.label, video)
                episodes[m.label].append(result)
                bar.update(1)
                bar.set_postfix(method=m.label, final_mm=f"{result['final_mm']:.1f}")
        bar.close()
    finally:
        for policy in policies.values():
            if policy is not None and policy.simulator is not None:
                policy.simulator.close()
        env.close()

    entry = {"task": task, "split": split, "seeds": seed_list, "settings": asdict(settings),
             "protocol": _PROTOCOL,
             "support_source": support_source, "support": {"size": sup_size, "length": sup_len},
             "image_size": S, "catalogue": catalogue, "data": str(data) if data is not None else None,
             "device": str(dev), "objects": sorted({oid for _, oid in plan}),
             "methods": {m.label: {**_aggregate(task, episodes[m.label]),
                                   "run": str(m.run) if m.run is not None else None, "base": m.base}
                         for m in all_methods},
             "wall_s": time.perf_counter() - t_all}
    entry["comparisons"] = _comparisons(entry["methods"])
    return _write_results(out, entry, videos)


def _with_support_modes(methods: list[_Method], modes: Sequence[str]) -> list[_Method]:
    """Each EVF method once per support mode (labels ``EVF``, ``EVF (online)``, ``EVF (no support)``)."""
    suffix = {"dataset": "", "online": " (online)", "none": " (no support)"}
    out = []
    for m in methods:
        if m.model is not None and m.model.kind == "evf":
            out += [replace(m, label=m.label + suffix[mode], support_mode=mode) for mode in modes]
        else:
            out.append(m)
    return out


def _comparisons(methods: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Every method against SAVP on the same episodes: mean-error ratio and difference, paired CIs."""
    from evf_rl.evaluation.statistics import paired_bootstrap_ci, paired_ratio_ci

    base = next((label for label, v in methods.items() if v.get("base") == "SAVP"), None)
    if base is None:
        return {}
    ref = [e["final_mm"] for e in methods[base]["episodes"]]
    out: dict[str, Any] = {"reference": base}
    for label, v in methods.items():
        final = [e["final_mm"] for e in v["episodes"]]
        if label == base or len(final) != len(ref) or len(ref) < 2:
            continue
        ratio, lo, hi = paired_ratio_ci(final, ref) if sum(ref) > 0 else (math.nan, math.nan, math.nan)
        diff = paired_bootstrap_ci(final, ref)
        out[label] = {"ratio": ratio, "ratio_ci": [lo, hi], "diff_mm": diff.mean, "diff_ci": [diff.ci_low, diff.ci_high]}
    return out


def _select_methods(runs: Sequence[str | os.PathLike], methods: Sequence[str] | None, *, device: torch.device
                    ) -> list[_Method]:
    """no-motion, the runs' models and the simulator, restricted to ``methods`` (labels or kinds)."""
    available = [_Method("no-motion", "no-motion")] + _methods_from_runs(runs, device=device) + \
        [_Method("simulator", "simulator")]
    if methods is None:
        return available
    wanted = list(methods)
    missing = [w for w in wanted if not any(w in (m.label, m.base) for m in available)]
    if missing:
        raise ValueError(f"methods {missing} are not available (have {[m.label for m in available]}; "
                         f"SAVP/EVF need a run directory in runs=)")
    return [m for m in available if m.label in wanted or m.base in wanted]


def _support_dataset(data: str | os.PathLike, *, catalogue: str, split: str, image_size: int) -> Any:
    """The dataset EVF's support clips come from (checked against the task's catalogue and size)."""
    from evf_rl.data import EpisodicDataset
    from evf_rl.data.shards import read_manifest

    name = read_manifest(Path(data)).get("catalogue")
    if name is not None and name != catalogue:
        raise ValueError(f"{data}: dataset of catalogue {name!r}, but the control task uses {catalogue!r}")
    try:
        return EpisodicDataset(data, split=split, clip_length=2, support_size=0, support_length=1,
                               with_actions=True, image_size=image_size)
    except ValueError as err:
        raise ValueError(f"{data}: cannot serve {split!r} objects at {image_size} px for EVF support clips "
                         f"({err})") from err


def _write_results(out: Path, entry: dict[str, Any], videos: dict[str, dict[str, torch.Tensor]]) -> dict[str, Any]:
    """Writes one task/split's GIFs, and ``results.json`` / ``results.md`` merged with earlier ones."""
    from evf_rl.evaluation.plots import video_grid_gif

    task, split = entry["task"], entry["split"]
    files: dict[str, str] = {}
    gifs = {label: out / f"{task}_{split}_{_slug(label)}.gif" for label in videos}
    curve = out / f"{task}_{split}_per_push.png"
    files.update({f"gif:{label}": str(path) for label, path in gifs.items()})
    if task == "reposition":
        files["curve"] = str(curve)
    json_path, md_path = out / "results.json", out / "results.md"
    merged: dict[str, Any] = {"results": {}}
    if json_path.is_file():
        try:
            merged["results"] = json.loads(json_path.read_text()).get("results", {})
        except (ValueError, OSError):
            logger.warning("%s: unreadable, overwritten", json_path)
    merged["results"].setdefault(task, {})[split] = entry
    summary = {label: {k: v[k] for k in ("mean_mm", "median_mm", "final_mm", "ms_per_replan") if k in v}
               for label, v in entry["methods"].items()}
    files.update(results=str(json_path), table=str(md_path))
    result = {**entry, "summary": summary, "files": files, "results": merged["results"]}
    atomic_write_text(json_path, json.dumps(result, indent=2))  # the numbers first, then the pictures
    atomic_write_text(md_path, _markdown(result))
    logger.info("control %s/%s: %s", task, split, summary)
    for label, video in videos.items():
        try:
            video_grid_gif({"executed": video["executed"], "imagined": video["imagined"], "goal": video["goal"]},
                           gifs[label], fps=2.0)
        except Exception as err:  # noqa: BLE001 - a picture never costs the results
            logger.warning("control GIF %s not written: %s", gifs[label], err)
    if task == "reposition":
        try:
            _plot_per_push(entry, curve)
        except Exception as err:  # noqa: BLE001
            logger.warning("control curve %s not written: %s", curve, err)
    return result


def _plot_per_push(entry: dict[str, Any], path: Path) -> None:
    """The mean distance to the goal after each push, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for label, v in entry["methods"].items():
        curve = v.get("mean_mm_per_push")
        if curve:
            ax.plot(range(len(curve)), curve, marker="o", label=f"{label} (n={v['num_episodes']})")
    ax.set_xlabel("pushes executed")
    ax.set_ylabel("mean distance to the goal (mm)")
    ax.set_title(f"re-positioning, {entry['split']} objects")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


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
