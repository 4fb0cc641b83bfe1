"""Twin divergence through ``PushingEnv``: how much one push shows of the hidden properties.

The ``omnipush-sim`` catalogue makes every visible shape twice ("twins", ``look_alike_pairs``):
same footprint, colour and height, different weight placement and pusher friction. Only motion can
tell them apart, so a model can adapt to an object only as far as twins diverge within what it sees.
For every pair and each of ``--pushes`` push sequences, both twins start at rest at the same seeded
pose near the view centre and get the same actions (direction, offset) through the public env: the
direction and offset are drawn once, as the generator draws them (a non-grazing centre ray, the end
kept in view), from the first twin's state; at push 1 the twins' states are identical, so the push
starts at the same point for both (checked). A push is what a 2 + 10 frame prediction covers (12
frames). Chained pushes (``--chained``, default 5) continue each twin from its own state with the
same action sequence.

Measured, per push (at push 1 and at the end of the chain):

* twin PSNR at 32 px: both twins' frames area-downsampled to 32 px (``downsample_pixels``), the
  MSE pooled over the push's frames after the first (all pixels and channels), PSNR =
  10 log10(1 / MSE) per push (capped at ``MAX_DB`` when the frames are identical); printed as the
  mean of the per-push PSNR and as the PSNR of the mean MSE over all pushes;
* the largest displacement (pixels at 32 px, ``VIEW_SIZE / 32`` m each) between corresponding
  footprint vertices (``spec.parts``) placed by each twin's final pose, and the share of pushes where
  it reaches 1 px.

Target: ``twin_psnr32 <= 30`` dB and ``frac_ge1px >= 0.7`` at push 1 (a single push separates twins).
The last line is ``twin_psnr32=<PSNR of the MSE pooled over all pushes, dB> frac_ge1px=<share>``,
followed on the same line by ``twin_psnr32_mean=<mean of the per-push PSNR>`` (which weighs the
pushes where twins barely differ as much as the others; it is the higher, stricter figure).

``--measure-size 64`` takes the same figures at 64 px (the last line's keys then read ``twin_psnr64``
...), the reference for a model trained at 64 px.

Usage: ``MUJOCO_GL=egl python experiments/adaptation_signal.py [--pushes 8 --pairs 35 --chained 5]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from evf_rl.envs.objects import FAMILIES, catalogue  # noqa: E402
from evf_rl.envs.pushing import MAX_PUSH_OFFSET, PUSH_DISTANCE, VIEW_SIZE, recentre_radius  # noqa: E402
from evf_rl.utils.io import atomic_write_text  # noqa: E402

# torch, tensordict and the env are imported in main(): ``--help`` stays instant.

SIZE = 32  # the resolution the figures are taken at (the target's; --measure-size changes it)
MAX_DB = 60.0  # PSNR of a push whose measured frames are identical (MSE 0)
_START_SPREAD = 0.02  # start positions uniform in +-2 cm around the view centre


def draw_action(physics, rng: np.random.Generator, *, max_tries: int = 64) -> tuple[float, float]:
    """(direction in radians, lateral offset in metres) valid for ``physics``' object.

    As the generator draws pushes (an offset of up to 0.7 of the footprint radius, here capped at
    the push action's ``MAX_PUSH_OFFSET``): the centre ray must hit at the drawn offset and the
    nominal end stays within the re-centre radius; else a centre-line push toward the view centre.
    """
    pose, radius, limit = physics.object_pose(), physics.spec.footprint_radius, recentre_radius(physics.spec)
    for _ in range(max_tries):
        direction = float(rng.uniform(-math.pi, math.pi))
        offset = float(np.clip(rng.uniform(-0.7, 0.7) * radius, -MAX_PUSH_OFFSET, MAX_PUSH_OFFSET))
        end = pose[:2] + PUSH_DISTANCE * np.array([math.cos(direction), math.sin(direction)])
        if np.hypot(*end) <= limit and physics.push_start(direction, offset) is not None:
            return direction, offset
    return math.atan2(-pose[1], -pose[0]), 0.0


def corners(spec, pose) -> np.ndarray:
    """World ``(x, y)`` of all footprint vertices of ``spec`` at ``pose = (x, y, yaw)``: ``[N, 2]``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    verts = np.concatenate(spec.parts)
    return verts @ np.array([[c, s], [-s, c]]) + np.asarray(pose[:2])


def measure(push_a, push_b, spec, size: int = SIZE) -> tuple[float, float]:
    """(MSE at ``size`` px over the frames after the first, largest vertex displacement in ``size`` px
    pixels); the frames are area-averaged from their render size to ``size``."""
    from evf_rl.utils.pixels import downsample_pixels

    factor = push_a["pixels"].shape[-1] // size
    fa = downsample_pixels(push_a["pixels"][1:], factor).double() / 255.0
    fb = downsample_pixels(push_b["pixels"][1:], factor).double() / 255.0
    mse = float(((fa - fb) ** 2).mean())
    pa, pb = (p["object_pose"][-1].double().numpy() for p in (push_a, push_b))
    disp = float(np.linalg.norm(corners(spec, pa) - corners(spec, pb), axis=1).max()) * size / VIEW_SIZE
    return mse, disp


def psnr(mse) -> np.ndarray:
    return np.minimum(MAX_DB, 10 * np.log10(1.0 / np.maximum(np.asarray(mse, dtype=float), 1e-30)))


def summary(mse: np.ndarray, disp: np.ndarray, size: int = SIZE) -> str:
    return (f"PSNR{size} per-push mean {psnr(mse).mean():6.2f} dB, of mean MSE {float(psnr(mse.mean())):6.2f} dB; "
            f"max vertex displacement median {np.median(disp):5.2f} px, >= 1 px in {np.mean(disp >= 1):.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pushes", type=int, default=8, help="push sequences per look-alike pair")
    parser.add_argument("--pairs", type=int, default=None, help="only the first N pairs (quick runs)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, default=64, help="render size (a multiple of --measure-size)")
    parser.add_argument("--measure-size", type=int, default=SIZE,
                        help=f"the resolution the figures are taken at (default {SIZE}, the target's)")
    parser.add_argument("--chained", type=int, default=5, help="pushes per chained sequence (1: single pushes only)")
    parser.add_argument("--out", type=Path, default=None,
                        help="also write the last line's figures to OUT/results.json (what `evf-rl reproduce` reads)")
    args = parser.parse_args()
    size = args.measure_size
    if size < 1 or args.image_size % size or args.chained < 1 or args.pushes < 1:
        parser.error(f"--image-size ({args.image_size}) must be a multiple of --measure-size ({size}); "
                     "--chained and --pushes at least 1")

    import torch
    from tensordict import TensorDict
    from tqdm.auto import tqdm

    from evf_rl.envs import PushingEnv

    cat = catalogue("omnipush-sim")
    pairs = cat.look_alike_pairs()[: args.pairs]
    rng = np.random.default_rng(args.seed)
    env_a, env_b = (PushingEnv(catalogue="omnipush-sim", image_size=args.image_size) for _ in range(2))
    # (mse, disp) of every sequence's first push and of its last chained push; the family of each sequence
    first, last, families = [], [], []
    still = shrunk = 0  # pushes that moved the first twin < 1 mm; chained pushes twin b needed a smaller offset
    bar = tqdm(total=len(pairs) * args.pushes, desc="twin pushes", unit="seq")
    for a, b in pairs:
        spec = cat.objects[a]
        assert cat.objects[b].appearance() == spec.appearance(), (a, b)
        for _ in range(args.pushes):
            pose = np.array([*rng.uniform(-_START_SPREAD, _START_SPREAD, 2), rng.uniform(-math.pi, math.pi)])
            tds = [env.reset(TensorDict({"object_id": torch.tensor(oid), "init_object_pose": torch.as_tensor(pose)},
                                        [])) for env, oid in ((env_a, a), (env_b, b))]
            for k in range(args.chained):
                direction, offset = draw_action(env_a.physics, rng)
                if k == 0:  # same state, same shape: the same contact
                    assert np.allclose(env_a.push_start(direction, offset), env_b.push_start(direction, offset))
                elif env_b.physics.push_start(direction, offset) is None:
                    shrunk += 1
                action = torch.tensor([direction / math.pi, offset / MAX_PUSH_OFFSET], dtype=torch.float32)
                before = env_a.object_pose()[:2].copy()
                tds = [env.step(td.set("action", action))["next"] for env, td in zip((env_a, env_b), tds)]
                still += int(np.hypot(*(env_a.object_pose()[:2] - before)) < 1e-3)
                if k == 0:
                    first.append(measure(tds[0]["push"], tds[1]["push"], spec, size))
                if k == args.chained - 1 and args.chained > 1:
                    last.append(measure(tds[0]["push"], tds[1]["push"], spec, size))
            families.append(spec.family)
            bar.update()
    bar.close()
    for env in (env_a, env_b):
        env.close()

    mse, disp = np.array(first).T
    fam = np.array(families)
    print(f"{len(pairs)} look-alike pairs x {args.pushes} pushes, rendered at {args.image_size} px, measured at "
          f"{size} px ({1000 * VIEW_SIZE / size:.1f} mm/px), seed {args.seed}; {still} of "
          f"{len(first) * args.chained} pushes moved the first twin < 1 mm; "
          f"{int((mse == 0).sum())} single pushes gave identical {size} px frames (PSNR capped at {MAX_DB:g} dB)")
    for f in FAMILIES:
        sel = fam == f
        if sel.any():
            print(f"  {f:<8} ({sel.sum() // args.pushes:2d} pairs) {summary(mse[sel], disp[sel], size)}")
    print(f"single push, all: {summary(mse, disp, size)}")
    if last:
        mse_c, disp_c = np.array(last).T
        print(f"chained, end of push {args.chained} (not the target; twin b needed a smaller offset in "
              f"{shrunk} of {len(last) * (args.chained - 1)} later pushes): {summary(mse_c, disp_c, size)}")
    figures = {f"twin_psnr{size}": round(float(psnr(mse.mean())), 2), "frac_ge1px": round(float(np.mean(disp >= 1)), 3),
               f"twin_psnr{size}_mean": round(float(psnr(mse).mean()), 2)}
    if args.out is not None:
        record = {"figures": figures, "pairs": len(pairs), "pushes": args.pushes, "seed": args.seed,
                  "image_size": args.image_size, "measure_size": size, "chained": args.chained}
        atomic_write_text(args.out / "results.json", json.dumps(record, indent=2) + "\n")
    print(" ".join(f"{k}={v}" for k, v in figures.items()))


if __name__ == "__main__":
    main()
