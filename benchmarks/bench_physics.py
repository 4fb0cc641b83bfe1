"""Physics of the pushing task against a ten times finer reference: accuracy, plausibility, cost.

Both simulate the same pushes: for each object (families in turn) the object rests at the view
centre with a seeded yaw, a push is sampled as the generator samples it (ray-cast start, random
direction and offset) and the pusher runs at the push speed for twelve frame intervals (1.08 s,
what a push and the next settling interval take). The task's settings (``evf_rl.envs.pushing``: dt = 5 ms, elliptic cones, Newton)
are compared with the same model at ``--reference-dt`` (default 0.5 ms); ``--dt`` and
``--tolerance`` try other settings for the task side, as one would before changing them.

Printed: the final pose error against the reference (mm, degrees), the deepest floor and pusher
penetration and the largest tilt over the run (sampled every 9 ms), and the CPU per push of both;
the last line is ``cost_ratio=<reference CPU / task CPU>``.

Usage: ``python benchmarks/bench_physics.py [--per-family 3] [--dt 0.005] [--tolerance 1e-8]``
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from evf_rl.envs.objects import FAMILIES, catalogue  # noqa: E402
from evf_rl.envs.pushing import PUSH_DURATION, FRAME_DT, PUSH_SPEED, PushingPhysics, sample_push  # noqa: E402

_SAMPLE_EVERY = 0.009  # s between plausibility checks


def simulate(spec, seed: int, *, dt: float, tolerance: float | None = None) -> dict[str, float | np.ndarray]:
    """One settled push of ``spec`` at timestep ``dt``: final pose, worst penetration / tilt, CPU seconds."""
    physics = PushingPhysics.from_spec(spec)
    physics.model.opt.timestep = dt
    if tolerance is not None:
        physics.model.opt.tolerance = tolerance
    rng = np.random.default_rng(seed)
    physics.set_object_pose((0.0, 0.0, rng.uniform(-math.pi, math.pi)))
    direction, start = sample_push(physics, rng)
    physics.set_pusher(start)
    physics.set_pusher_velocity(PUSH_SPEED * np.array([math.cos(direction), math.sin(direction)]))
    steps = round((PUSH_DURATION + FRAME_DT) / dt)
    chunk = max(1, round(_SAMPLE_EVERY / dt))
    floor = pusher = tilt = cpu = 0.0
    done = 0
    while done < steps:
        n = min(chunk, steps - done)
        t = time.process_time()
        mujoco.mj_step(physics.model.ptr, physics.data.ptr, n)
        cpu += time.process_time() - t
        done += n
        depth = physics.penetration()
        floor, pusher, tilt = max(floor, depth["floor"]), max(pusher, depth["pusher"]), max(tilt, physics.tilt())
    return {"pose": physics.object_pose(), "floor": floor, "pusher": pusher, "tilt": tilt, "cpu": cpu}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-family", type=int, default=3, help="objects of each shape family")
    parser.add_argument("--dt", type=float, default=None, help="task timestep to try (default: the task's)")
    parser.add_argument("--tolerance", type=float, default=None, help="Newton tolerance to try (default: the task's)")
    parser.add_argument("--reference-dt", type=float, default=0.0005)
    args = parser.parse_args()
    cat = catalogue()
    ids = [i for f in FAMILIES for i in [j for j, o in enumerate(cat.objects) if o.family == f][:args.per_family]]
    task_dt = args.dt or PushingPhysics.from_spec(cat.objects[0]).model.opt.timestep
    rows = []
    for i in ids:
        task = simulate(cat.objects[i], i, dt=task_dt, tolerance=args.tolerance)
        ref = simulate(cat.objects[i], i, dt=args.reference_dt)
        d = task["pose"] - ref["pose"]
        rows.append((1000 * math.hypot(d[0], d[1]), abs(math.degrees((d[2] + math.pi) % (2 * math.pi) - math.pi)),
                     1000 * task["floor"], 1000 * task["pusher"], math.degrees(task["tilt"]), task["cpu"], ref["cpu"],
                     1000 * math.hypot(*(ref["pose"][:2]))))
    r = np.array(rows)
    print(f"{len(ids)} pushes ({args.per_family} per family); task dt {1000 * task_dt:g} ms"
          f"{'' if args.tolerance is None else f', tolerance {args.tolerance:g}'}; reference dt "
          f"{1000 * args.reference_dt:g} ms; the object moved {r[:, 7].mean():.1f} mm on average")
    print(f"final position error mean {r[:, 0].mean():.2f} / median {np.median(r[:, 0]):.2f} / max {r[:, 0].max():.2f} mm; "
          f"yaw error mean {r[:, 1].mean():.2f} / max {r[:, 1].max():.2f} deg")
    print(f"worst penetration floor {r[:, 2].max():.2f} mm, pusher {r[:, 3].max():.2f} mm; worst tilt {r[:, 4].max():.2f} deg")
    print(f"CPU per push: task {1000 * r[:, 5].mean():.2f} ms, reference {1000 * r[:, 6].mean():.2f} ms")
    print(f"cost_ratio={r[:, 6].sum() / r[:, 5].sum():.2f}")


if __name__ == "__main__":
    main()
