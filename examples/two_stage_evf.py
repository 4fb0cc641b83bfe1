"""Recipe: two-stage (teacher-student) EVF, an oracle's generator fed by an encoder of support videos.

    python examples/two_stage_evf.py --oracle-run runs/oracle-cpu --data data/omnipush-sim --out runs/evf-2stage
    evf-rl evaluate --data data/omnipush-sim --runs runs/savp-cpu runs/oracle-cpu runs/evf-2stage --split unseen

Stage 1 is a trained oracle (``evf-rl train --model oracle``): the generator conditioned on the true
hidden properties, which it learns to use. Stage 2, written out here, trains an experience encoder
to regress the oracle's c (``oracle.oracle_context``: the properties, with the centre of mass in the
query's picture) from a support set and the query's context frames, with a replay buffer over the
shards, an MSE loss, Adam and a TorchRL logger. ``two_stage_world_model`` then puts the encoder in
front of the oracle's generator: an EVF model whose c comes from the support videos alone, saved
as a run that ``evf-rl evaluate`` and ``evf-rl plan`` read like any other. The properties are used
in training only.

The encoder is :class:`~evf_rl.modules.TrackingExperienceEncoder` (a fixed segmentation of the
top-down view: the paper's conv encoder does not read the properties of unseen objects).

Stage 3, optional: train the saved run on end to end with the set-ELBO, so that the generator learns
what the encoder's c (not the truth) tells it. The command is printed at the end: ``evf-rl train``
with ``--init-from`` the run and the model options that rebuild it (``--context-dim``,
``--context-mode mean``), plus the data options the oracle was trained with (e.g. ``--pair-twins
--twin-weight 1`` on twins pushed alike).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from torchrl.data import TensorDictReplayBuffer
from torchrl.record.loggers.csv import CSVLogger

from evf_rl.checkpoints import CHECKPOINT_NAME, load_checkpoint, load_world_model, save_checkpoint
from evf_rl.config import config_from_dict
from evf_rl.data import EpisodicDataset, EpisodicSampler, EpisodicStorage
from evf_rl.modules import TrackingExperienceEncoder, two_stage_world_model
from evf_rl.utils.pixels import to_float_pixels


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--oracle-run", type=Path, required=True, help="a trained oracle run (evf-rl train --model oracle)")
    parser.add_argument("--data", type=Path, required=True, help="the dataset the oracle was trained on")
    parser.add_argument("--out", type=Path, required=True, help="the two-stage EVF run to write")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)

    # 1. the oracle, and its training data's layout (clip lengths, support set, frame size)
    oracle = load_world_model(args.oracle_run).eval()
    config = config_from_dict(load_checkpoint(args.oracle_run)["config"])
    dc, mc = config.data, config.model
    data = EpisodicDataset(args.data, split=dc.train_split, clip_length=dc.clip_length, support_size=dc.support_size,
                           support_length=dc.support_length, image_size=mc.image_size)
    buffer = TensorDictReplayBuffer(storage=EpisodicStorage(data), sampler=EpisodicSampler(args.seed),
                                    collate_fn=EpisodicStorage.collate, batch_size=dc.batch_size)

    # 2. the encoder: c = its loc, trained to regress the oracle's c; it reads the query's first frames
    Q = oracle.context_frames
    encoder = TrackingExperienceEncoder(context_dim=oracle.context_dim, image_size=mc.image_size,
                                        feature_dim=mc.encoder_feature_dim,
                                        hidden_dim=mc.encoder_hidden_dim, query_frames=Q)
    optim = torch.optim.Adam(encoder.parameters(), lr=args.lr)
    logger = CSVLogger(exp_name="two-stage-evf", log_dir=str(args.out / "logs"))

    # 3. the loop: replay buffer -> encoder -> MSE to the oracle's c -> Adam -> log
    for step in range(args.steps):
        batch = buffer.sample()
        with torch.no_grad():
            target = oracle.oracle_context(batch)  # [B, Dc]
        loc, _ = encoder(to_float_pixels(batch["support", "pixels"]), None,
                         to_float_pixels(batch["query", "pixels"][:, :Q]))
        loss = (loc - target).pow(2).mean()
        optim.zero_grad()
        loss.backward()
        optim.step()
        if step % 100 == 0 or step == args.steps - 1:
            logger.log_scalar("regression_mse", float(loss), step=step)
    print(f"stage 2: {args.steps} steps, final regression MSE {float(loss):.4f} "
          f"(predicting the mean: {float(target.var(dim=0, unbiased=False).mean()):.4f} on the last batch)")

    # 4. the two-stage EVF: the oracle's generator, c from the encoder; a run like any other
    with torch.no_grad():  # c is the encoder's mean: give its log-variance head a tiny constant output
        encoder.logvar.weight.zero_()
        encoder.logvar.bias.fill_(-10.0)
    model = two_stage_world_model(oracle, encoder)
    mc.kind, mc.experience_encoder, mc.context_query = "evf", model.hparams["experience_encoder"], True
    mc.context_dim, mc.context_mode = model.context_dim, "mean"  # the config describes the saved model
    mc.oracle_frame = model.hparams["oracle_frame"]  # (an EVF model's: the frame of a teacher head's target)
    save_checkpoint(args.out / CHECKPOINT_NAME, model=model, optimizer=None, step=args.steps, config=config)
    (args.out / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
    print(f"wrote {args.out}: kind {model.kind}, E(c|S) = {type(model.experience_encoder).__name__}")
    print(f"stage 3 (optional): evf-rl train --data {args.data} --model evf --experience-encoder "
          f"{mc.experience_encoder} --context-query --context-dim {mc.context_dim} --context-mode mean "
          f"--init-from {args.out} --steps 1000 --out {args.out}-e2e   (plus the oracle's data options)")


if __name__ == "__main__":
    main()
