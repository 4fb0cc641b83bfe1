"""Dataset generation throughput: evf-rl's generator against the naive TorchRL pixel path.

Naive: the same task as a dm_control ``control.Environment`` (one episode = one push), wrapped by
TorchRL's ``DMControlWrapper(from_pixels=True)`` and stepped frame by frame (``rollout``), which
renders every frame with ``physics.render``. Fast: :func:`evf_rl.data.generate.generate_dataset`
(rasterised frames, spawn workers), worker start-up and shard writing included. Both use the same
mix of objects (families in turn: their physics costs differ by 2x).

Both run in this process (the fast path's workers are spawned children). These machines are shared
and their speed drifts by tens of per cent within minutes, so each fast run is paired with naive
runs just before and after it, and the result is the median ratio over ``--repeats`` pairs. A third
measurement splits the fast path's CPU per push into its stages in one process (physics, rendering,
writing) and says how much more CPU a push takes when both cores are busy: it bounds what more work
on rendering or writing could gain. The last line printed is
``speedup=<median over pairs of naive ms per push / fast ms per push>``.

Usage: ``MUJOCO_GL=egl python benchmarks/bench_generate.py [--objects 32 --pushes 100 --workers 2]``
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

# torch and torchrl are imported inside naive_ms_per_push: the fast path's spawned workers re-run
# this module's top level (as ``__mp_main__``), and importing torchrl there would add ~4 s of CPU per
# worker that has nothing to do with the generator (``evf-rl generate``'s entry module is light).
from evf_rl.data.generate import generate_dataset  # noqa: E402
from evf_rl.envs.objects import catalogue  # noqa: E402
from evf_rl.envs.push_tasks import make_environment  # noqa: E402
from evf_rl.envs.pushing import FRAMES_PER_PUSH


def _cpu_seconds() -> float:
    """CPU time of this process and its finished children (the spawned workers)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _one_per_family(n: int) -> list[int]:
    """The first n object ids taking the families in turn (object costs differ by family)."""
    cat = catalogue()
    by_family: dict[str, list[int]] = {}
    for i in range(len(cat.objects)):
        by_family.setdefault(cat.objects[i].family, []).append(i)
    order = [ids[k] for k in range(max(map(len, by_family.values()))) for ids in by_family.values() if k < len(ids)]
    return sorted(order[:n])


def naive_ms_per_push(object_ids, pushes: int, image_size: int) -> tuple[float, float]:
    """(wall, CPU) ms per 12-frame push with ``DMControlWrapper(from_pixels=True)``."""
    import torch
    from torchrl.envs.libs.dm_control import DMControlWrapper

    cat = catalogue()
    envs = [DMControlWrapper(make_environment(cat.objects[i], seed=i, image_size=image_size), from_pixels=True,
                             pixels_only=False, camera_id="top",
                             render_kwargs=dict(height=image_size, width=image_size)) for i in object_ids]

    def policy(td):  # replay the nominal velocity of the current push
        return td.set("action", td["push_velocity"].to(torch.float64))

    for env in envs:  # GL context and first renders outside the timing (the fast path's timing includes
        # its worker start-up and shard writing: the comparison is conservative)
        env.rollout(2, policy, auto_reset=True)
    start, cpu = time.perf_counter(), _cpu_seconds()
    frames = 0
    for env in envs:
        for _ in range(pushes):
            td = env.reset()
            roll = env.rollout(FRAMES_PER_PUSH - 1, policy, auto_reset=False, tensordict=td)
            frames += 1 + roll.shape[0]
    elapsed, cpu = time.perf_counter() - start, _cpu_seconds() - cpu
    assert frames == len(object_ids) * pushes * FRAMES_PER_PUSH, frames
    n = len(object_ids) * pushes
    return 1000 * elapsed / n, 1000 * cpu / n


def fast_ms_per_push(n_objects: int, pushes: int, image_size: int, workers: int) -> tuple[float, float]:
    """(wall, CPU of all processes) ms per push of ``generate_dataset``, shards written included."""
    out = tempfile.mkdtemp(prefix="bench-generate-")
    try:
        start, cpu = time.perf_counter(), _cpu_seconds()
        generate_dataset(out, objects=n_objects, pushes_per_object=pushes, workers=workers, image_size=image_size,
                         progress=False)
        n = n_objects * pushes
        return 1000 * (time.perf_counter() - start) / n, 1000 * (_cpu_seconds() - cpu) / n
    finally:
        shutil.rmtree(out, ignore_errors=True)


def fast_breakdown(object_ids, pushes: int, image_size: int) -> dict[str, float]:
    """CPU ms per push of the fast path's three stages, in this process (one core, nothing beside it).

    ``simulate`` is the physics with push sampling and bookkeeping, ``render`` the rasteriser,
    ``write`` the atomic shard write (checksums, fsync).
    """
    from evf_rl.data.generate import simulate_object
    from evf_rl.data.shards import write_shard
    from evf_rl.envs.pushing import pusher_mask_np
    from evf_rl.envs.rendering import RasterRenderer

    cat, renderer = catalogue(), RasterRenderer(image_size=image_size)
    out = tempfile.mkdtemp(prefix="bench-generate-stages-")
    spent = {"simulate": 0.0, "render": 0.0, "write": 0.0}
    try:
        for oid in object_ids:
            spec = cat.objects[oid]
            t0 = time.process_time()
            arrays, poses, pusher = simulate_object(spec, rng=np.random.default_rng(oid), num_pushes=pushes,
                                                    image_size=image_size)
            t1 = time.process_time()
            renderer.set_objects([spec])
            arrays["pixels"] = renderer.render(poses, pusher)
            arrays["pusher_mask"] = pusher_mask_np(arrays["pusher_pos"], image_size)
            t2 = time.process_time()
            write_shard(out, oid, arrays, {"spec": spec.to_dict(), "split": "seen", "num_pushes": pushes,
                                           "frames_per_push": FRAMES_PER_PUSH})
            t3 = time.process_time()
            for key, dt in zip(spent, (t1 - t0, t2 - t1, t3 - t2)):
                spent[key] += dt
    finally:
        shutil.rmtree(out, ignore_errors=True)
    n = len(object_ids) * pushes
    return {key: 1000 * v / n for key, v in spent.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=32, help="objects for the fast path (4 of each family)")
    parser.add_argument("--pushes", type=int, default=100,
                        help="pushes per object, fast path (evf-rl generate's default)")
    parser.add_argument("--naive-objects", type=int, default=8,
                        help="objects for the naive path, taken one per family in turn (the same mix)")
    parser.add_argument("--naive-pushes", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stage-objects", type=int, default=8, help="objects for the per-stage breakdown")
    parser.add_argument("--stage-pushes", type=int, default=100, help="pushes per object, per-stage breakdown")
    args = parser.parse_args()
    naive_ids = _one_per_family(args.naive_objects)

    def naive_now() -> tuple[float, float]:
        return naive_ms_per_push(naive_ids, args.naive_pushes, args.image_size)

    # each fast run is paired with naive runs just before and after it, so that both see the same
    # state of the (shared, noisy) machine; the result is the median ratio over the pairs
    ratios, naive_cpu, fast_cpu = [], [], []
    for _ in range(args.repeats):
        before = naive_now()
        wall, cpu = fast_ms_per_push(args.objects, args.pushes, args.image_size, args.workers)
        after = naive_now()
        naive = (before[0] + after[0]) / 2
        ratios.append(naive / wall)
        naive_cpu.append((before[1] + after[1]) / 2)
        fast_cpu.append(cpu)
        print(f"naive {naive:.1f} ms/push (cpu {naive_cpu[-1]:.1f})   fast {wall:.1f} ms/push "
              f"(cpu {cpu:.1f}, all processes)   ratio {ratios[-1]:.2f}   load {os.getloadavg()[0]:.1f}", flush=True)
    naive_wall = naive_now()[0]
    stages = fast_breakdown(_one_per_family(args.stage_objects), args.stage_pushes, args.image_size)
    print("fast path stages, CPU ms per push in one process: "
          + ", ".join(f"{k} {v:.2f}" for k, v in stages.items())
          + f" (naive {naive_wall:.1f} ms/push just before); with free rendering and writing and "
            f"{args.workers} workers scaling perfectly the ratio would be "
            f"{args.workers * naive_wall / stages['simulate']:.1f}; "
            f"with {args.workers} workers a push took {statistics.median(fast_cpu) / sum(stages.values()):.2f}x "
            f"the CPU of one process")
    mb_per_1000 = args.image_size**2 * FRAMES_PER_PUSH * (3 + 1) * 1000 / 1e6  # uint8 pixels + bool mask
    print(f"naive: DMControlWrapper(from_pixels=True); fast: generate_dataset, {args.workers} workers; "
          f"~{mb_per_1000:.0f} MB on disk per 1000 pushes; ratio over {args.repeats} pairs min {min(ratios):.2f} "
          f"median {statistics.median(ratios):.2f} max {max(ratios):.2f}; CPU ratio "
          f"{statistics.median(naive_cpu) / statistics.median(fast_cpu):.2f}")
    print(f"speedup={statistics.median(ratios):.2f}")

if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
