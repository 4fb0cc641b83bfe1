"""Time per replan and peak memory: VisualCEMPlanner against TorchRL's stock CEMPlanner.

Both planners drive a :class:`~evf_rl.envs.video_model_env.VideoModelEnv` over the same world model
(same start state, candidates, horizon and iterations; the stock planner wrapped in
``torch.no_grad()`` so that it does not build graphs); with ``--compile`` the visual planner's env
compiles the model's imagination step (``VideoModelEnv(compile=True)``), the stock planner's does not.
The visual planner runs with its defaults (``candidate_batch="auto"``: chunks of candidates on a
CPU) unless ``--candidate-batch`` is given.
Peak memory: each planner in a fresh subprocess (``--rounds`` times): one warm-up replan (a
compilation, if any), then the peak resident set is reset (``/proc/self/clear_refs``) and two replans
run; the peak RSS (``VmHWM``) minus the RSS just before them (on CUDA: ``torch.cuda.max_memory_allocated``
minus the memory allocated before). Time: one subprocess alternates the two planners (one warm-up
replan each, then ``--repeats`` timed ones), so both see the same interference, and compares the
fastest process CPU time per replan (one thread; on CUDA, synchronised wall time): on a shared
machine the minimum is the least disturbed measurement. The ratio line is
``time_ratio=<visual/stock> memory_ratio=<visual/stock> mode=<action mode>``.

With ``--paper-replan``, a line before it times one replan of
:class:`~evf_rl.modules.planners.VisualMPCPolicy` at the paper's budget (200 candidates, top 10, 3
iterations, a horizon of 2 pushes) with a 32 px ``cpu``-preset EVF model (ngf 8, FiLM, ConvLSTM
kernel 3, nef 16; untrained weights) on a :class:`~evf_rl.envs.PushingEnv` observation, the fastest of
``--repeats``: ``replan_s=<seconds>`` (process CPU seconds on one thread).

With ``--icem``, a last line compares sample efficiency on the same env and start state: the mean
final cost (minus the imagined return of the final plan, over ``--icem-seeds`` seeds) of plain CEM
with ``--candidates`` samples, and of iCEM (colored noise beta 2, 30 % of the elites kept, momentum
0.1) with 1/8, 1/6, 1/4, 1/3, 1/2 and all of them (elites scaled to the same share, at least 2);
``icem_sample_ratio=<the smallest share whose iCEM cost is at most CEM's>`` (1.0 if none is; ``>1``
printed as ``inf``). Each planner's cost is that of the plan it executes: CEM the elite mean's (the
paper's rule), iCEM its best sequence, with the mean scored in the last iteration (iCEM §3). The
cost of CEM's own best sample is printed beside them (``cem_best_sample``, not part of the ratio),
to show how much of the difference the execution rule alone makes.

On an untrained model every plan scores within 0.1 %, so that comparison says little. With
``--icem-run RUN --icem-data DIR`` it plans with a trained context-free run (e.g. SAVP) in push
mode on real problems instead: seed ``i`` starts from the 2 frames before a recorded push of the
``i``-th unseen object (a seeded push whose horizon stays inside one segment), with that push's
recorded outcome ``--horizon`` pushes later as the goal, and push starts ray-cast on the object's
mask as :class:`~evf_rl.modules.planners.VisualMPCPolicy` does.

Examples (a shared 2-core CPU: use one thread and a small model)::

    python benchmarks/bench_planner.py --threads 1                    # EVF model, 32 px, ngf 4, 200 candidates
    python benchmarks/bench_planner.py --threads 1 --action-mode push --horizon 2 --paper-replan
    python benchmarks/bench_planner.py --model toy --image-size 64
    python benchmarks/bench_planner.py --device cuda --image-size 64 --ngf 8 --action-mode push
    python benchmarks/bench_planner.py --action-mode push --horizon 2 --candidate-batch 50 --icem \
        --icem-run runs/savp-cpu --icem-data data/omnipush-sim --icem-seeds 8

Reference: EVF §Real World Pushing (200 candidates, 10 elites).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time

os.environ.setdefault("RL_WARNINGS", "0")


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _reset_peak_rss() -> bool:
    """Resets the peak resident set (Linux >= 4.0); False where it cannot."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _peak_rss_bytes() -> int:
    """``VmHWM``, the peak resident set since the last reset (else ``ru_maxrss``)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _build(args, *, compile: bool = False):
    import torch
    from tensordict import TensorDict

    from evf_rl.testing.toy import ToyVideoWorldModel
    from evf_rl.envs.video_model_env import VideoModelEnv

    torch.manual_seed(0)
    S = args.image_size
    if args.model == "toy":
        wm = ToyVideoWorldModel(image_size=S, context_dim=5, z_dim=8, hidden=16)
    else:
        from evf_rl.modules import make_world_model

        wm = make_world_model(args.model, action_dim=4, image_size=S, ngf=args.ngf)
    wm = wm.to(args.device).eval()
    env = VideoModelEnv(wm, action_mode=args.action_mode, device=args.device, compile=compile)
    g = torch.Generator().manual_seed(0)
    raw = TensorDict(
        {
            "context_pixels": torch.rand(2, 3, S, S, generator=g),
            "context_action": torch.rand(2, 4, generator=g) * 2 - 1,
            "goal_pixels": torch.rand(3, S, S, generator=g),
        }
    )
    if wm.context_dim > 0:
        raw["context"] = torch.randn(wm.context_dim, generator=g)
    td = env.reset(raw.to(args.device))
    return env, td


def _planners(args, which: tuple[str, ...] = ("visual", "stock")) -> tuple[dict, object]:
    """The planners (each over its own env of the same model, the visual one compiled with ``--compile``)
    and the start state."""
    from torchrl.modules.planners import CEMPlanner

    from evf_rl.modules.planners import VisualCEMPlanner

    common = dict(
        planning_horizon=args.horizon, optim_steps=args.iters, num_candidates=args.candidates, top_k=args.top_k
    )
    env, td = _build(args)
    planners = {}
    if "visual" in which:
        visual_env = _build(args, compile=True)[0] if args.compile else env  # the same seed: the same weights
        chunk = {} if args.candidate_batch is None else {"candidate_batch": args.candidate_batch}
        planners["visual"] = VisualCEMPlanner(visual_env, **common, seed=0, **chunk)
    if "stock" in which:
        planners["stock"] = CEMPlanner(env, **common)
    return planners, td


def _replan(planner, td, cuda: bool) -> tuple[float, float]:
    """One replan; returns (wall seconds, process CPU seconds)."""
    import torch

    t0, c0 = time.perf_counter(), time.process_time()
    with torch.no_grad():  # VisualCEMPlanner has it built in; the stock planner would build graphs
        planner(td.clone())
    if cuda:
        torch.cuda.synchronize()
    return time.perf_counter() - t0, time.process_time() - c0


def worker(args) -> dict:
    """``--worker visual|stock``: peak memory of one planner; ``--worker time``: both, interleaved."""
    import torch

    torch.set_num_threads(args.threads)
    cuda = args.device.startswith("cuda")
    planners, td = _planners(args, ("visual", "stock") if args.worker == "time" else (args.worker,))
    if args.worker == "time":
        # interleaved in one process: both planners see the same interference; CPU time (one thread)
        # is far less sensitive to other processes than wall time
        out = {name: {"wall_ms": [], "cpu_ms": []} for name in planners}
        for i in range(args.repeats + 1):
            for name, planner in planners.items():
                wall, cpu = _replan(planner, td, cuda)
                if i > 0:  # round 0 is the warm-up
                    out[name]["wall_ms"].append(1000 * wall)
                    out[name]["cpu_ms"].append(1000 * cpu)
        return out
    planner = planners[args.worker]
    del planners
    _replan(planner, td, cuda)  # warm-up: a compilation's own memory is not the planner's
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
    else:
        _reset_peak_rss()
        base = _rss_bytes()
    for _ in range(2):  # the second call warm-starts (VisualCEMPlanner)
        _replan(planner, td, cuda)
    if cuda:
        peak = torch.cuda.max_memory_allocated() - base
    else:
        peak = _peak_rss_bytes() - base
    return {"peak_mb": max(peak, 0) / 2**20}


def paper_replan_seconds(args) -> float:
    """The fastest of ``--repeats`` replans of VisualMPCPolicy at the paper's budget (module docstring)."""
    import torch
    from tensordict import TensorDict
    from torchrl.envs import InitTracker, TransformedEnv

    from evf_rl.envs.pushing_env import PushingEnv
    from evf_rl.modules import make_world_model
    from evf_rl.modules.planners import CEMSettings, VisualMPCPolicy

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    wm = make_world_model("evf", action_dim=4, image_size=32, ngf=8, z_dim=8, context_dim=5, conditioning="film",
                          context_query=True, lstm_kernel_size=3, nef=16, encoder_conv_channels=(8, 16, 16, 16),
                          encoder_feature_dim=32, encoder_hidden_dim=32).to(args.device).eval()  # the cpu preset
    env = TransformedEnv(PushingEnv(image_size=64, object_id=3, seed=0), InitTracker())
    obs = env.reset(TensorDict({"init_object_pose": torch.tensor([0.0, 0.01, 0.3]),
                                "goal_pose": torch.tensor([0.04, 0.0, 0.3])}, []))
    env.close()
    support = torch.randint(0, 256, (3, 10, 3, 64, 64), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    policy = VisualMPCPolicy(wm, planner=CEMSettings(), support=support, compile=args.compile)  # the paper's CEM
    cuda = args.device.startswith("cuda")
    best = math.inf
    for i in range(args.repeats + int(args.compile)):  # with --compile, a first replan compiles
        wall, cpu = _replan(policy, obs, cuda)
        if i >= int(args.compile):
            best = min(best, wall if cuda else cpu)
    return best


def _trained_problems(args) -> list:
    """A trained run's push-mode env and ``--icem-seeds`` real planning problems (module docstring)."""
    from pathlib import Path

    from evf_rl.checkpoints import load_world_model
    from evf_rl.data.shards import list_shards, open_shard

    wm = load_world_model(Path(args.icem_run) / "checkpoint.pt", device=args.device).eval()
    if wm.context_dim > 0:
        raise SystemExit(f"--icem-run {args.icem_run}: needs a context-free run (SAVP), this one has "
                         f"context_dim={wm.context_dim}")
    shards = [open_shard(args.icem_data, i) for i in list_shards(args.icem_data)]
    unseen = [s for s in shards if s.split == "unseen"] or shards
    return [_problem(args, wm, unseen[i % len(unseen)], i) for i in range(args.icem_seeds)]


def _problem(args, wm, shard, index: int):
    """The ``index``-th problem: the 2 frames before a seeded push of ``shard``, its outcome as the goal."""
    import numpy as np
    import torch
    from tensordict import TensorDict

    from evf_rl.envs.pushing import MAX_PUSH_OFFSET
    from evf_rl.envs.video_model_env import VideoModelEnv
    from evf_rl.modules.planners.mpc import MaskPushStart, object_mask
    from evf_rl.utils.pixels import downsample_mask, downsample_pixels

    fpp = int(shard.meta["frames_per_push"])
    seg = np.asarray(shard.arrays["segment_start"])
    tc, span = wm.context_frames, args.horizon * fpp
    starts = [p * fpp for p in range(1, len(shard) // fpp - args.horizon)
              if not seg[p * fpp - tc + 1: p * fpp + span].any()]
    s = starts[np.random.default_rng([0, index]).integers(len(starts))]
    factor = shard.image_size // wm.image_size
    pixels = downsample_pixels(torch.from_numpy(np.array(shard.arrays["pixels"][s - tc: s + span])), factor)
    pusher = downsample_mask(torch.from_numpy(np.array(shard.arrays["pusher_mask"][s - 1: s])), factor)
    start_fn = MaskPushStart()
    centre = start_fn.observe(object_mask(pixels[tc - 1], pusher[0]))
    env = VideoModelEnv(wm, action_mode="push", start_fn=start_fn, max_offset=MAX_PUSH_OFFSET, device=args.device)
    reset = TensorDict({"context_pixels": pixels[:tc], "goal_pixels": pixels[-1], "push_centre": centre.float(),
                        "context_action": torch.from_numpy(np.array(shard.arrays["action"][s - tc: s])).float()}, [])
    return env, env.reset(reset.to(args.device))


def icem_sample_ratio(args) -> tuple[float, dict]:
    """Samples iCEM needs for CEM's final cost, as a share of CEM's (see the module docstring)."""
    import torch

    from evf_rl.modules.planners import VisualCEMPlanner

    torch.set_num_threads(args.threads)
    if args.icem_run is not None:
        problems = _trained_problems(args)
    else:
        problems = [_build(args)] * args.icem_seeds

    def cost(n: int, best_too: bool = False, **icem) -> float | tuple[float, float]:
        costs, best = [], []
        for seed, (env, td) in enumerate(problems):
            k = max(2, round(n * args.top_k / args.candidates))
            planner = VisualCEMPlanner(env, planning_horizon=args.horizon, optim_steps=args.iters, num_candidates=n,
                                       top_k=k, seed=seed, candidate_batch=args.candidate_batch, **icem)
            planner(td.clone())
            for plan, into in ((planner.executed_plan, costs), (planner.last_best_plan, best)):
                roll = planner.imagine(td.clone(), plan)
                into.append(-float(roll["next", "reward"].sum()))
        return (statistics.mean(costs), statistics.mean(best)) if best_too else statistics.mean(costs)

    # CEM's own best sample is reported beside it: how much of iCEM's gain is its execution rule alone
    table = dict(zip(("cem", "cem_best_sample"), cost(args.candidates, best_too=True)))
    ratio = math.inf
    for share in (1 / 8, 1 / 6, 1 / 4, 1 / 3, 1 / 2, 1.0):
        n = max(4, round(share * args.candidates))
        table[f"icem_{n}"] = cost(n, noise_beta=2.0, keep_elites_frac=0.3, momentum=0.1, include_mean=True,
                                  execute="best")
        if table[f"icem_{n}"] <= table["cem"]:
            ratio = n / args.candidates
            break
    return ratio, table


def _run(args_list: list[str]) -> dict:
    out = subprocess.run([sys.executable, os.path.abspath(__file__), *args_list], check=True, capture_output=True,
                         text=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", choices=["evf", "savp", "toy"], default="evf", help="world model (toy: ToyVideoWorldModel)")
    p.add_argument("--image-size", type=int, default=32, help="frame size S")
    p.add_argument("--ngf", type=int, default=4, help="base width of the EVF/SAVP predictor")
    p.add_argument("--action-mode", choices=["frame", "push"], default="frame", help="VideoModelEnv action mode")
    p.add_argument("--candidates", type=int, default=200, help="CEM candidates per iteration (paper: 200)")
    p.add_argument("--top-k", type=int, default=10, help="CEM elites (paper: 10)")
    p.add_argument("--candidate-batch", type=int, default=None,
                   help="VisualCEMPlanner chunk size (default: the planner's, 'auto')")
    p.add_argument("--compile", action="store_true", help="the visual planner's env compiles the imagination step")
    p.add_argument("--paper-replan", action="store_true",
                   help="also time one VisualMPCPolicy replan at the paper's budget (replan_s=, before the ratios)")
    p.add_argument("--horizon", type=int, default=5, help="planning horizon in env steps")
    p.add_argument("--iters", type=int, default=2, help="CEM iterations per replan")
    p.add_argument("--repeats", type=int, default=3, help="timed replans per planner (after one warm-up each; the "
                   "fastest counts)")
    p.add_argument("--rounds", type=int, default=1, help="fresh-subprocess memory measurements per planner")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads in each subprocess")
    p.add_argument("--device", default="cpu", help="torch device")
    p.add_argument("--icem", action="store_true", help="also measure iCEM's sample efficiency (last line)")
    p.add_argument("--icem-seeds", type=int, default=8, help="planner seeds per cost in the iCEM comparison")
    p.add_argument("--icem-run", default=None,
                   help="iCEM comparison on a trained context-free run (e.g. runs/savp-cpu), push mode, real problems")
    p.add_argument("--icem-data", default=None, help="dataset of the real problems (with --icem-run)")
    p.add_argument("--worker", choices=["visual", "stock", "time"], default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if (args.icem_run is None) != (args.icem_data is None):
        p.error("--icem-run and --icem-data go together")
    if args.icem_run is not None and args.action_mode != "push":
        p.error("--icem-run plans real pushes: use --action-mode push")
    if args.worker is not None:
        print(json.dumps(worker(args)))
        return
    forwarded = list(argv if argv is not None else sys.argv[1:])
    peaks: dict[str, list[float]] = {"visual": [], "stock": []}
    for _ in range(args.rounds):
        for which in ("visual", "stock"):
            peaks[which].append(_run([*forwarded, "--worker", which])["peak_mb"])
            print(f"{which:>6}: peak {peaks[which][-1]:8.1f} MB (fresh process)", flush=True)
    times = _run([*forwarded, "--worker", "time"])
    cuda = args.device.startswith("cuda")
    metric = "wall_ms" if cuda else "cpu_ms"  # one-thread CPU time on CPU; synchronised wall time on CUDA
    for which in ("visual", "stock"):
        wall = ", ".join(f"{t:.0f}" for t in times[which]["wall_ms"])
        cpu = ", ".join(f"{t:.0f}" for t in times[which]["cpu_ms"])
        print(f"{which:>6}: wall ms/replan [{wall}]  cpu ms/replan [{cpu}]", flush=True)
    ms = {k: min(times[k][metric]) for k in times}
    mb = {k: min(v) for k, v in peaks.items()}
    print(
        f"config: model={args.model} S={args.image_size} ngf={args.ngf} mode={args.action_mode} "
        f"N={args.candidates} K={args.top_k} T={args.horizon} iters={args.iters} device={args.device} "
        f"threads={args.threads} candidate_batch={args.candidate_batch or 'auto'} compile={args.compile}"
    )
    print(
        f"visual: {ms['visual']:.1f} ms/replan ({metric}, fastest), {mb['visual']:.1f} MB peak; "
        f"stock: {ms['stock']:.1f} ms/replan, {mb['stock']:.1f} MB peak"
    )
    if args.paper_replan:
        print(f"replan_s={paper_replan_seconds(args):.2f} (VisualMPCPolicy, cpu preset 32 px, 200 candidates, top 10, "
              f"3 iterations, 2 pushes, {args.threads} thread(s), compile={args.compile})", flush=True)
    print(f"time_ratio={ms['visual'] / ms['stock']:.3f} memory_ratio={mb['visual'] / mb['stock']:.3f} "
          f"mode={args.action_mode}", flush=True)
    if args.icem:
        ratio, table = icem_sample_ratio(args)
        print("final cost (mean over seeds): " + ", ".join(f"{k} {v:.5f}" for k, v in table.items()))
        print(f"icem_sample_ratio={ratio:.3f} mode={args.action_mode} (N_cem={args.candidates})")


if __name__ == "__main__":
    main()
