"""Recipe: the model-based RL loop written out: collect → store → train the world model → plan → collect.

    python examples/model_based_loop.py                      # examples/model_based_loop.yaml
    python examples/model_based_loop.py --tiny               # every size cut: about a minute on 2 CPU cores
    python examples/model_based_loop.py collector.iterations=20 optimization.compile=true out=runs/mbl

The layout of TorchRL's model-based sota implementations (Dreamer's), with EVF's parts:

1. a ``torchrl.collectors.Collector`` over ``PushingEnv`` (one env per object in a ``SerialEnv``;
   ``InitTracker`` marks episode starts for the policy) pushes at random for the first iterations
   (``init_random_frames``), then with the visual-MPC policy;
2. a TorchRL replay buffer whose storage is the dataset itself: ``rb.extend(batch)`` appends the
   collected pushes to each object's shard (atomically), ``rb.sample()`` draws query clips, each
   with a support set of other clips of the same object;
3. set-ELBO updates of the world model: sample → loss → backward → Adam step → logger;
4. the policy plans with the updated weights (it holds the same module) when the collector resumes.

EVF's support set grows from the same experience: in training each query's support set is drawn
from the buffer; in planning the policy encodes the episode's own executed pushes
(``online_support``) and, in the final planning episode, the buffer's clips of that object as well.
The trained model is saved as a run (``OUT/checkpoint.pt``) that ``evf-rl evaluate`` and
``evf-rl plan`` read. The last line printed is
``collected_frames=N trained_steps=K goal_distance_mm=X`` (frames: env steps, one push each; X: the
final planning episode's distance to its goal).
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import Compose, InitTracker, SerialEnv, StepCounter, TransformedEnv
from tqdm import tqdm

from evf_rl.checkpoints import CHECKPOINT_NAME, save_checkpoint
from evf_rl.config import TrainConfig, config_from_dict
from evf_rl.data import EpisodicDataset, EpisodicSampler, EpisodicStorage, write_rollouts
from evf_rl.envs import PushingEnv
from evf_rl.modules import make_world_model
from evf_rl.modules.planners import VisualMPCPolicy
from evf_rl.objectives import SetELBOLoss, check_finite, total_loss
from evf_rl.training.run_log import close_logger, make_logger
from evf_rl.training.update import compile_world_model


def load_config(argv: list[str] | None = None) -> DictConfig:
    """The YAML, then its ``tiny`` block (``--tiny``), then the ``key=value`` overrides (unknown keys fail).

    Args:
        argv: the command line's arguments (default: ``sys.argv[1:]``).
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path(__file__).with_suffix(".yaml"))
    parser.add_argument("--tiny", action="store_true", help="apply the config's `tiny` block first")
    parser.add_argument("overrides", nargs="*", help="key=value pairs, e.g. collector.iterations=20")
    args = parser.parse_args(argv)
    cfg = OmegaConf.load(args.config)
    tiny = cfg.pop("tiny", {})
    OmegaConf.set_struct(cfg, True)  # an override of a key the YAML does not have is an error, not a new key
    return OmegaConf.merge(cfg, tiny if args.tiny else {}, OmegaConf.from_dotlist(args.overrides))


def make_env(cfg: DictConfig, objects: list[int], seed: int) -> TransformedEnv:
    """One ``PushingEnv`` per object, batched ``[len(objects)]``: ``is_init`` marks each episode's first
    step (the policy restarts its warm start and online support there), ``StepCounter`` truncates each
    episode after ``pushes_per_episode`` pushes (the env itself never ends one)."""
    makers = [functools.partial(PushingEnv, object_id=oid, image_size=cfg.env.image_size, seed=seed + k,
                                goal_radius=cfg.env.goal_radius) for k, oid in enumerate(objects)]
    return TransformedEnv(SerialEnv(len(makers), makers),
                          Compose(InitTracker(), StepCounter(max_steps=cfg.env.pushes_per_episode)))


def make_replay_buffer(cfg: DictConfig, root: Path) -> TensorDictReplayBuffer:
    """A TorchRL replay buffer over the shards in ``root`` (every split: the objects are whatever was pushed)."""
    rb = cfg.replay_buffer
    dataset = EpisodicDataset(root, split="all", clip_length=rb.clip_length, support_size=rb.support_size,
                              support_length=rb.support_length, image_size=cfg.model.image_size, seed=cfg.seed)
    return TensorDictReplayBuffer(storage=EpisodicStorage(dataset, seed=cfg.seed), sampler=EpisodicSampler(cfg.seed),
                                  collate_fn=EpisodicStorage.collate, batch_size=rb.batch_size)


def run_config(cfg: DictConfig, steps: int) -> TrainConfig:
    """What the checkpoint records for ``evf-rl evaluate`` / ``plan``: the model, the clip lengths, β."""
    rb, opt = cfg.replay_buffer, cfg.optimization
    return config_from_dict({
        "model": OmegaConf.to_container(cfg.model), "loss": OmegaConf.to_container(cfg.loss), "seed": cfg.seed,
        "data": {"clip_length": rb.clip_length, "support_size": rb.support_size, "support_length": rb.support_length,
                 "batch_size": rb.batch_size, "train_split": "all"},
        "optim": {"lr": opt.lr, "steps": steps, "grad_clip": opt.grad_clip}})


def main() -> None:
    cfg = load_config()
    out = Path(cfg.out)
    data_dir = out / "data"
    if data_dir.exists():  # the buffer would mix an earlier run's pushes into this one's
        raise SystemExit(f"{data_dir} exists (an earlier run's pushes): choose another out=")
    torch.manual_seed(cfg.seed)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)

    # 1. env and model: the model predicts frames under the per-frame push actions [12, 4] of each step
    objects = list(cfg.env.objects)
    env = make_env(cfg, objects, seed=cfg.seed)
    action_dim = env.observation_spec["push", "action"].shape[-1]
    wm = make_world_model(action_dim=action_dim, **OmegaConf.to_container(cfg.model))
    # the policy: CEM through the model's imagination, from images alone; c from the episode's own pushes
    policy = VisualMPCPolicy(wm, online_support=True, seed=cfg.seed, **cfg.planner)

    # 2. loss, optimiser, logger
    loss_fn = SetELBOLoss(wm, **cfg.loss)  # owns the model: loss_fn.parameters() are the model's
    if cfg.optimization.compile:  # in place, the graphs a step repeats (the generator step, once per frame):
        compile_world_model(wm)  # torch.compile(loss_fn) hands inductor the unrolled rollout, too big for a CPU
    optim = torch.optim.Adam(loss_fn.parameters(), lr=cfg.optimization.lr)
    # TorchRL's logger under out/logs: get_logger's for tensorboard / wandb / mlflow; for csv a CSVLogger that
    # stores videos as .pt (get_logger's writes MP4, which needs torchcodec)
    logger = make_logger(cfg.logger.backend, out)
    logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))

    # 3. the collector: whole episodes per batch (frames = env steps = pushes), random pushes first
    pushes = cfg.env.pushes_per_episode
    frames_per_batch = len(objects) * pushes * cfg.collector.episodes_per_iteration
    collector = Collector(env, policy, frames_per_batch=frames_per_batch,
                          total_frames=frames_per_batch * cfg.collector.iterations,
                          init_random_frames=frames_per_batch * cfg.collector.random_iterations)

    rb: TensorDictReplayBuffer | None = None
    collected_frames = trained_steps = 0
    for i, batch in enumerate(tqdm(collector, total=cfg.collector.iterations, desc="model-based loop")):
        collected_frames += batch.numel()
        episode_end = batch["next", "truncated"]  # [E, T, 1]: the last push of each episode
        logger.log_metrics({"collect/goal_distance_mm": batch["next", "goal_distance"][episode_end].mean().item(),
                            "collect/random": float(i < cfg.collector.random_iterations)}, step=collected_frames)

        # 4. experience → replay buffer: each object's pushes become one segment of its shard
        if rb is None:  # the first (random) pushes create the dataset that the buffer then reads
            write_rollouts(batch, data_dir, seed=cfg.seed)
            rb = make_replay_buffer(cfg, data_dir)
        else:
            rb.extend(batch)  # appended atomically; the next rb.sample() sees the new pushes

        # 5. set-ELBO updates: sample → loss → backward → optimiser step → logger
        loss_fn.train()
        for _ in range(cfg.optimization.updates_per_iteration):
            loss_fn.set_step(trained_steps)  # drives the β warm-up
            terms = loss_fn(rb.sample())  # loss_reconstruction, loss_kl_z, loss_kl_context
            loss = check_finite(terms, total_loss(terms), f"non-finite loss at update {trained_steps}")
            optim.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(loss_fn.parameters(), cfg.optimization.grad_clip)
            optim.step()
            trained_steps += 1
            if trained_steps % cfg.logger.log_every == 0:
                logger.log_metrics({"train/loss": loss.item(), "train/psnr": terms["psnr"].item(),
                                    "train/kl_z": terms["kl_z_raw"].item()}, step=trained_steps)
        loss_fn.eval()
        # 6. plan with the updated model: the policy holds the same module, so the next batch uses the
        #    new weights (in this process the weight update is a no-op; a multiprocess collector copies them)
        collector.update_policy_weights_()
    collector.shutdown()

    # 7. the final planning episode, on the first object with a new goal; EVF's c also reads the buffer's
    #    clips of that object (support) besides the pushes the episode executes (online_support)
    dataset = rb.storage.dataset
    rng = np.random.default_rng(cfg.seed)
    support = (dataset.support_videos(objects[0], size=cfg.replay_buffer.support_size,
                                      length=cfg.replay_buffer.support_length, generator=rng)
               if wm.kind == "evf" else None)
    planner = VisualMPCPolicy(wm, support=support, online_support=True, seed=cfg.seed, **cfg.planner)
    eval_env = make_env(cfg, objects[:1], seed=cfg.seed + 1000)
    rollout = eval_env.rollout(pushes, planner)  # [1, pushes]
    distance = rollout["next", "goal_distance"][0, -1].item()
    logger.log_scalar("eval/goal_distance_mm", distance, step=collected_frames)
    eval_env.close()  # (collector.shutdown() closed env)
    close_logger(logger)
    save_checkpoint(out / CHECKPOINT_NAME, model=wm, optimizer=optim, step=trained_steps,
                    config=run_config(cfg, trained_steps))
    print(f"collected_frames={collected_frames} trained_steps={trained_steps} goal_distance_mm={distance:.1f}")


if __name__ == "__main__":
    main()
