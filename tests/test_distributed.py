"""Distributed training on the CPU: 2 gloo processes equal one process with the same global batch.

Under torchrun each rank takes its slice of the same seeded global batch (so the set-level ELBO's
per-object batches are the single-process ones), seeds its latent noise by (seed, step, slice),
and DistributedDataParallel averages the gradients over the ranks before Adam. A one-process run with
``grad_accumulation=2`` processes the same two slices with the same noise, so the weights after
k steps must agree to float rounding (stated tolerance: 1e-6 absolute).
"""

from __future__ import annotations

import json
import os
import socket

import pytest
import torch
import torch.multiprocessing as mp

from evf_rl.config import preset
from evf_rl.training import load_checkpoint, train


def _config(steps: int, grad_accumulation: int = 1):
    cfg = preset("debug", model="evf")
    cfg.data.batch_size = 4
    cfg.optim.steps = steps
    cfg.optim.grad_accumulation = grad_accumulation
    cfg.log.gif_every = 0
    cfg.log.checkpoint_every = 2
    cfg.threads = 1
    return cfg


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, data: str, out: str, steps: int, resume: bool,
            grad_accumulation: int) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    import torch.distributed as dist

    try:
        train(_config(steps, grad_accumulation), data=data, out=out, progress=False, resume=resume)
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


def _ddp(data, out, steps: int, resume: bool = False, grad_accumulation: int = 1) -> None:
    mp.spawn(_worker, args=(2, _free_port(), str(data), str(out), steps, resume, grad_accumulation), nprocs=2,
             join=True)


def _weights(run) -> dict[str, torch.Tensor]:
    return load_checkpoint(run)["model"]


def test_two_processes_equal_one_process_with_the_same_global_batch(tiny_dataset, tmp_path):
    single = _config(3)
    single.optim.grad_accumulation = 2
    train(single, data=tiny_dataset, out=tmp_path / "one", progress=False)
    _ddp(tiny_dataset, tmp_path / "two", 3)
    a, b = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    assert a.keys() == b.keys() and not any(k.startswith("module.") for k in b)  # DDP's wrapper is not saved
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=0, msg=k)
    la, lb = load_checkpoint(tmp_path / "one")["metrics"], load_checkpoint(tmp_path / "two")["metrics"]
    assert la["loss"] == pytest.approx(lb["loss"], abs=1e-6)
    summary = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["steps"] == 3
    # the steps changed the weights (the comparison is not between two untouched models)
    fresh = _config(0)
    train(fresh, data=tiny_dataset, out=tmp_path / "zero", progress=False)
    assert any(not torch.equal(a[k], v) for k, v in _weights(tmp_path / "zero").items())


def test_two_processes_accumulating_two_micro_batches_equal_one_process_with_four(tiny_dataset, tmp_path):
    """Each rank sums two micro-batches' gradients without syncing (DDP's no_sync), then DDP averages once.

    One step: the four chunks' gradients are added as (g0 + g1) + (g2 + g3) instead of ((g0 + g1) + g2) + g3,
    which moves the weights by ~1e-7 (measured 1.4e-7, as the manual all_reduce did); a second Adam step
    blows that up in near-zero gradients. A rank that never synced would be ~lr = 1e-3 off.
    """
    train(_config(1, grad_accumulation=4), data=tiny_dataset, out=tmp_path / "one", progress=False)
    _ddp(tiny_dataset, tmp_path / "two", 1, grad_accumulation=2)
    a, b = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=0, msg=k)
    assert load_checkpoint(tmp_path / "two")["config"]["optim"]["grad_accumulation"] == 2


def test_a_resumed_two_process_run_equals_an_uninterrupted_one(tiny_dataset, tmp_path):
    _ddp(tiny_dataset, tmp_path / "whole", 4)
    _ddp(tiny_dataset, tmp_path / "split", 2)
    _ddp(tiny_dataset, tmp_path / "split", 4, resume=True)
    a, b = _weights(tmp_path / "whole"), _weights(tmp_path / "split")
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=0, rtol=0, msg=k)


def test_grad_accumulation_needs_a_divisible_batch_and_maml_refuses_torchrun(tiny_dataset, tmp_path, monkeypatch):
    cfg = _config(1)
    cfg.data.batch_size = 3
    cfg.optim.grad_accumulation = 2
    with pytest.raises(ValueError, match="divisible"):
        train(cfg, data=tiny_dataset, out=tmp_path / "odd", progress=False)
    monkeypatch.setenv("WORLD_SIZE", "2")
    import evf_rl.training.loop as training

    monkeypatch.setattr(training, "_distributed", lambda: (2, 0))
    maml = _config(1)
    maml.meta.algorithm = "fomaml"
    with pytest.raises(ValueError, match="torchrun"):
        train(maml, data=tiny_dataset, out=tmp_path / "maml", progress=False)
