"""Recipe: train EVF on the pushing benchmark and look at its imagined futures, TorchRL style.

    python examples/train_evf.py                          # examples/train_evf.yaml (small, CPU)
    python examples/train_evf.py --config my.yaml --out runs/my-evf

Linear on purpose: data → model → loss → the library's training loop → evaluation. Every piece is a
library part (the same ones `evf-rl train` and `evf-rl evaluate` use); this file only wires them.
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path

import torch
import yaml

from evf_rl.config import config_from_dict, preset
from evf_rl.data import EpisodicDataset
from evf_rl.data.generate import generate_dataset
from evf_rl.evaluation import best_of_n, summarize
from evf_rl.evaluation.plots import preview_gif, video_grid_gif
from evf_rl.training import CHECKPOINT_NAME, EMA_RUN, load_world_model, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path(__file__).with_name("train_evf.yaml"))
    parser.add_argument("--out", type=Path, default=Path("runs/example-evf"))
    args = parser.parse_args()
    spec = yaml.safe_load(args.config.read_text())

    # 1. data: simulate pushes of a few seen and unseen objects (resumes if interrupted)
    data = Path(spec["data"]["path"])
    generate_dataset(data, objects=spec["data"]["objects"], pushes_per_object=spec["data"]["pushes_per_object"],
                     image_size=spec["data"]["image_size"], workers=spec["data"]["workers"], seed=spec["seed"])

    # 2. config: a named preset with the YAML's overrides (resolved once, here)
    cfg = preset(spec["preset"], model="evf").to_dict()
    for section, values in spec.get("overrides", {}).items():
        cfg[section].update(values)
    cfg["seed"] = spec["seed"]
    config = config_from_dict(cfg)

    # 3. the one training loop: EpisodicDataset → EVFWorldModel → SetELBOLoss → Adam, TorchRL CSVLogger
    result = train(config, data=data, out=args.out, resume=(args.out / CHECKPOINT_NAME).exists(),
                   preview_writer=preview_gif)  # a GIF of imagined futures every log.gif_every steps
    print(f"trained {result.steps} steps, {result.sequences_per_s:.2f} sequences/s: {result.final_metrics}")

    # 4. evaluation: best-of-N PSNR/SSIM/LPIPS of prior samples on objects the model never saw, for the
    #    trained weights and (optim.ema_decay > 0) their moving average, the run RUN/ema
    held_out = EpisodicDataset(data, split="unseen", clip_length=config.data.clip_length,
                               support_size=config.data.support_size, support_length=config.data.support_length,
                               with_actions=False, seed=spec["seed"], image_size=config.model.image_size)
    batch = held_out.sample(4)
    models = {"trained": load_world_model(args.out)}
    if (args.out / EMA_RUN / CHECKPOINT_NAME).exists():  # optim.ema_decay > 0: the run of the averaged weights
        models["averaged"] = load_world_model(args.out / EMA_RUN)
    c = models["trained"].context_frames  # predictions of frames 1..T-1; score only frames after the context
    target = batch["query", "pixels"][:, c:].float() / 255

    @torch.no_grad()
    def prior_samples(model, k: int) -> torch.Tensor:  # k prior samples [B, k, T-C, 3, H, W]
        return model.imagine(batch.clone(), num_samples=k)["query", "pred_pixels"][:, :, c - 1:]

    for name, model in models.items():
        torch.manual_seed(spec["seed"])  # the same prior draws for both weights
        scores = best_of_n(partial(prior_samples, model), target, num_samples=spec["eval"]["samples"])
        for metric, values in scores.values.items():
            s = summarize(values)
            print(f"{name} weights, {metric}: {float(s.mean_over_steps):.4f} ± {float(s.se_over_steps):.4f} "
                  f"(last frame {float(s.last):.4f})")
    rows = {"ground truth": target[0]}
    rows.update({f"EVF, {name} (sample)": prior_samples(model, 1)[0, 0] for name, model in models.items()})
    video_grid_gif(rows, args.out / "example.gif")
    print(f"wrote {args.out / 'example.gif'}")


if __name__ == "__main__":
    main()
