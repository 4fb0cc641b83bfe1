"""Recipe: can a generator use the hidden properties at all? SAVP against the oracle context, paired.

    python examples/oracle_bound.py --steps 300                  # a few minutes on a CPU
    python examples/oracle_bound.py --data data/omnipush-sim --steps 4000 --out runs/oracle-bound

Before judging a learned experience encoder, train the same generator twice: without a context
(SAVP), and with the true hidden properties of each object as c (the oracle, the upper bound of
any context). Then compare the two on the same unseen clips with one seeded prior sample each, as
paired per-clip differences with a bootstrap interval, and swap the oracle's properties for its
look-alike twin's: if the gain is real and the swap hurts, the data and the generator can carry
the signal. The explicit TorchRL loop: EpisodicDataset → world model → SetELBOLoss → Adam → CSVLogger.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from torchrl.data import TensorDictReplayBuffer
from torchrl.record.loggers.csv import CSVLogger

from evf_rl.data import EpisodicDataset, EpisodicSampler, EpisodicStorage
from evf_rl.data.generate import generate_dataset
from evf_rl.envs import catalogue
from evf_rl.evaluation import psnr
from evf_rl.evaluation.statistics import paired_bootstrap_ci
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/oracle-bound"))
    parser.add_argument("--out", type=Path, default=Path("runs/oracle-bound"))
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--pairs", type=int, default=6, help="look-alike pairs per split when generating")
    parser.add_argument("--pushes", type=int, default=30, help="pushes per object when generating")
    parser.add_argument("--image-size", type=int, default=32)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)

    # 1. data: twins of seen and unseen shapes (generation resumes if interrupted; skipped if present)
    cat = catalogue("omnipush-sim")
    if not (args.data / "manifest.json").exists():
        seen, unseen = set(cat.split("seen")), set(cat.split("unseen"))
        pairs = cat.look_alike_pairs()
        ids = [i for split in (seen, unseen) for p in [q for q in pairs if q[0] in split][: args.pairs] for i in p]
        generate_dataset(args.data, objects=ids, pushes_per_object=args.pushes, workers=2, seed=args.seed)
    train_set = EpisodicDataset(args.data, split="seen", clip_length=10, support_size=1, support_length=10,
                                batch_size=8, seed=args.seed, image_size=args.image_size)
    test_set = EpisodicDataset(args.data, split="unseen", clip_length=10, support_size=1, support_length=10,
                               seed=args.seed, image_size=args.image_size)

    # 2. two models that differ only in the context: none (SAVP) or the true properties (oracle)
    widths = dict(action_dim=train_set.action_dim, image_size=args.image_size, ngf=8, z_dim=8, nef=16,
                  lstm_kernel_size=3, conditioning="film")
    models = {"SAVP": make_world_model("savp", **widths),
              "oracle": make_world_model("oracle", context_dim=train_set.properties_dim, **widths)}

    # 3. the loop, written out: replay buffer → ELBO → backward → Adam → log. The buffer serves the
    #    shards from disk: each item is a query clip and a disjoint support set of the same object.
    logger = CSVLogger(exp_name="oracle-bound", log_dir=str(args.out))
    for name, model in models.items():
        buffer = TensorDictReplayBuffer(storage=EpisodicStorage(train_set), sampler=EpisodicSampler(args.seed),
                                        collate_fn=EpisodicStorage.collate, batch_size=8)
        loss_fn = SetELBOLoss(model, beta=1e-3, beta_warmup_steps=args.steps // 4)
        optim = torch.optim.Adam(model.parameters(), lr=1e-3)
        for step in range(args.steps):
            loss_fn.set_step(step)
            terms = loss_fn(buffer.sample())
            loss = sum(v for k, v in terms.items() if k.startswith("loss_"))
            optim.zero_grad()
            loss.backward()
            optim.step()
            if step % 50 == 0 or step == args.steps - 1:
                logger.log_scalar(f"{name}/loss", float(loss), step=step)
                logger.log_scalar(f"{name}/psnr", float(terms["psnr"]), step=step)
        print(f"{name}: trained {args.steps} steps, final posterior PSNR {float(terms['psnr']):.2f} dB")

    # 4. paired evaluation on unseen clips: one seeded prior sample per clip, the same draws for all
    twin = {a: b for p in cat.look_alike_pairs() for a, b in (p, p[::-1])}
    oids = [o for o in test_set.object_ids for _ in range(4)]
    starts = [test_set.clips(o)[k % len(test_set.clips(o))] for k, o in enumerate(oids)]
    batch = test_set.load(oids, starts)
    swapped = batch.clone()
    swapped["object_properties"] = torch.stack([torch.from_numpy(test_set.object_properties(twin[o]))
                                                for o in oids])
    target = batch["query", "pixels"][:, 2:].float() / 255

    @torch.no_grad()
    def clip_psnr(model, td) -> torch.Tensor:  # [B]: PSNR per clip, mean over the predicted frames
        model.eval()
        pred = model.imagine(td.clone(), generator=torch.Generator().manual_seed(args.seed))["query", "pred_pixels"]
        return psnr(pred[:, 1:].clamp(0, 1), target, max_db=60.0).mean(dim=1)

    scores = {"SAVP": clip_psnr(models["SAVP"], batch), "oracle": clip_psnr(models["oracle"], batch),
              "oracle, twin's properties": clip_psnr(models["oracle"], swapped)}
    for label, (a, b) in {"oracle - SAVP": ("oracle", "SAVP"),
                          "oracle: own - twin's": ("oracle", "oracle, twin's properties")}.items():
        d = paired_bootstrap_ci(scores[a].numpy(), scores[b].numpy(), seed=args.seed)
        print(f"{label}: {d.mean:+.2f} dB [{d.ci_low:+.2f}, {d.ci_high:+.2f}] over {d.n} clips")


if __name__ == "__main__":
    main()
