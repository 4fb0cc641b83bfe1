"""Recipe: train EVF on the pushing benchmark with the set-ELBO, the loop written out, and score its imagined futures.

    python examples/train_evf.py                           # examples/train_evf.yaml (small: minutes on a CPU)
    python examples/train_evf.py --tiny                    # every size cut: about a minute on 2 CPU cores
    python examples/train_evf.py optimization.steps=2000 out=runs/my-evf
    evf-rl evaluate --data data/example --runs runs/example-evf --out eval/example   # a run like any other

Linear on purpose: data (simulated pushes; a TorchRL replay buffer over their shards, each item a query
clip and a support set of the same object) → EVF world model → ``SetELBOLoss`` → Adam → TorchRL logger,
with a checkpoint every ``logger.checkpoint_every`` steps that a second call resumes from (weights,
Adam's moments, the step; the sampler draws batch ``i`` from ``(seed, i)``, so the batches continue
where they stopped) → best-of-N scores of prior samples on unseen objects and a GIF. The checkpoint
is what ``evf-rl train`` writes, so ``evf-rl evaluate`` and ``evf-rl plan`` read it.
The last line printed is ``trained_steps=K psnr=X ssim=Y lpips=Z`` (``eval.metrics``: best-of-N, mean over
the predicted frames).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.data import TensorDictReplayBuffer
from tqdm import tqdm

from evf_rl.checkpoints import CHECKPOINT_NAME, load_checkpoint, save_checkpoint, world_model_hparams
from evf_rl.config import TrainConfig, config_from_dict
from evf_rl.data import EpisodicDataset, EpisodicSampler, EpisodicStorage, generate_dataset
from evf_rl.evaluation import best_of_n, summarize
from evf_rl.evaluation.plots import video_grid_gif
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss, check_finite, total_loss
from evf_rl.training.update import compile_world_model
from evf_rl.training.run_log import close_logger, make_logger, truncate_csv_logs


def load_config(argv: list[str] | None = None) -> DictConfig:
    """The YAML, then its ``tiny`` block (``--tiny``), then the ``key=value`` overrides (unknown keys fail).

    Args:
        argv: the command line's arguments (default: ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path(__file__).with_suffix(".yaml"))
    parser.add_argument("--tiny", action="store_true", help="apply the config's `tiny` block first")
    parser.add_argument("overrides", nargs="*", help="key=value pairs, e.g. optimization.steps=2000")
    args = parser.parse_args(argv)
    cfg = OmegaConf.load(args.config)
    tiny = cfg.pop("tiny", {})
    OmegaConf.set_struct(cfg, True)  # an override of a key the YAML does not have is an error, not a new key
    return OmegaConf.merge(cfg, tiny if args.tiny else {}, OmegaConf.from_dotlist(args.overrides))


def make_dataset(cfg: DictConfig, split: str) -> EpisodicDataset:
    rb = cfg.replay_buffer
    return EpisodicDataset(cfg.data.path, split=split, clip_length=rb.clip_length, support_size=rb.support_size,
                           support_length=rb.support_length, image_size=cfg.model.image_size, seed=cfg.seed)


def run_config(cfg: DictConfig) -> TrainConfig:
    """What the checkpoint records for ``evf-rl evaluate`` / ``plan``: the model, the clip lengths, β."""
    rb, opt = cfg.replay_buffer, cfg.optimization
    return config_from_dict({
        "model": OmegaConf.to_container(cfg.model), "loss": OmegaConf.to_container(cfg.loss), "seed": cfg.seed,
        "data": {"clip_length": rb.clip_length, "support_size": rb.support_size, "support_length": rb.support_length,
                 "batch_size": rb.batch_size},
        "optim": {"lr": opt.lr, "steps": opt.steps, "grad_clip": opt.grad_clip}})


def main() -> None:
    cfg = load_config()
    torch.manual_seed(cfg.seed)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    out, steps = Path(cfg.out), cfg.optimization.steps
    ckpt = out / CHECKPOINT_NAME

    # 1. data: simulate pushes of a few seen and unseen objects (objects already generated are kept)
    generate_dataset(cfg.data.path, objects=tuple(cfg.data.objects), pushes_per_object=cfg.data.pushes_per_object,
                     image_size=cfg.data.image_size, workers=cfg.data.workers, seed=cfg.seed, progress=False)
    train_set = make_dataset(cfg, "seen")

    # 2. model, loss, optimiser; the model predicts frames under the dataset's per-frame actions
    wm = make_world_model(action_dim=train_set.action_dim, **OmegaConf.to_container(cfg.model))
    loss_fn = SetELBOLoss(wm, **cfg.loss)  # owns the model: loss_fn.parameters() are the model's
    if cfg.optimization.compile:  # in place, the graphs a step repeats (the generator step, once per frame):
        compile_world_model(wm)  # torch.compile(loss_fn) hands inductor the unrolled rollout, too big for a CPU
    optim = torch.optim.Adam(loss_fn.parameters(), lr=cfg.optimization.lr)
    start = 0
    if ckpt.exists():  # resume: weights, Adam's moments, the RNG and the step
        state = load_checkpoint(ckpt)
        if world_model_hparams(state["model_hparams"]) != dict(wm.hparams):
            raise SystemExit(f"{ckpt} holds another model than the config's: choose another out=")
        wm.load_state_dict(state["model"])
        optim.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        start = state["step"]
        truncate_csv_logs(out / "logs", start)  # drops rows logged after the checkpoint (they come again)
    # TorchRL's logger under out/logs: get_logger's for tensorboard / wandb / mlflow; for csv a CSVLogger that
    # stores videos as .pt (get_logger's writes MP4, which needs torchcodec)
    logger = make_logger(cfg.logger.backend, out)
    logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))

    # 3. the replay buffer over the shards: batch i is drawn from (seed, i), so a resumed run continues the sequence
    rb = TensorDictReplayBuffer(storage=EpisodicStorage(train_set), sampler=EpisodicSampler(cfg.seed, start=start),
                                collate_fn=EpisodicStorage.collate, batch_size=cfg.replay_buffer.batch_size)

    # 4. the loop: sample → loss → backward → optimiser step → logger (and a checkpoint now and then)
    loss_fn.train()
    for step in tqdm(range(start, steps), initial=start, total=steps, desc="train evf"):
        loss_fn.set_step(step)  # drives the β warm-up
        terms = loss_fn(rb.sample())  # loss_reconstruction, loss_kl_z, loss_kl_context
        loss = check_finite(terms, total_loss(terms), f"non-finite loss at step {step} (the last checkpoint is {ckpt})")
        optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(loss_fn.parameters(), cfg.optimization.grad_clip)
        optim.step()
        done = step + 1
        if done % cfg.logger.log_every == 0 or done == steps:
            logger.log_metrics({"train/loss": loss.item(), "train/psnr": terms["psnr"].item(),
                                "train/kl_z": terms["kl_z_raw"].item(),
                                "train/kl_context": terms["kl_context_raw"].item()}, step=done)
        if done % cfg.logger.checkpoint_every == 0 or done == steps:
            save_checkpoint(ckpt, model=wm, optimizer=optim, step=done, config=run_config(cfg))
    if not ckpt.exists():  # steps=0: the untrained model is still a run
        save_checkpoint(ckpt, model=wm, optimizer=optim, step=0, config=run_config(cfg))
    loss_fn.eval()

    # 5. evaluation: best-of-N scores of prior samples on clips of objects the model never saw
    held_out = make_dataset(cfg, "unseen")
    batch = held_out.sample(cfg.eval.batch)
    c = wm.context_frames  # predictions are of frames 1..T-1; score only the frames after the context
    target = batch["query", "pixels"][:, c:].float() / 255

    @torch.no_grad()
    def prior_samples(k: int, generator: torch.Generator | None = None) -> torch.Tensor:  # [B, k, T-C, 3, H, W]
        return wm.imagine(batch.clone(), num_samples=k, generator=generator)["query", "pred_pixels"][:, :, c - 1:]

    scores = best_of_n(prior_samples, target, num_samples=cfg.eval.samples, metrics=tuple(cfg.eval.metrics),
                       seed=cfg.seed)
    means = {}
    for metric, values in scores.values.items():
        s = summarize(values)
        means[metric] = float(s.mean_over_steps)
        print(f"best of {cfg.eval.samples}, {metric}: {means[metric]:.4f} ± {float(s.se_over_steps):.4f} "
              f"(last frame {float(s.last):.4f})")
        logger.log_scalar(f"eval/{metric}", means[metric], step=max(start, steps))
    gif = video_grid_gif({"ground truth": target[0], "EVF (prior sample)": prior_samples(1)[0, 0]},
                         out / "example.gif")
    close_logger(logger)
    print(f"wrote {ckpt} and {gif}")
    print(f"trained_steps={max(start, steps)} " + " ".join(f"{metric}={v:.4f}" for metric, v in means.items()))


if __name__ == "__main__":
    main()
