"""Physics of the pushing task against a ten times finer reference: accuracy, plausibility, cost.

Both simulate the same pushes: for each object (families in turn) the object rests at the view
centre with a seeded yaw, a push is sampled as the generator samples it (ray-cast start, random
direction and offset) and the pusher runs at the push speed for twelve frame intervals (1.08 s,
what a push and the next settling interval take). The task's settings (``evf_rl.envs.pushing``: dt = 5 ms, elliptic cones, Newton)
are compared with the same model at ``--reference-dt`` (default 0.5 ms); ``--dt``,
``--tolerance``, ``--option NAME=VALUE`` (any numeric ``mjOption`` field) and ``--solref`` try other
settings for the task side, as one would before changing them.

Printed: the final pose error against the reference (mm, degrees), the deepest floor and pusher
penetration and the largest tilt over the run (sampled every 9 ms), and the CPU per push of both;
the last line is ``cost_ratio=<reference CPU / task CPU>``. ``--check-reference`` also runs the
reference at half its step and with 1 % more pusher friction, and prints how far each moves the
reference's final position: a push whose outcome moves by millimetres under either (one on the edge
of sliding along the pusher, say) is sensitive, and no step size reproduces it within a millimetre.

Usage: ``python benchmarks/bench_physics.py [--per-family 3] [--dt 0.005] [--tolerance 1e-8]
[--option impratio=10] [--solref 0.02 1] [--check-reference]``
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from evf_rl.envs.objects import FAMILIES, catalogue  # noqa: E402
from evf_rl.envs.pushing import PUSH_DURATION, FRAME_DT, PUSH_SPEED, PushingPhysics, sample_push  # noqa: E402

_SAMPLE_EVERY = 0.009  # s between plausibility checks


def simulate(spec, seed: int, *, dt: float, tolerance: float | None = None, options: dict[str, float] | None = None,
             solref: tuple[float, float] | None = None) -> dict[str, float | np.ndarray]:
    """One settled push of ``spec`` at timestep ``dt``: final pose, worst penetration / tilt, CPU seconds.

    ``options`` sets fields of MuJoCo's ``mjOption`` (e.g. ``{"impratio": 10}``); ``solref`` every
    geom's ``(timeconst, dampratio)``.
    """
    physics = PushingPhysics.from_spec(spec)
    physics.model.opt.timestep = dt
    if tolerance is not None:
        physics.model.opt.tolerance = tolerance
    for name, value in (options or {}).items():
        setattr(physics.model.opt, name, type(getattr(physics.model.opt, name))(value))
    if solref is not None:
        physics.model.geom_solref[:] = solref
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


def _pose_error(pose: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """(position error in mm, yaw error in degrees) of ``pose`` against ``reference``."""
    d = pose - reference
    return 1000 * math.hypot(d[0], d[1]), abs(math.degrees((d[2] + math.pi) % (2 * math.pi) - math.pi))


def _parse_options(items: list[str]) -> dict[str, float]:
    """``["impratio=10", ...]`` -> ``{"impratio": 10.0}``, each name a numeric field of ``mjOption``."""
    opt = mujoco.MjOption()
    options = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not isinstance(getattr(opt, name, None), (int, float)):
            raise SystemExit(f"--option {item!r}: expected NAME=VALUE with NAME a numeric mjOption field "
                             f"(e.g. impratio, noslip_iterations, iterations)")
        try:
            options[name] = float(value)
        except ValueError:
            raise SystemExit(f"--option {item!r}: {value!r} is not a number") from None
    return options


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-family", type=int, default=3, help="objects of each shape family")
    parser.add_argument("--dt", type=float, default=None, help="task timestep to try (default: the task's)")
    parser.add_argument("--tolerance", type=float, default=None, help="Newton tolerance to try (default: the task's)")
    parser.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                        help="an mjOption field for the task side, e.g. impratio=10 or noslip_iterations=5 (repeatable)")
    parser.add_argument("--solref", type=float, nargs=2, default=None, metavar=("TIMECONST", "DAMPRATIO"),
                        help="every geom's contact solref for the task side")
    parser.add_argument("--reference-dt", type=float, default=0.0005)
    parser.add_argument("--check-reference", action="store_true",
                        help="also the reference against half its step and 1 %% more pusher friction")
    args = parser.parse_args()
    options = _parse_options(args.option)
    cat = catalogue()
    ids = [i for f in FAMILIES for i in [j for j, o in enumerate(cat.objects) if o.family == f][:args.per_family]]
    task_dt = args.dt or PushingPhysics.from_spec(cat.objects[0]).model.opt.timestep
    rows = []
    for i in ids:
        spec = cat.objects[i]
        task = simulate(spec, i, dt=task_dt, tolerance=args.tolerance, options=options,
                        solref=None if args.solref is None else tuple(args.solref))
        ref = simulate(spec, i, dt=args.reference_dt)
        row = {"id": i, "error": _pose_error(task["pose"], ref["pose"]), "task": task, "ref": ref,
               "moved": 1000 * math.hypot(*(ref["pose"][:2]))}
        if args.check_reference:  # the reference at half its step, and with 1 % more pusher friction
            row["half_step"] = _pose_error(ref["pose"], simulate(spec, i, dt=args.reference_dt / 2)["pose"])
            rougher = dataclasses.replace(spec, pusher_friction=1.01 * spec.pusher_friction)
            row["friction"] = _pose_error(ref["pose"], simulate(rougher, i, dt=args.reference_dt)["pose"])
        rows.append(row)
    err = np.array([r["error"] for r in rows])
    print(f"{len(ids)} pushes ({args.per_family} per family); task dt {1000 * task_dt:g} ms"
          f"{'' if args.tolerance is None else f', tolerance {args.tolerance:g}'}"
          f"{''.join(f', {k} {v:g}' for k, v in options.items())}"
          f"{'' if args.solref is None else f', solref {args.solref[0]:g} {args.solref[1]:g}'}; reference dt "
          f"{1000 * args.reference_dt:g} ms; the object moved {np.mean([r['moved'] for r in rows]):.1f} mm on average")
    print(f"final position error mean {err[:, 0].mean():.2f} / median {np.median(err[:, 0]):.2f} / max {err[:, 0].max():.2f} mm; "
          f"yaw error mean {err[:, 1].mean():.2f} / max {err[:, 1].max():.2f} deg")
    if args.check_reference:
        worst = rows[int(err[:, 0].argmax())]
        for key, what in (("half_step", f"the reference against dt {500 * args.reference_dt:g} ms"),
                          ("friction", "the reference against 1 % more pusher friction")):
            e = np.array([r[key][0] for r in rows])
            print(f"{what}: position mean {e.mean():.2f} / max {e.max():.2f} mm (object {rows[int(e.argmax())]['id']}); "
                  f"at the task's largest error (object {worst['id']}) {worst[key][0]:.2f} mm")
    task = [r["task"] for r in rows]
    print(f"worst penetration floor {1000 * max(t['floor'] for t in task):.2f} mm, pusher "
          f"{1000 * max(t['pusher'] for t in task):.2f} mm; worst tilt {math.degrees(max(t['tilt'] for t in task)):.2f} deg")
    task_cpu, ref_cpu = sum(t["cpu"] for t in task), sum(r["ref"]["cpu"] for r in rows)
    print(f"CPU per push: task {1000 * task_cpu / len(rows):.2f} ms, reference {1000 * ref_cpu / len(rows):.2f} ms")
    print(f"cost_ratio={ref_cpu / task_cpu:.2f}")


if __name__ == "__main__":
    main()
