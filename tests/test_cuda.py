"""The CUDA paths: training, bf16 autocast, evaluation-style imagination and planning on a GPU.

Skipped without a GPU (this project's CI machines have none); `benchmarks/gpu_check.sh` runs them
with the benchmarks on a machine that has one.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_train_on_cuda(tiny_dataset, tmp_path, precision):
    from evf_rl.config import preset
    from evf_rl.training import load_world_model, train

    cfg = preset("debug", model="evf")
    cfg.device, cfg.precision, cfg.log.gif_every = "cuda", precision, 0
    result = train(cfg, data=tiny_dataset, out=tmp_path / precision, steps=3, progress=False)
    assert np.isfinite(result.final_metrics["loss"])
    model = load_world_model(tmp_path / precision, device="cuda")
    assert next(model.parameters()).is_cuda


def test_visual_mpc_policy_plans_on_cuda():
    from torchrl.envs import InitTracker, TransformedEnv

    from evf_rl.envs import PushingEnv
    from evf_rl.modules import make_world_model
    from evf_rl.modules.planners import VisualMPCPolicy

    wm = make_world_model("savp", action_dim=4, image_size=32, ngf=4, z_dim=2, nef=4).cuda().eval()
    env = TransformedEnv(PushingEnv(image_size=64, seed=0, goal_radius=0.05), InitTracker())
    policy = VisualMPCPolicy(wm, num_candidates=16, top_k=4, optim_steps=1, planning_horizon=1)
    assert policy.device.type == "cuda"
    roll = env.rollout(2, policy)
    assert roll["action"].shape == (2, 2) and torch.isfinite(roll["action"]).all()
    env.close()


def test_imagine_on_cuda_matches_cpu_shapes(tiny_dataset):
    from evf_rl.data import EpisodicDataset
    from evf_rl.modules import make_world_model

    ds = EpisodicDataset(tiny_dataset, split="unseen", clip_length=5, support_size=2, support_length=5)
    torch.manual_seed(0)
    wm = make_world_model("evf", action_dim=ds.action_dim, image_size=ds.image_size, ngf=4, z_dim=2, nef=4)
    batch = ds.sample(2)
    cpu = wm.imagine(batch.clone(), num_samples=2)["query", "pred_pixels"]
    gpu = wm.cuda().imagine(batch.cuda(), num_samples=2)["query", "pred_pixels"]
    assert gpu.is_cuda and gpu.shape == cpu.shape and torch.isfinite(gpu).all()
