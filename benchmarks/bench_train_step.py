"""Training throughput and loop overhead, measured in one run.

For each preset (``cpu`` and ``paper`` by default) it times, alternating on the same process:

- a **full training step** exactly as ``evf_rl.training.train`` runs it: ``EpisodicDataset.sample``
  (memory-mapped crops of query and support clips) → ``ELBOUpdate`` (set-level ELBO, finite check,
  backward, gradient clipping, Adam step);
- the **model's forward + backward alone** on one fixed, pre-sampled batch (``SetELBOLoss`` +
  ``backward``; no sampling, no optimiser).

It prints sequences/s of the full step per preset and, last, ``overhead=<ratio>``: the largest
full-step / forward+backward ratio over the presets (minimum time over repeats for each, since the
machine is shared and noisy). Target: ``overhead <= 1.15``. With ``--precision fp32 bf16`` it
times each preset in each precision (bf16: the forward under ``torch.autocast``) and prints
``bf16_speedup=<fp32 time / bf16 time>`` before the overhead line. On a GPU, times are synchronised.

    python benchmarks/bench_train_step.py [--data DIR] [--presets cpu paper] [--repeats 3]
    python benchmarks/bench_train_step.py --device cuda --presets paper --precision fp32 bf16

Without ``--data`` it writes a synthetic 64 px dataset (evf_rl.data.synthetic) to a temp dir.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch

from evf_rl.config import preset
from evf_rl.data import EpisodicDataset
from evf_rl.data.synthetic import write_synthetic_dataset
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss
from evf_rl.training import ELBOUpdate


def bench(name: str, data: str, repeats: int, threads: int | None, device: str = "cpu",
          precision: str = "fp32") -> tuple[float, float, float]:
    cfg = preset(name, model="evf")
    dev = torch.device(device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    if threads is not None:
        torch.set_num_threads(threads)
    dc = cfg.data
    ds = EpisodicDataset(data, split="all", clip_length=dc.clip_length, support_size=dc.support_size,
                         support_length=dc.support_length, with_actions=dc.support_actions, seed=0,
                         image_size=cfg.model.image_size)
    torch.manual_seed(0)
    model = make_world_model(**cfg.model.world_model_kwargs(action_dim=ds.action_dim)).to(dev)
    loss_fn = SetELBOLoss(model, beta=cfg.loss.beta, gamma=cfg.loss.gamma)
    update = ELBOUpdate(loss_fn, torch.optim.Adam(model.parameters(), lr=cfg.optim.lr),
                        grad_clip=cfg.optim.grad_clip,
                        autocast_dtype=torch.bfloat16 if precision == "bf16" else None)
    fixed = ds.sample(dc.batch_size, generator=0).to(dev)

    def full_step(i: int) -> None:
        batch = ds.sample(dc.batch_size, generator=np.random.default_rng([0, i]))
        update(batch.pin_memory().to(dev, non_blocking=True) if dev.type == "cuda" else batch, i)
        sync()

    def forward_backward() -> None:
        model.zero_grad(set_to_none=True)
        terms = update._loss(fixed)
        sum(v for k, v in terms.items() if k.startswith("loss_")).backward()
        sync()

    full_step(0)  # warm-up (allocator, first-call overheads)
    forward_backward()
    full, fb = [], []
    for i in range(repeats):
        t = time.perf_counter()
        full_step(i + 1)
        full.append(time.perf_counter() - t)
        t = time.perf_counter()
        forward_backward()
        fb.append(time.perf_counter() - t)
    t_full, t_fb = min(full), min(fb)
    print(f"{name} [{precision}, {device}]: {cfg.model.image_size}px ngf={cfg.model.ngf} B={dc.batch_size} T={dc.clip_length} "
          f"M={dc.support_size}x{dc.support_length}: full step {t_full:.3f}s "
          f"({dc.batch_size / t_full:.2f} sequences/s), forward+backward {t_fb:.3f}s, ratio {t_full / t_fb:.3f}",
          flush=True)
    return t_full, t_fb, dc.batch_size / t_full


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="dataset directory (default: a synthetic 64 px one)")
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1 ...")
    parser.add_argument("--precision", nargs="+", default=["fp32"], choices=["fp32", "bf16"])
    args = parser.parse_args()
    data = args.data
    if data is None:
        data = str(write_synthetic_dataset(tempfile.mkdtemp(prefix="bench-train-"), objects=4, unseen=1,
                                           pushes_per_object=12, image_size=64))
    print(f"torch {torch.__version__}, threads {args.threads or torch.get_num_threads()}, device {args.device}, "
          f"data {data}" + (f", GPU {torch.cuda.get_device_name(args.device)}" if "cuda" in args.device else ""))
    ratios, times = [], {}
    for name in args.presets:
        for precision in args.precision:
            t_full, t_fb, _ = bench(name, data, args.repeats, args.threads, args.device, precision)
            ratios.append(t_full / t_fb)
            times[name, precision] = t_full
    if {"fp32", "bf16"} <= set(args.precision):
        speedup = min(times[n, "fp32"] / times[n, "bf16"] for n in args.presets)
        print(f"bf16_speedup={speedup:.3f}")
    print(f"overhead={max(ratios):.3f}")


if __name__ == "__main__":
    main()
