"""Soak: does memory grow over many replans and many training steps? RSS growth after warm-up.

Two long loops in this process, each after its own warm-up:

* ``--replans`` replans of ``VisualCEMPlanner`` through a ``VideoModelEnv`` (an EVF model, push
  mode, warm-started from the previous plan as in MPC);
* ``--steps`` training steps of the ``debug`` preset on a synthetic dataset (``ELBOUpdate``:
  sampling, set-level ELBO, backward, Adam).

For each it prints the resident set size (``/proc/self/statm``) after the warm-up and at the end,
and, last, ``rss_growth_mb=<planner>,<training>``. Target: < 50 MB each.

    python benchmarks/bench_soak.py [--replans 200 --steps 1000 --warmup 20]
"""

from __future__ import annotations

import argparse
import os
import tempfile

import numpy as np
import torch
from tqdm import tqdm


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def soak_planner(replans: int, warmup: int, candidates: int) -> tuple[float, float]:
    from tensordict import TensorDict

    from evf_rl.envs.video_model_env import VideoModelEnv
    from evf_rl.modules import make_world_model
    from evf_rl.modules.planners import VisualCEMPlanner

    torch.manual_seed(0)
    wm = make_world_model("evf", action_dim=4, image_size=32, ngf=4, z_dim=4, nef=4).eval()
    env = VideoModelEnv(wm, action_mode="push")
    planner = VisualCEMPlanner(env, planning_horizon=1, optim_steps=1, num_candidates=candidates, top_k=4, seed=0)
    g = torch.Generator().manual_seed(0)
    start = env.reset(TensorDict({"context_pixels": torch.rand(2, 3, 32, 32, generator=g),
                                  "context_action": torch.zeros(2, 4), "context": torch.zeros(wm.context_dim),
                                  "goal_pixels": torch.rand(3, 32, 32, generator=g)}, []))
    before = None
    for i in tqdm(range(warmup + replans), desc="replans"):
        if i == warmup:
            before = rss_mb()
        planner(start.clone())
    return before, rss_mb()


def soak_training(steps: int, warmup: int) -> tuple[float, float]:
    from evf_rl.config import preset
    from evf_rl.data import EpisodicDataset
    from evf_rl.data.synthetic import write_synthetic_dataset
    from evf_rl.modules import make_world_model
    from evf_rl.objectives import SetELBOLoss
    from evf_rl.training import ELBOUpdate

    data = write_synthetic_dataset(tempfile.mkdtemp(prefix="soak-"), objects=4, unseen=1, pushes_per_object=6,
                                   image_size=32, seed=0)
    cfg = preset("debug", model="evf")
    dc = cfg.data
    ds = EpisodicDataset(data, split="all", clip_length=dc.clip_length, support_size=dc.support_size,
                         support_length=dc.support_length, seed=0, image_size=cfg.model.image_size)
    torch.manual_seed(0)
    model = make_world_model(**cfg.model.world_model_kwargs(action_dim=ds.action_dim))
    update = ELBOUpdate(SetELBOLoss(model, beta=cfg.loss.beta, gamma=cfg.loss.gamma),
                        torch.optim.Adam(model.parameters(), lr=cfg.optim.lr), grad_clip=cfg.optim.grad_clip)
    before = None
    for i in tqdm(range(warmup + steps), desc="training steps"):
        if i == warmup:
            before = rss_mb()
        update(ds.sample(dc.batch_size, generator=np.random.default_rng([0, i])), i)
    return before, rss_mb()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--replans", type=int, default=200)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--candidates", type=int, default=64)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    a0, a1 = soak_planner(args.replans, args.warmup, args.candidates)
    print(f"planner: {args.replans} replans after {args.warmup} warm-up: RSS {a0:.1f} -> {a1:.1f} MB", flush=True)
    b0, b1 = soak_training(args.steps, args.warmup)
    print(f"training: {args.steps} debug steps after {args.warmup} warm-up: RSS {b0:.1f} -> {b1:.1f} MB", flush=True)
    print(f"rss_growth_mb={a1 - a0:.1f},{b1 - b0:.1f}")


if __name__ == "__main__":
    main()
