"""Training throughput and loop overhead, measured in one run.

For each preset (``cpu`` and ``paper`` by default) it times, alternating on the same process:

- a **full training step** exactly as ``evf_rl.training.train`` runs it: ``EpisodicDataset.sample``
  (memory-mapped crops of query and support clips) → ``ELBOUpdate`` (set-level ELBO, finite check,
  backward, gradient clipping, Adam step);
- the **model's forward + backward alone** on one fixed, pre-sampled batch (``SetELBOLoss`` +
  ``backward``; no sampling, no optimiser).

It prints sequences/s of the full step per preset and, last, ``overhead=<ratio>``: the largest
full-step / forward+backward ratio over the presets (minimum time over repeats for each, since the
machine is shared and noisy). Target: ``overhead <= 1.15``.

    python benchmarks/bench_train_step.py [--data DIR] [--presets cpu paper] [--repeats 3]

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


def bench(name: str, data: str, repeats: int, threads: int | None) -> tuple[float, float, float]:
    cfg = preset(name, model="evf")
    if threads is not None:
        torch.set_num_threads(threads)
    dc = cfg.data
    ds = EpisodicDataset(data, split="all", clip_length=dc.clip_length, support_size=dc.support_size,
                         support_length=dc.support_length, with_actions=dc.support_actions, seed=0,
                         image_size=cfg.model.image_size)
    torch.manual_seed(0)
    model = make_world_model(**cfg.model.world_model_kwargs(action_dim=ds.action_dim))
    loss_fn = SetELBOLoss(model, beta=cfg.loss.beta, gamma=cfg.loss.gamma)
    update = ELBOUpdate(loss_fn, torch.optim.Adam(model.parameters(), lr=cfg.optim.lr),
                        grad_clip=cfg.optim.grad_clip)
    fixed = ds.sample(dc.batch_size, generator=0)

    def full_step(i: int) -> None:
        update(ds.sample(dc.batch_size, generator=np.random.default_rng([0, i])), i)

    def forward_backward() -> None:
        model.zero_grad(set_to_none=True)
        terms = loss_fn(fixed)
        sum(v for k, v in terms.items() if k.startswith("loss_")).backward()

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
    print(f"{name}: {cfg.model.image_size}px ngf={cfg.model.ngf} B={dc.batch_size} T={dc.clip_length} "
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
    args = parser.parse_args()
    data = args.data
    if data is None:
        data = str(write_synthetic_dataset(tempfile.mkdtemp(prefix="bench-train-"), objects=4, unseen=1,
                                           pushes_per_object=12, image_size=64))
    print(f"torch {torch.__version__}, threads {args.threads or torch.get_num_threads()}, data {data}")
    ratios = []
    for name in args.presets:
        t_full, t_fb, _ = bench(name, data, args.repeats, args.threads)
        ratios.append(t_full / t_fb)
    print(f"overhead={max(ratios):.3f}")


if __name__ == "__main__":
    main()
