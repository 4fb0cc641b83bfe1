"""Can the experience encoder read the hidden properties from a support set at all?

EVF's c must carry the object's hidden properties (centre-of-mass offset, weight ratio, pusher
friction) to help the generator. This probe removes the generator from the question: it trains the
experience encoder alone, with a linear head, to regress the normalised true properties
(``object_properties``, the oracle's c in the object frame) from the support set, on the seen
objects, and reports the R² (1 − MSE / variance of the property, per property) on the unseen
objects, and on fresh support sets of the seen ones (memorising the training objects shows as a high
seen R² beside an unseen R² near 0). An encoder that cannot beat predicting the mean (R² ≈ 0) with direct supervision
cannot give the generator a useful c through the ELBO either: the bottleneck is perception, not the
generator or the objective.

Variants, all at the ``cpu`` preset's widths and support set (3 videos × 10 frames at 32 px;
``--support-size`` / ``--support-length`` change it):

* ``paper``: the paper's encoder (per-frame convs, an LSTM over time, mean over the videos);
* ``actions``: the same, reading the support actions beside the frame features;
* ``motion``: the per-frame net also sees the frame difference ``I_t − I_{t−1}`` (``motion_input``);
* ``motion+actions``: both;
* ``track`` / ``track+actions``: :class:`~evf_rl.modules.TrackingExperienceEncoder`, the same LSTM
  over a fixed segmentation's object and pusher moments per frame (no learned perception), without
  and with the support actions;
* ``state`` (privileged, the information bound): no pixels, an LSTM over the support videos'
  object poses, pose changes and actions (``[x, y, cos yaw, sin yaw]``, their differences, the
  4-d action per frame), the same pooling and head. If this cannot read the properties either,
  three short support videos do not carry them in a form a network learns at this budget; if it
  can, the visual encoder is the bottleneck;
* ``state-position``: the same without the yaw (positions, their changes and the actions): how
  much of what the state probe reads comes from the object's rotation.

Usage: ``python experiments/probe_experience_encoder.py [--data data/omnipush-sim --steps 1500]``.
The last line is ``probe_r2=<best visual variant's mean R²> best=<its name> paper_r2=<paper encoder's>
state_r2=<the privileged state probe's>``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from evf_rl.config import preset
from evf_rl.data import EpisodicDataset
from evf_rl.evaluation.statistics import r_squared
from evf_rl.modules import ExperienceEncoder, TrackingExperienceEncoder

VARIANTS = {
    "paper": dict(actions=False, motion_input=False),
    "actions": dict(actions=True, motion_input=False),
    "motion": dict(actions=False, motion_input=True),
    "motion+actions": dict(actions=True, motion_input=True),
    "track": dict(actions=False, motion_input=False, track=True),
    "track+actions": dict(actions=True, motion_input=False, track=True),
    "state": dict(actions=True, motion_input=False, state=True),
    "state-position": dict(actions=True, motion_input=False, state=True, no_yaw=True),
}


class StateEncoder(nn.Module):
    """The privileged probe: an LSTM over pose, pose change and action per frame, mean over videos."""

    def __init__(self, context_dim: int, hidden_dim: int, *, yaw: bool = True) -> None:
        super().__init__()
        self.yaw = yaw
        self.lstm = nn.LSTM(12 if yaw else 8, hidden_dim, batch_first=True)
        self.loc = nn.Linear(hidden_dim, context_dim)

    def forward(self, pose: torch.Tensor, action: torch.Tensor, query_yaw: torch.Tensor | None = None):
        B, M, T = pose.shape[:3]
        feat = pose[..., :2] / 0.15
        yaw = pose[..., 2:]
        if query_yaw is not None:  # yaw relative to the query's first frame (the target's frame)
            yaw = yaw - query_yaw.view(B, 1, 1, 1)
        if self.yaw:
            feat = torch.cat([feat, torch.cos(yaw), torch.sin(yaw)], -1)
        delta = torch.diff(feat, dim=2, prepend=feat[:, :, :1]) * 10.0
        x = torch.cat([feat, delta, action], -1).reshape(B * M, T, -1)
        _, (h, _) = self.lstm(x)
        return self.loc(h[-1].view(B, M, -1).mean(1)), None


def _float(pixels: torch.Tensor) -> torch.Tensor:
    return pixels.float() / 255.0 if pixels.dtype == torch.uint8 else pixels


def _batch(ds: EpisodicDataset, rng: np.random.Generator, batch_size: int, frame: str = "object"):
    td = ds.sample(batch_size, generator=rng)
    pixels = _float(td["support", "pixels"])
    pose = td["support", "object_pose"]
    target = td["object_properties"].float()
    query_yaw = td["query", "object_pose"][:, 0, 2].float()
    if frame in ("image", "query"):  # the centre-of-mass offset as it lies in a frame's picture
        yaw = pose[:, 0, 0, 2].float() if frame == "image" else query_yaw
        x, y = target[:, 0], target[:, 1]
        turned = torch.stack([torch.cos(yaw) * x - torch.sin(yaw) * y, torch.sin(yaw) * x + torch.cos(yaw) * y], -1)
        target = torch.cat([turned, target[:, 2:]], dim=-1)
    query = _float(td["query", "pixels"][:, :2]) if frame == "query" else None
    return pixels, (td["support", "action"], pose, query, query_yaw if frame == "query" else None), target


def _encode(encoder, pixels, extra, use_actions: bool):
    action, pose, query, query_yaw = extra
    if isinstance(encoder, StateEncoder):
        return encoder(pose, action, query_yaw)
    return encoder(pixels, action if use_actions else None, query)


def _r2(encoder, head, ds, args, use_actions: bool) -> np.ndarray:
    """Per-property R² on fixed draws from ``ds``."""
    rng = np.random.default_rng(args.seed + 1)
    preds, targets = [], []
    with torch.no_grad():
        for _ in range(args.eval_batches):
            pixels, extra, target = _batch(ds, rng, args.batch_size, args.frame)
            loc, _ = _encode(encoder, pixels, extra, use_actions)
            preds.append(head(loc))
            targets.append(target)
    return r_squared(torch.cat(preds).numpy(), torch.cat(targets).numpy())


def run_variant(name: str, args, train_ds, test_ds, widths: dict) -> tuple[np.ndarray, np.ndarray]:
    opts = VARIANTS[name]
    torch.manual_seed(args.seed)
    if opts.get("state"):
        encoder = StateEncoder(args.context_dim, widths["hidden_dim"], yaw=not opts.get("no_yaw"))
    elif opts.get("track"):
        encoder = TrackingExperienceEncoder(
            context_dim=args.context_dim, image_size=args.image_size, action_dim=train_ds.action_dim if opts["actions"] else 0,
            feature_dim=widths["feature_dim"], hidden_dim=widths["hidden_dim"],
            query_frames=2 if args.frame == "query" else 0,
        )
    else:
        encoder = ExperienceEncoder(
            context_dim=args.context_dim, image_size=args.image_size, channels=3,
            action_dim=train_ds.action_dim if opts["actions"] else 0, motion_input=opts["motion_input"],
            query_frames=2 if args.frame == "query" else 0, **widths,
        )
    head = nn.Linear(args.context_dim, train_ds.properties_dim)
    params = list(encoder.parameters()) + list(head.parameters())
    optim = torch.optim.Adam(params, lr=args.lr)
    rng = np.random.default_rng(args.seed)
    for _ in tqdm(range(args.steps), desc=f"probe {name}", leave=False):
        pixels, extra, target = _batch(train_ds, rng, args.batch_size, args.frame)
        loc, _ = _encode(encoder, pixels, extra, opts["actions"])
        loss = ((head(loc) - target) ** 2).mean()
        optim.zero_grad()
        loss.backward()
        optim.step()
    encoder.eval()
    # support sets drawn afresh: seen objects (the training objects, new draws) and unseen objects
    seen, unseen = _r2(encoder, head, train_ds, args, opts["actions"]), _r2(encoder, head, test_ds, args, opts["actions"])
    if args.save_run is not None and name == "track":
        save_two_stage_run(encoder, head, args)
    return seen, unseen


def save_two_stage_run(encoder: nn.Module, head: nn.Linear, args) -> None:
    """Writes an EVF run: the oracle run's generator, fed by this encoder's estimate of the oracle's c.

    The probe's head regresses exactly the oracle's context (with ``--frame query``: the properties
    with the centre of mass turned into the query's first frame), so ``head ∘ loc`` is folded into
    the encoder's ``loc`` layer and the encoder replaces the true properties: a two-stage, teacher-
    student EVF (the properties are used in training only; at test time c comes from the support
    videos and the query's context frames). c is the encoder's mean (``context_mode="mean"``).
    """
    from evf_rl.checkpoints import CHECKPOINT_NAME, load_checkpoint, save_checkpoint
    from evf_rl.config import config_from_dict
    from evf_rl.modules import make_world_model, two_stage_world_model

    if args.frame != "query" or args.oracle_run is None:
        raise SystemExit("--save-run needs --frame query and --oracle-run (a trained oracle with oracle_frame='image')")
    state = load_checkpoint(args.oracle_run)
    hp = dict(state["model_hparams"])
    if hp.get("kind") != "oracle" or hp.get("oracle_frame") != "image":
        raise SystemExit(f"--oracle-run {args.oracle_run}: expected an oracle run with oracle_frame='image'")
    with torch.no_grad():  # fold the linear head into the encoder's loc layer: c = head(loc(h))
        w, b = encoder.loc.weight.clone(), encoder.loc.bias.clone()
        encoder.loc = nn.Linear(encoder.loc.in_features, head.out_features)
        encoder.loc.weight.copy_(head.weight @ w)
        encoder.loc.bias.copy_(head.weight @ b + head.bias)
        encoder.logvar = nn.Linear(encoder.logvar.in_features, head.out_features)
        encoder.logvar.weight.zero_()
        encoder.logvar.bias.fill_(-10.0)
    oracle = make_world_model(**hp)
    oracle.load_state_dict(state["model"])
    model = two_stage_world_model(oracle, encoder)
    config = config_from_dict(state["config"])
    config.model.kind, config.model.experience_encoder, config.model.context_query = "evf", "track", True
    config.model.context_dim, config.model.context_mode = model.context_dim, "mean"  # as saved
    config.data.support_size, config.data.support_length = args.support_size, args.support_length  # as trained
    out = Path(args.save_run)
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out / CHECKPOINT_NAME, model=model, optimizer=None, step=int(state["step"]), config=config)
    (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
    print(f"wrote {out}: the oracle's generator ({args.oracle_run}) with this encoder as E(c|S)")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/omnipush-sim")
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--eval-batches", type=int, default=40)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--frame", choices=("object", "image", "query"), default="object",
                   help="the centre-of-mass target in the object's own frame (default: needs the object's "
                        "reference orientation, which the state probe is given and pixels show only up to the "
                        "shape's symmetry), turned into the picture of the first support video's first frame, "
                        "or into the query's first frame (what the generator needs; the encoders then read the "
                        "query's 2 context frames, the state probe the query's yaw)")
    p.add_argument("--save-run", default=None,
                   help="with --frame query: write an EVF run directory from the 'track' variant, the oracle run's "
                        "generator fed by the trained encoder (a two-stage, teacher-student EVF)")
    p.add_argument("--oracle-run", default=None, help="the trained oracle run --save-run takes the generator from")
    p.add_argument("--image-size", type=int, default=None,
                   help="frame size the encoder sees (default: the cpu preset's 32; 64: the stored frames)")
    p.add_argument("--support-size", type=int, default=None,
                   help="support videos per set (default: the cpu preset's 3); --save-run records it")
    p.add_argument("--support-length", type=int, default=None,
                   help="frames per support video (default: the cpu preset's 10); --save-run records it")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = preset("cpu", model="evf")
    mc = cfg.model
    widths = dict(conv_channels=tuple(mc.encoder_conv_channels), feature_dim=mc.encoder_feature_dim,
                  hidden_dim=mc.encoder_hidden_dim)
    args.image_size = args.image_size or cfg.model.image_size
    for name in ("support_size", "support_length"):
        value = getattr(cfg.data, name) if getattr(args, name) is None else getattr(args, name)
        if value < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {value}")
        setattr(args, name, value)
        setattr(cfg.data, name, value)
    args.context_dim = cfg.model.context_dim
    kwargs = dict(clip_length=cfg.data.clip_length, support_size=cfg.data.support_size,
                  support_length=cfg.data.support_length, with_actions=True, with_support_pose=True, seed=args.seed,
                  objects_per_batch=args.batch_size,  # one clip per object: every batch mixes objects
                  image_size=args.image_size)
    train_ds = EpisodicDataset(args.data, split="seen", **kwargs)
    test_ds = EpisodicDataset(args.data, split="unseen", **kwargs)
    if train_ds.properties_dim < 1:
        raise SystemExit(f"{args.data} records no hidden properties (object_properties)")
    names = ["com_x/R", "com_y/R", "weight ratio/4", "pusher friction"][: train_ds.properties_dim]
    if args.frame != "object":
        names[:2] = [f"com_u/R ({args.frame})", f"com_v/R ({args.frame})"]
    print(f"{args.data}: {train_ds.num_objects} seen / {test_ds.num_objects} unseen objects; support "
          f"{cfg.data.support_size} x {cfg.data.support_length} frames at {args.image_size} px; {args.steps} steps; "
          f"centre of mass in the {args.frame} frame")
    print("R² (1 - MSE / variance; 0 = predicting the mean) on unseen objects, and its mean on seen objects")
    print(f"{'variant':16s} " + " ".join(f"{n:>16s}" for n in names) + f" {'mean':>8s} {'seen':>8s} {'s':>6s}")
    results = {}
    for name in args.variants:
        t0 = time.perf_counter()
        seen, r2 = run_variant(name, args, train_ds, test_ds, widths)
        results[name] = float(r2.mean())
        print(f"{name:16s} " + " ".join(f"{v:16.3f}" for v in r2) + f" {r2.mean():8.3f} {seen.mean():8.3f} "
              f"{time.perf_counter() - t0:6.0f}", flush=True)
    visual = {k: v for k, v in results.items() if not VARIANTS[k].get("state")}
    best = max(visual, key=visual.get) if visual else "none"
    print(f"probe_r2={visual.get(best, float('nan')):.3f} best={best} paper_r2={results.get('paper', float('nan')):.3f} "
          f"state_r2={results.get('state', float('nan')):.3f}")


if __name__ == "__main__":
    main()
