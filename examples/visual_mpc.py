"""Recipe: visual MPC with a trained world model, as a TorchRL policy on the pushing env.

    python examples/visual_mpc.py --run runs/evf-cpu --data data/omnipush-sim --episodes 4
    python examples/visual_mpc.py --episodes 2 --candidates 16      # untrained tiny model, a smoke run

The loop is plain TorchRL: an env (``PushingEnv`` with ``InitTracker``, so the policy sees episode
starts), a policy (``VisualMPCPolicy``: CEM through the world model's imagination, from images
alone), and ``env.rollout``. Goals come through the env (a random goal ``--goal-distance`` away at
each reset, or a ``goal_pose`` in the reset TensorDict); the policy reads the goal image from the
observation. ``--cost moments`` plans with the distance between the object's image moments and the
goal's instead of the paper's pixel L2 (a model cannot lower it by drawing the object faint). An EVF model gets its support set from the dataset (``--data``) and, with
``--online``, also from the pushes it executes. The script prints each episode's distance to the
goal, before and after, in mm, and the simulator ceiling beside it (the same policy planning with
the physics itself, privileged).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import InitTracker, TransformedEnv

from evf_rl.checkpoints import load_world_model
from evf_rl.envs import PushingEnv, catalogue
from evf_rl.modules import make_world_model
from evf_rl.modules.planners import VisualMPCPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None, help="a trained run (evf-rl train --out); default: untrained")
    parser.add_argument("--data", type=Path, default=None, help="dataset for EVF's support set")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--pushes", type=int, default=5, help="pushes (replans) per episode")
    parser.add_argument("--goal-distance", type=float, default=0.05, help="metres from the start to the goal")
    parser.add_argument("--candidates", type=int, default=200, help="CEM samples (paper: 200)")
    parser.add_argument("--top-k", type=int, default=10, help="CEM elites (paper: 10)")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--cost", default="pixel", choices=["pixel", "moments"],
                        help="planner objective: the paper's masked pixel L2, or the object's image moments")
    parser.add_argument("--online", action="store_true", help="EVF: add the executed pushes to the support set")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)

    # 1. the world model: a trained run, or an untrained tiny SAVP (the smoke run)
    if args.run is not None:
        wm = load_world_model(args.run)
    else:
        wm = make_world_model("savp", action_dim=4, image_size=32, ngf=4, z_dim=2, nef=4)
    wm.eval()

    # 2. the env: the real (simulated) scene at 64 px, a random goal at each reset
    cat = catalogue("omnipush-sim")
    objects = cat.split("unseen")
    env = TransformedEnv(PushingEnv(image_size=64, seed=args.seed, goal_radius=args.goal_distance),
                         InitTracker())

    # 3. the policy: CEM through the model's imagination; and the simulator ceiling beside it
    budget = dict(num_candidates=args.candidates, top_k=args.top_k, optim_steps=args.iterations, planning_horizon=1,
                  cost=args.cost)
    policy = VisualMPCPolicy(wm, online_support=args.online, seed=args.seed, **budget)
    ceiling = VisualMPCPolicy.simulator_ceiling(image_size=wm.image_size, render_size=64, seed=args.seed, **budget)
    support_set = None
    if args.data is not None and wm.context_dim > 0 and wm.kind == "evf":
        from evf_rl.data import EpisodicDataset

        support_set = EpisodicDataset(args.data, split="unseen", clip_length=10, support_size=3, support_length=10,
                                      image_size=wm.image_size, seed=args.seed)

    # 4. episodes: the same start and goal for both policies; env.rollout runs policy → env.step
    rng = np.random.default_rng(args.seed)
    for episode in range(args.episodes):
        oid = int(objects[episode % len(objects)])
        env.base_env.set_object(oid)
        start = env.reset()  # draws this episode's start and goal
        pose = TensorDict({"init_object_pose": start["init_object_pose"], "goal_pose": start["goal_pose"]}, [])
        if support_set is not None:
            policy.set_support(support_set.support_videos(oid, size=3, length=10, generator=rng))
        line = [f"episode {episode}: object {oid}, start {start['goal_distance'].item():5.1f} mm"]
        for name, pi in (("model", policy), ("simulator", ceiling)):
            td = env.reset(pose.clone())
            rollout = env.rollout(args.pushes, pi, auto_reset=False, tensordict=td)
            line.append(f"{name} {rollout['next', 'goal_distance'][-1].item():5.1f} mm")
        print(", ".join(line), flush=True)
    env.close()


if __name__ == "__main__":
    main()
