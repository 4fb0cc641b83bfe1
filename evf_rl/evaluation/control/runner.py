"""The MPC loop and :func:`run_control`: methods from runs, episodes, policies, results."""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType

from evf_rl.utils.io import atomic_torch_save
from evf_rl.checkpoints import resolve_device
from evf_rl.data import EpisodicDataset
from evf_rl.data.shards import read_manifest
from evf_rl.envs.objects import catalogue as get_catalogue
from evf_rl.evaluation.control.episodes import Episode, choose_objects, episode_seed, make_episode, record_support
from evf_rl.evaluation.control.report import (
    aggregate_episodes,
    episode_protocol,
    refuse_other_episodes,
    write_results,
)
from evf_rl.evaluation.control.settings import CONTROL_TASKS, ControlSettings, PlanSettings, protocol_text
from evf_rl.evaluation.methods import Method as _Method
from evf_rl.evaluation.methods import methods_from_runs
from evf_rl.utils.pixels import downsample_pixels

# ------------------------------------------------------------------------------------ methods


def _plan_bases(kind: str | None, algorithm: str, run: Path) -> list[str]:
    """plan's method of a run: the model kind (a meta-trained SAVP plans as SAVP)."""
    if kind not in ("evf", "savp", "oracle"):
        raise ValueError(f"{run}: cannot plan with model kind {kind!r} (expected 'evf', 'savp' or 'oracle')")
    return [{"evf": "EVF", "savp": "SAVP", "oracle": "oracle"}[kind]]


def _methods_from_runs(runs: Sequence[str | os.PathLike], *, device: torch.device) -> list[_Method]:
    return methods_from_runs(runs, device=device, bases=_plan_bases)


# ------------------------------------------------------------------------------------ MPC loop


def _policy(method: _Method, *, settings: ControlSettings, image_size: int, device: torch.device,
            support_length: int = 10, candidate_batch: int | None = None) -> Any:
    """The method's :class:`~evf_rl.modules.planners.VisualMPCPolicy` (None for no-motion)."""
    # lazy: the planners load MuJoCo and dm_control (push starts), needed only when an episode runs
    from evf_rl.modules.planners import CEMSettings, SupportSet, VisualMPCPolicy

    if method.base == "no-motion":
        return None
    planner = CEMSettings(planning_horizon=settings.planning_horizon, optim_steps=settings.optim_steps,
                          num_candidates=settings.num_candidates, top_k=settings.top_k,
                          candidate_batch="auto" if candidate_batch is None else candidate_batch)
    budget = dict(planner=planner, noop_check=settings.stop_early, cost=settings.cost)
    if method.base == "simulator":
        return VisualMPCPolicy.simulator_ceiling(image_size=image_size, render_size=settings.render_size, **budget)
    latent = ExplorationType.RANDOM if settings.z_mode == "sample" else ExplorationType.DETERMINISTIC
    support = SupportSet(online=method.support_mode == "online", length=support_length)
    return VisualMPCPolicy(method.model, support=support, latent_exploration=latent, device=device, **budget)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _run_episode(policy: Any, episode: Episode, *, env: Any, task: str, seed: int, stop_early: bool,
                 shrink: int = 1) -> dict[str, Any]:
    """One episode: the policy sees the env's observation (images, its own pusher) and pushes."""
    t0 = time.perf_counter()
    stopped_at, out_of_view = None, False
    executed_pushes = 0
    goal = episode.goal_poses
    td = env.reset(TensorDict({"object_id": torch.tensor(episode.object_id),
                               "init_object_pose": torch.as_tensor(episode.start_pose, dtype=torch.float32),
                               "goal_pose": torch.as_tensor(goal[-1], dtype=torch.float32)}, []))
    if policy is not None:
        policy.reset()
        policy.seed = seed
        policy.choices = {"elite_mean": 0, "best_sample": 0}
        lost_before = policy.out_of_view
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
        lost = policy.out_of_view > lost_before
        if lost or (stop_early and bool(td["mpc_stop"].any())):
            # the model predicts that its best push makes things worse than staying put: the episode
            # ends (MPC's no-op). A tie (pixel L2 is flat while the object and the goal do not overlap)
            # keeps pushing. An object out of view leaves a learned model nothing to plan from: the
            # episode ends there too, the object where it was pushed.
            stopped_at, out_of_view = k, lost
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
        "pushes": executed_pushes, "stopped_at": stopped_at, "out_of_view": out_of_view,
        "replans": len(replan_ms),
        "executed_plan": dict(policy.choices) if policy is not None else {"elite_mean": 0, "best_sample": 0},
        "ms_per_replan": float(np.mean(replan_ms)) if replan_ms else 0.0,
        "wall_s": time.perf_counter() - t0,
        "_video": {"executed": torch.stack(executed), "imagined": torch.stack(imagined),
                   "goal": torch.cat([goal_video[:1], goal_video])},
    }


# ------------------------------------------------------------------------------------ entry point


def run_control(settings: PlanSettings | None = None, /, *, make_env: Callable[..., Any] | None = None,
                **overrides: Any) -> dict[str, Any]:
    """Runs the re-positioning or tracking task for every method; writes results and GIFs to ``out``.

    Args:
        settings: the task, the methods and the protocol (:class:`PlanSettings`; its fields document
            every option). Without it, the keyword ``overrides`` build one (``out`` is required).
        make_env: ``make_env(image_size=...) -> PushingEnv`` (tests may inject a smaller env).
        **overrides: fields of :class:`PlanSettings` replacing those of ``settings``.

    Returns:
        The results dict written to ``out/results.json`` (this call's ``task`` and ``split`` under
        ``"methods"`` and ``"summary"``; every task/split in ``out`` under ``"results"``), with
        ``"files"``.

    Raises:
        ValueError: a setting is out of range, or the runs, data and settings do not fit together.

    Examples:
        >>> res = run_control(task="reposition", split="unseen", seeds=1, out="runs/control",
        ...                   methods=("no-motion", "simulator"), quick=True)  # doctest: +SKIP
        >>> res["summary"]["simulator"]["median_mm"] < res["summary"]["no-motion"]["median_mm"]  # doctest: +SKIP
        True

    Reference: EVF §Real World Pushing, Table 1 (5 seeds; mean/median; mean over time/final offset).
    """
    s = PlanSettings(**overrides) if settings is None else replace(settings, **overrides)
    _check(s)
    if s.threads is not None:
        torch.set_num_threads(s.threads)
    return _run(s, make_env)  # out's lock is held only while the results are merged and written


def _check(s: PlanSettings) -> None:
    if s.task not in CONTROL_TASKS:
        raise ValueError(f"task: expected one of {CONTROL_TASKS}, got {s.task!r}")
    if s.split not in ("seen", "unseen"):
        raise ValueError(f"split: expected 'seen' or 'unseen', got {s.split!r}")
    if s.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {s.seeds}")
    if s.candidate_batch is not None and s.candidate_batch < 1:
        raise ValueError(f"candidate_batch must be None or >= 1, got {s.candidate_batch}")
    bad = [m for m in s.support_modes if m not in ("dataset", "online", "none")]
    if bad or not s.support_modes:
        raise ValueError(f"support_modes: expected a non-empty subset of 'dataset', 'online', 'none', "
                         f"got {list(s.support_modes)}")


def _model_size(methods: list[_Method], image_size: int | None) -> int:
    sizes = {m.model.image_size for m in methods if m.model is not None}
    if len(sizes) > 1:
        raise ValueError(f"the runs' models have different image sizes {sorted(sizes)}")
    size = next(iter(sizes)) if sizes else (image_size or 64)
    if image_size is not None and image_size != size:
        raise ValueError(f"image_size={image_size} does not match the models' image size {size}")
    return size


def _support_plan(methods: list[_Method], protocol: ControlSettings, dataset: Any
                  ) -> tuple[dict[str, int], dict[str, int], str]:
    """EVF methods' support clip count and length (the run's training values unless set), and a label."""
    evf = [m for m in methods if m.model is not None and m.model.kind == "evf"]
    size = {m.label: protocol.support_size or int(m.config.get("data", {}).get("support_size", 5)) for m in evf}
    length = {m.label: protocol.support_length or int(m.config.get("data", {}).get("support_length", 12))
              for m in evf}
    source = "no support"
    if evf:
        given = "dataset clips" if dataset is not None else "env pushes"
        source = "EVF support: " + ", ".join(
            {"dataset": given, "online": "online (the episode's own pushes)", "none": "none (c = 0)"}[mode]
            for mode in protocol.support_modes)
    return size, length, source


@dataclass
class _Call:
    """What one :func:`run_control` call plans: the protocol, methods, frame sizes, support and episodes."""

    protocol: ControlSettings  # its render_size resolved
    methods: list[_Method]
    image_size: int  # S, the models' frame size
    shrink: int  # render size / S
    dataset: Any  # EVF's support clips (None: recorded env pushes)
    support_size: dict[str, int]  # EVF label -> M
    support_length: dict[str, int]  # EVF label -> T_s
    support_source: str
    plan: list[tuple[int, int]]  # (seed, object id) of every episode
    drawn: dict[str, Any]  # which episodes these are (what merge_entries compares)
    run_of: dict[str, str | None]  # label -> run directory


def _run(s: PlanSettings, make_env: Callable[..., Any] | None) -> dict[str, Any]:
    """:func:`run_control` once its settings are checked."""
    # lazy: MuJoCo and dm_control load only when a simulation runs
    from evf_rl.envs.pushing_env import PushingEnv

    t_all = time.perf_counter()
    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    dev = resolve_device(s.device)
    call = _prepare(s, dev)
    R = call.protocol.render_size
    env = PushingEnv(image_size=R, catalogue=s.catalogue) if make_env is None else make_env(image_size=R)
    if not s.overwrite:  # before hours of planning, not after
        refuse_other_episodes(out, call.drawn, runs=call.run_of)
    # every finished episode goes to a journal, so that a call stopped part-way resumes where it stopped
    journal = out / f".plan-journal-{_journal_key(call.drawn, call.methods)}.pt"
    done = torch.load(journal, weights_only=False) if journal.exists() else {"episodes": {}, "videos": {}}
    _run_episodes(s, call, env=env, device=dev, done=done, journal=journal)

    episodes = {m.label: [done["episodes"][m.label][f"{sd}:{oid}"] for sd, oid in call.plan] for m in call.methods}
    entry = {**call.drawn, "protocol": protocol_text(call.protocol.cost),
             "support_source": call.support_source,
             "support": {"size": call.support_size, "length": call.support_length},
             "device": str(dev),
             "methods": {m.label: {**aggregate_episodes(s.task, episodes[m.label]),
                                   "run": call.run_of[m.label], "base": m.base}
                         for m in call.methods},
             "wall_s": time.perf_counter() - t_all}
    written = write_results(out, entry, {m.label: done["videos"][m.label] for m in call.methods},
                            replace=s.overwrite)
    journal.unlink(missing_ok=True)
    return written


def _prepare(s: PlanSettings, dev: torch.device) -> _Call:
    """The call's protocol and methods, the models' frame size and the render size, EVF's support plan, and
    the episodes it draws."""
    protocol = s.protocol()
    available = _available_methods(s.runs, device=dev)
    all_methods = _with_support_modes(_select_methods(available, s.methods), protocol.support_modes)
    # the frame size of the chosen models, else of all the runs given (a simulator-only call beside them)
    S = _model_size(all_methods if any(m.model is not None for m in all_methods) else available, s.image_size)
    ids = get_catalogue(s.catalogue).split(s.split)
    dataset = None
    if s.data is not None:
        dataset = _support_dataset(s.data, catalogue=s.catalogue, split=s.split, image_size=S)
        if protocol.render_size is None:  # render as the dataset was rendered, then area-downsample like it
            protocol = replace(protocol, render_size=dataset.stored_image_size)
        ids = [i for i in ids if i in set(dataset.object_ids)]
        if not ids:
            raise ValueError(f"{s.data}: holds none of the {s.split!r} objects of {s.catalogue!r}")
    sup_size, sup_len, support_source = _support_plan(all_methods, protocol, dataset)
    if protocol.render_size is None:  # the default dataset is rendered at 64 px (smaller models downsample it)
        protocol = replace(protocol, render_size=64 if S < 64 and 64 % S == 0 else S)
    R = protocol.render_size
    if R % S:
        raise ValueError(f"render_size={R} must be a multiple of the models' image size {S}")
    seed_list = [s.seed + i for i in range(s.seeds)]
    plan = [(sd, oid) for sd in seed_list for oid in choose_objects(ids, seed=sd, split=s.split,
                                                                    count=protocol.objects_per_seed)]
    drawn = {"task": s.task, "split": s.split, "seeds": seed_list, "settings": asdict(protocol),
             "image_size": S, "catalogue": s.catalogue, "data": str(s.data) if s.data is not None else None,
             "objects": sorted({oid for _, oid in plan})}
    return _Call(protocol=protocol, methods=all_methods, image_size=S, shrink=R // S, dataset=dataset,
                 support_size=sup_size, support_length=sup_len, support_source=support_source, plan=plan,
                 drawn=drawn, run_of={m.label: None if m.run is None else str(m.run) for m in all_methods})


def _run_episodes(s: PlanSettings, call: _Call, *, env: Any, device: torch.device, done: dict[str, Any],
                  journal: Path) -> None:
    """Every method on every episode not in ``done`` (an earlier, stopped call's), each result journalled into
    ``done`` as it finishes; closes the policies' simulators and ``env``."""
    from tqdm.auto import tqdm

    policies: dict[str, Any] = {}
    try:
        env.set_object(call.plan[0][1])
        for m in call.methods:
            policies[m.label] = _policy(m, settings=call.protocol, image_size=call.image_size, device=device,
                                        support_length=call.support_length.get(m.label, 10),
                                        candidate_batch=s.candidate_batch)
        bar = tqdm(total=len(call.plan) * len(call.methods), desc=f"plan {s.task}/{s.split}", unit="episode",
                   disable=False if s.progress else None if s.progress is None else True)
        for sd, oid in call.plan:
            env.set_object(oid)
            base = make_episode(env, task=s.task, seed=sd, oid=oid, settings=call.protocol)
            for m in call.methods:
                if f"{sd}:{oid}" in done["episodes"].get(m.label, {}):  # finished by an earlier, stopped call
                    bar.update(1)
                    continue
                episode = _with_support(base, m, call, env=env, seed=sd, oid=oid)
                result = _run_episode(policies[m.label], episode, env=env, task=s.task,
                                      seed=episode_seed(sd, oid, 5),
                                      stop_early=call.protocol.stop_early and s.task == "reposition",
                                      shrink=call.shrink)
                done["videos"].setdefault(m.label, result.pop("_video"))
                done["episodes"].setdefault(m.label, {})[f"{sd}:{oid}"] = result
                atomic_torch_save(done, journal)
                bar.update(1)
                bar.set_postfix(method=m.label, final_mm=f"{result['final_mm']:.1f}")
        bar.close()
    finally:
        for policy in policies.values():
            if policy is not None and policy.simulator is not None:
                policy.simulator.close()
        env.close()


def _with_support(base: Episode, method: _Method, call: _Call, *, env: Any, seed: int, oid: int) -> Episode:
    """``base`` with the method's support set: an EVF method of the ``"dataset"`` mode gets clips of the object
    from the data, or pushes recorded by ``env``; the other methods plan without."""
    if method.label not in call.support_size or method.support_mode != "dataset":
        return base
    rng = np.random.default_rng(episode_seed(seed, oid, 4))
    size, length = call.support_size[method.label], call.support_length[method.label]
    if call.dataset is not None:
        support = call.dataset.support_videos(oid, size=size, length=length, generator=rng)
    else:
        support = record_support(env, size=size, length=length, rng=rng, k=call.shrink)
    return replace(base, support=support)


def _journal_key(drawn: dict[str, Any], methods: Sequence[_Method]) -> str:
    """A call's journal name: the episodes drawn (as :func:`merge_entries` compares them) and its methods."""
    what = [episode_protocol(drawn), [(m.label, str(m.run) if m.run is not None else None) for m in methods]]
    return hashlib.sha1(json.dumps(what, default=str).encode()).hexdigest()[:12]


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


def _available_methods(runs: Sequence[str | os.PathLike], *, device: torch.device) -> list[_Method]:
    """no-motion, the runs' models and the simulator."""
    return [_Method("no-motion", "no-motion")] + _methods_from_runs(runs, device=device) + \
        [_Method("simulator", "simulator")]


def _select_methods(available: list[_Method], methods: Sequence[str] | None) -> list[_Method]:
    """``available`` restricted to ``methods`` (labels or kinds)."""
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

    name = read_manifest(Path(data)).get("catalogue")
    if name is not None and name != catalogue:
        raise ValueError(f"{data}: dataset of catalogue {name!r}, but the control task uses {catalogue!r}")
    try:
        return EpisodicDataset(data, split=split, clip_length=2, support_size=0, support_length=1,
                               with_actions=True, image_size=image_size)
    except ValueError as err:
        raise ValueError(f"{data}: cannot serve {split!r} objects at {image_size} px for EVF support clips "
                         f"({err})") from err


