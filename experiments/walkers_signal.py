"""Style twins on ``walkers``: how much a person's hidden style changes the frames, in context and after.

``walkers`` hides a style per person (frequency, amplitude, speed, arm swing). For every motion, every
scenario and every pair of test persons (17-25), both persons' videos are rendered with the same
random draws (direction, phase, background), so the two videos differ only by the style. At 32 px
(area-downsampled from 64 px) the script measures the PSNR between the twins' frames:

* over the 10 context frames (what a context-free model sees of the style already), and
* over the next 10 frames (the 10 + 10 prediction protocol).

A style that shows in the context frames as much as in the future gives an oracle little to add:
a context-free model can read it from the frames it is given. The figure that matters is therefore
the gap between the two, per pair: future PSNR - context PSNR (negative: the future separates the
twins more than the context does), with a bootstrap CI over pairs.

The last line is ``context_psnr32=<dB> future_psnr32=<dB> future_minus_context=<dB> [lo, hi]``.

Usage: ``python experiments/walkers_signal.py [--out DIR] [--frames 20] [--seed 0]``
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
import torch

from evf_rl.data.walkers import WALKER_MOTIONS, person_styles, render_video
from evf_rl.evaluation.statistics import bootstrap_ci
from evf_rl.utils.io import atomic_write_text
from evf_rl.utils.pixels import downsample_pixels

TEST_PERSONS = range(17, 26)  # 1-based, as the dataset's unseen split
CONTEXT = 10
MAX_DB = 60.0


def pooled_psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR (dB, peak 1) of the MSE pooled over every pixel of two uint8 frame stacks."""
    mse = float(np.mean(((a.astype(np.float64) - b.astype(np.float64)) / 255.0) ** 2))
    return MAX_DB if mse == 0 else min(MAX_DB, 10 * np.log10(1 / mse))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="frames per video (the first 10 are the context)")
    parser.add_argument("--seed", type=int, default=0, help="the styles' seed, as evf-rl generate --catalogue walkers")
    parser.add_argument("--out", type=Path, default=None, help="also write OUT/results.json")
    args = parser.parse_args(argv)
    if args.frames <= CONTEXT:
        parser.error(f"--frames must exceed the {CONTEXT} context frames, got {args.frames}")
    styles = person_styles(args.seed)
    context, future = [], []
    for motion, scenario in itertools.product(WALKER_MOTIONS, range(1, 5)):
        videos = {}
        for p in TEST_PERSONS:
            rng = np.random.default_rng([args.seed, WALKER_MOTIONS.index(motion), scenario])  # shared draws
            video = render_video(styles[p - 1], motion, scenario, frames=args.frames, image_size=64, rng=rng)
            videos[p] = downsample_pixels(torch.from_numpy(video), 2).numpy()
        for a, b in itertools.combinations(TEST_PERSONS, 2):
            context.append(pooled_psnr(videos[a][:CONTEXT], videos[b][:CONTEXT]))
            future.append(pooled_psnr(videos[a][CONTEXT:], videos[b][CONTEXT:]))
    context, future = np.array(context), np.array(future)
    gap = future - context
    _, lo, hi = bootstrap_ci(gap)
    figures = {"context_psnr32": round(float(context.mean()), 2), "future_psnr32": round(float(future.mean()), 2),
               "future_minus_context": {"mean": round(float(gap.mean()), 3), "ci_low": round(float(lo), 3),
                                        "ci_high": round(float(hi), 3), "n": int(len(gap))}}
    if args.out is not None:
        record = {"figures": figures, "frames": args.frames, "seed": args.seed, "measure_size": 32}
        atomic_write_text(args.out / "results.json", json.dumps(record, indent=2) + "\n")
    print(f"{len(gap)} style twins (6 motions x 4 scenarios x 36 pairs of test persons), 32 px")
    gap_ = figures["future_minus_context"]
    print(f"context_psnr32={figures['context_psnr32']} future_psnr32={figures['future_psnr32']} "
          f"future_minus_context={gap_['mean']} [{gap_['ci_low']}, {gap_['ci_high']}]")
    return figures


if __name__ == "__main__":
    main()
