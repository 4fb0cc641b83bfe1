"""Training throughput, loop overhead and compiled training, measured in one run.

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

With ``--compile`` it times instead, per preset, the full step of an eager and of a compiled
``ELBOUpdate(compile=True)`` (the same initial weights and batches, alternating; the compiled one's
first call, the compilation, is timed apart) and prints, last, ``compile_speedup=<eager time /
compiled time>`` of the ``cpu`` preset (or the first one given).

Both modes count the FLOPs of one training step's forward + backward
(``torch.utils.flop_counter.FlopCounterMode``: convolutions and matrix products) and print
``achieved_gflops=<FLOPs / full-step time>`` (the compiled step's with ``--compile``) and
``peak_share=<achieved / --peak-gflops>`` for the same preset; the default peak, 157 GFLOP/s, is two
Zen 3 cores (AVX2: 2 FMA units x 8 fp32 lanes x 2 flop = 32 flop/cycle, 2.45 GHz), so one thread can
reach at most half of it.

    python benchmarks/bench_train_step.py [--data DIR] [--presets cpu paper] [--repeats 3] [--threads 1]
    python benchmarks/bench_train_step.py --compile --threads 1 --presets cpu paper
    python benchmarks/bench_train_step.py --device cuda --presets paper --precision fp32 bf16

Without ``--data`` it writes a synthetic 64 px dataset (evf_rl.data.synthetic) to a temp dir.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from evf_rl.config import preset
from evf_rl.data import EpisodicDataset
from evf_rl.data.synthetic import write_synthetic_dataset
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss
from evf_rl.training import ELBOUpdate

PEAK_GFLOPS = 157.0  # 2 cores x 2.45 GHz x 32 fp32 flop/cycle (two 256-bit FMA units)


class Setup:
    """One preset's dataset, model, loss and update, and its timed calls."""

    def __init__(self, name: str, data: str, device: str, precision: str, compile: bool = False) -> None:
        cfg = preset(name, model="evf")
        self.cfg, self.dev = cfg, torch.device(device)
        dc = cfg.data
        self.ds = EpisodicDataset(data, split="all", clip_length=dc.clip_length, support_size=dc.support_size,
                                  support_length=dc.support_length, with_actions=dc.support_actions, seed=0,
                                  image_size=cfg.model.image_size)
        torch.manual_seed(0)
        self.model = make_world_model(**cfg.model.world_model_kwargs(action_dim=self.ds.action_dim)).to(self.dev)
        self.loss_fn = SetELBOLoss(self.model, beta=cfg.loss.beta, gamma=cfg.loss.gamma)
        self.update = ELBOUpdate(self.loss_fn, torch.optim.Adam(self.model.parameters(), lr=cfg.optim.lr),
                                 grad_clip=cfg.optim.grad_clip, compile=compile,
                                 autocast_dtype=torch.bfloat16 if precision == "bf16" else None)
        self.fixed = self.ds.sample(dc.batch_size, generator=0).to(self.dev)

    def sync(self) -> None:
        if self.dev.type == "cuda":
            torch.cuda.synchronize(self.dev)

    def full_step(self, i: int) -> float:
        """Seconds of training step ``i`` (batch ``i`` of a fixed stream)."""
        t = time.perf_counter()
        batch = self.ds.sample(self.cfg.data.batch_size, generator=np.random.default_rng([0, i]))
        self.update(batch.pin_memory().to(self.dev, non_blocking=True) if self.dev.type == "cuda" else batch, i)
        self.sync()
        return time.perf_counter() - t

    def forward_backward(self) -> float:
        """Seconds of the loss's forward + backward on the fixed batch."""
        t = time.perf_counter()
        self.model.zero_grad(set_to_none=True)
        terms = self.update._loss(self.fixed)
        sum(v for k, v in terms.items() if k.startswith("loss_")).backward()
        self.sync()
        return time.perf_counter() - t

    def flops(self) -> int:
        """FLOPs of one forward + backward on the fixed batch (convolutions and matrix products)."""
        with FlopCounterMode(display=False) as counter:
            self.forward_backward()
        return counter.get_total_flops()

    def describe(self) -> str:
        cfg, dc = self.cfg, self.cfg.data
        return (f"{cfg.model.image_size}px ngf={cfg.model.ngf} B={dc.batch_size} T={dc.clip_length} "
                f"M={dc.support_size}x{dc.support_length}")


def alternate(calls: dict[str, Callable[[], float]], repeats: int) -> dict[str, float]:
    """The minimum over ``repeats`` rounds of each call's seconds, the calls taking turns."""
    times: dict[str, list[float]] = {k: [] for k in calls}
    for _ in range(repeats):
        for k, call in calls.items():
            times[k].append(call())
    return {k: min(v) for k, v in times.items()}


def bench(name: str, data: str, repeats: int, device: str = "cpu", precision: str = "fp32") -> tuple[float, float, Setup]:
    """Full step against forward + backward (eager); returns their times and the setup."""
    s = Setup(name, data, device, precision)
    s.full_step(0)  # warm-up (allocator, first-call overheads)
    s.forward_backward()
    steps = iter(range(1, repeats + 1))
    t = alternate({"full": lambda: s.full_step(next(steps)), "fb": s.forward_backward}, repeats)
    bs = s.cfg.data.batch_size
    print(f"{name} [{precision}, {device}]: {s.describe()}: full step {t['full']:.3f}s ({bs / t['full']:.2f} "
          f"sequences/s), forward+backward {t['fb']:.3f}s, ratio {t['full'] / t['fb']:.3f}", flush=True)
    return t["full"], t["fb"], s


def bench_compile(name: str, data: str, repeats: int, device: str = "cpu",
                  precision: str = "fp32") -> tuple[float, float, Setup]:
    """Full step of an eager and of a compiled update (same weights, same batches); returns their times
    and the eager setup."""
    eager, compiled = Setup(name, data, device, precision), Setup(name, data, device, precision, compile=True)
    eager.full_step(0)
    t_compile = compiled.full_step(0)  # the compilation (forward and backward graphs)
    compiled.full_step(1)  # a second warm-up, for anything compiled lazily
    eager.full_step(1)
    steps = {"eager": iter(range(2, repeats + 2)), "compiled": iter(range(2, repeats + 2))}
    t = alternate({"eager": lambda: eager.full_step(next(steps["eager"])),
                   "compiled": lambda: compiled.full_step(next(steps["compiled"]))}, repeats)
    bs = eager.cfg.data.batch_size
    print(f"{name} [{precision}, {device}]: {eager.describe()}: eager {t['eager']:.3f}s ({bs / t['eager']:.2f} "
          f"sequences/s), compiled {t['compiled']:.3f}s ({bs / t['compiled']:.2f} sequences/s; first step "
          f"{t_compile:.0f}s with the compilation), speedup {t['eager'] / t['compiled']:.3f}", flush=True)
    return t["eager"], t["compiled"], eager


def print_flops(setup: Setup, step_s: float, peak: float) -> None:
    flops = setup.flops()
    achieved = flops / step_s / 1e9
    print(f"FLOPs of one forward + backward ({setup.cfg.preset}): {flops / 1e9:.2f} GFLOP")
    print(f"achieved_gflops={achieved:.2f}")
    print(f"peak_share={achieved / peak:.4f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="dataset directory (default: a synthetic 64 px one)")
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1 ...")
    parser.add_argument("--precision", nargs="+", default=["fp32"], choices=["fp32", "bf16"])
    parser.add_argument("--compile", action="store_true", help="eager against compiled full steps")
    parser.add_argument("--peak-gflops", type=float, default=PEAK_GFLOPS, help="the peak share's reference")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    data = args.data
    if data is None:
        data = str(write_synthetic_dataset(tempfile.mkdtemp(prefix="bench-train-"), objects=4, unseen=1,
                                           pushes_per_object=12, image_size=64))
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {args.device}, "
          f"data {data}" + (f", GPU {torch.cuda.get_device_name(args.device)}" if "cuda" in args.device else ""))
    headline = "cpu" if "cpu" in args.presets else args.presets[0]
    ratios, times = [], {}
    for name in args.presets:
        for precision in args.precision:
            run = bench_compile if args.compile else bench
            a, b, setup = run(name, data, args.repeats, args.device, precision)
            ratios.append(a / b)
            times[name, precision] = b if args.compile else a
            if name == headline and precision == args.precision[0]:
                print_flops(setup, times[name, precision], args.peak_gflops)
    if {"fp32", "bf16"} <= set(args.precision):
        speedup = min(times[n, "fp32"] / times[n, "bf16"] for n in args.presets)
        print(f"bf16_speedup={speedup:.3f}")
    if args.compile:
        print(f"compile_speedup={ratios[args.presets.index(headline) * len(args.precision)]:.3f}")
    else:
        print(f"overhead={max(ratios):.3f}")


if __name__ == "__main__":
    main()
