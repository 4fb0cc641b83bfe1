"""Is SAVP's loss to the oracle what hedging between the look-alike twins costs?

A model without the hidden properties cannot tell an object from its look-alike twin, so under a
pixel loss its best guess is about the average of the two futures. This probe takes a trained
oracle (c = the true hidden properties) and, on the evaluation's unseen query clips, draws one
seeded sample with the object's own properties and one with its twin's (the same random draws),
then scores, per clip and against the ground truth:

* ``own``: the oracle with the right properties;
* ``twin``: with the twin's (the support-swap test of ``evf-rl evaluate``);
* ``hedge``: the pixel average of the two predictions, a model that hedges between the twins;
* ``mean``: the oracle given the mean of the twins' properties (the dataset's ``"look_alike_properties"``),
  which says which pair the object belongs to but not which twin: what knowing the twin is worth to
  this trained oracle (``train --oracle-properties look-alike`` trains a model on that c instead);
* ``SAVP``: the SAVP run's own seeded sample, if ``--savp`` is given.

It prints the mean single-sample PSNR of each over the predicted frames, the paired differences
``own - hedge``, ``own - mean``, ``own - SAVP`` and ``hedge - SAVP`` with 95 % paired-bootstrap intervals, and how
much the properties move the prediction: the PSNR between the own and the twin prediction. If
``hedge - SAVP`` is about 0, SAVP behaves like the hedge, and the oracle's gain over it is bounded by
how far apart the generator draws the twins' futures.

Usage: ``python experiments/probe_context_hedge.py --data data/omnipush-sim --oracle runs/oracle-cpu
--savp runs/savp-cpu``. The clips, support sets and twins are those of ``evf-rl evaluate`` with the
same ``--seed``, ``--clips-per-object``, ``--support-size`` and horizon. ``--score-size 32`` scores a
64 px model's predictions and the ground truth area-averaged to 32 px, on the scale of a 32 px model's
figures. The last line is
``own_minus_hedge=<dB> hedge_minus_savp=<dB, or nan without --savp> own_vs_twin_psnr=<dB>``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm


def clip_psnr(pred: torch.Tensor, target: torch.Tensor, horizon: int, factor: int = 1) -> torch.Tensor:
    """Per clip: the mean over the first ``horizon`` frames of the per-frame PSNR (``evf-rl evaluate``'s),
    ``[B, K, 3, H, W]`` in [0, 1] -> ``[B]``; both area-averaged by ``factor`` first."""
    from evf_rl.evaluation.metrics import DEFAULT_PSNR_MAX_DB, psnr
    from evf_rl.utils.pixels import downsample_pixels

    pred, target = (downsample_pixels(x[:, :horizon], factor) for x in (pred, target))
    return psnr(pred, target, max_db=DEFAULT_PSNR_MAX_DB).mean(-1)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--oracle", type=Path, required=True, help="a trained oracle run")
    p.add_argument("--savp", type=Path, default=None, help="a trained SAVP run to compare with the hedge")
    p.add_argument("--split", default="unseen")
    p.add_argument("--horizon", type=int, nargs="+", default=[10, 20],
                   help="predicted frames, as evf-rl evaluate's --horizon (the longest fixes the query clips)")
    p.add_argument("--clips-per-object", type=int, default=4)
    p.add_argument("--support-size", type=int, default=5, help="as evf-rl evaluate's (it fixes the query clips)")
    p.add_argument("--support-length", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--score-size", type=int, default=None,
                   help="score at this frame size, predictions and ground truth area-averaged (default: the model's)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    from evf_rl.data import EpisodicDataset
    from evf_rl.evaluation.clips import select_clips, swap_partners
    from evf_rl.evaluation.comparisons import with_context_of
    from evf_rl.evaluation.sampling import derive_seed, make_draw
    from evf_rl.evaluation.statistics import paired_bootstrap_ci
    from evf_rl.training import load_world_model

    oracle = load_world_model(args.oracle).eval()
    if getattr(oracle, "kind", None) != "oracle":
        raise SystemExit(f"--oracle {args.oracle}: expected an oracle run, got a {getattr(oracle, 'kind', '?')!r} run")
    savp = load_world_model(args.savp).eval() if args.savp is not None else None
    size = int(oracle.image_size) if args.score_size is None else args.score_size
    if savp is not None and int(savp.image_size) != int(oracle.image_size):
        raise SystemExit(f"--savp {args.savp} works at {savp.image_size} px, --oracle {args.oracle} at {oracle.image_size}")
    if size < 1 or oracle.image_size % size:
        raise SystemExit(f"--score-size {size} must divide the models' frame size {oracle.image_size}")
    factor = int(oracle.image_size) // size
    C, K = int(oracle.context_frames), max(args.horizon)
    L = C + K
    dataset = EpisodicDataset(args.data, split=args.split, clip_length=L, support_size=0,
                              support_length=args.support_length, with_actions=True, seed=args.seed,
                              image_size=oracle.image_size)
    support, queries, _ = select_clips(dataset, clip_length=L, support_size=args.support_size,
                                       support_length=args.support_length, clips_per_object=args.clips_per_object,
                                       seed=args.seed)
    objects = sorted(queries)
    twin_of, _ = swap_partners(dataset, support_size=args.support_size, support_length=args.support_length,
                               seed=args.seed, objects=objects)
    objects = [o for o in objects if twin_of[o] is not None]
    if not objects:
        raise SystemExit(f"{args.data}: no {args.split!r} object has a look-alike twin with room for a support set")
    names = ("own", "twin", "hedge", "mean", "SAVP", "own vs twin")
    scores: dict[tuple[int, str], list[float]] = {(h, name): [] for h in args.horizon for name in names}
    for o in tqdm(objects, desc="objects"):
        td = dataset.load([o] * len(queries[o]), queries[o], [support[o]] * len(queries[o]), clip_length=L,
                          support_length=args.support_length)
        target = td["query", "pixels"][:, C:].float().div(255.0)
        swapped = with_context_of(td, td[:1], torch.as_tensor(dataset.object_properties(twin_of[o]))[None])
        pair_mean = td.copy().set("object_properties", td["look_alike_properties"])  # shallow: no pixels copied
        preds = {}
        with torch.no_grad():
            for name, batch, model in (("own", td, oracle), ("twin", swapped, oracle), ("mean", pair_mean, oracle),
                                       ("SAVP", td, savp)):
                if model is None:
                    continue
                gen = torch.Generator().manual_seed(derive_seed(args.seed, o, 3))  # evaluate's swap draws
                preds[name] = make_draw(model, batch, C)(1, gen)[:, 0]
        preds["hedge"] = 0.5 * (preds["own"] + preds["twin"])
        for h in args.horizon:
            for name, pred in preds.items():
                scores[h, name].extend(clip_psnr(pred, target, h, factor).tolist())
            scores[h, "own vs twin"].extend(clip_psnr(preds["twin"], preds["own"], h, factor).tolist())

    boot = {"num_resamples": 10_000, "confidence": 0.95, "seed": args.seed}
    diffs = {}
    for h in args.horizon:
        print(f"\n{len(scores[h, 'own'])} clips of {len(objects)} {args.split} objects with a twin, {C} + {h} frames, "
              f"one seeded sample each; single-sample PSNR at {size} px:")
        for name in ("own", "twin", "hedge", "mean", "SAVP"):
            if scores[h, name]:
                print(f"{name:>6}: {np.mean(scores[h, name]):.2f} dB")
        print(f"the own and the twin prediction differ by PSNR {np.mean(scores[h, 'own vs twin']):.2f} dB")
        for a, b in (("own", "hedge"), ("own", "mean"), ("own", "twin"), ("own", "SAVP"), ("hedge", "SAVP")):
            if scores[h, a] and scores[h, b]:
                stats = paired_bootstrap_ci(scores[h, a], scores[h, b], **boot)
                diffs[h, f"{a} - {b}"] = stats.mean
                print(f"{a} - {b}: {stats.mean:+.2f} dB [{stats.ci_low:+.2f}, {stats.ci_high:+.2f}]")
    h = args.horizon[0]
    print(f"own_minus_hedge={diffs[h, 'own - hedge']:.3f} hedge_minus_savp={diffs.get((h, 'hedge - SAVP'), float('nan')):.3f} "
          f"own_vs_twin_psnr={np.mean(scores[h, 'own vs twin']):.3f} ({C} + {h} frames)")


if __name__ == "__main__":
    main()
