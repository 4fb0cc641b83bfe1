"""The settings of ``evf-rl train``: :class:`TrainSettings`, overrides of single
:class:`~evf_rl.config.TrainConfig` fields on a preset or a saved run (the command's options are
derived from it, :mod:`evf_rl.settings`)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from evf_rl.config import TrainConfig, config_from_dict, preset

__all__ = ["TrainSettings"]



def _to(target: str) -> dict[str, str]:
    return {"target": target}


@dataclass(kw_only=True)
class TrainSettings:
    """What ``evf-rl train`` takes: the data, the run directory, a preset (or the run's saved config
    with ``resume``) and overrides of single :class:`TrainConfig` fields.

    Every override defaults to ``None``: the preset's (or the saved run's) value stays. The
    command's options are derived from these fields (:mod:`evf_rl.settings`); :meth:`to_config`
    builds the :class:`TrainConfig`.
    """

    data: Path
    """Dataset directory (evf-rl generate --out)."""
    out: Path
    """Run directory (checkpoint, logs, GIFs)."""
    preset: Literal["debug", "cpu", "paper", "kth", "kth-cpu"] | None = None
    """Named configuration (default cpu; with --resume: the run's saved config.json)."""
    model: Literal["evf", "savp", "oracle"] | None = None
    """World model kind (default evf; oracle: c = the true hidden properties, the upper bound)."""
    resume: bool = False
    """Continue from RUN/checkpoint.pt with RUN/config.json (options given override it)."""
    steps: int | None = None
    """Total optimisation steps (default: the preset's)."""
    lr: float | None = field(default=None, metadata=_to("optim.lr"))
    """Adam learning rate (default: the preset's, cpu 1e-3); with --resume it replaces the saved run's
    from the resumed step on (e.g. a last stretch at a lower rate)."""
    lr_milestones: tuple[int, ...] | None = field(default=None, metadata=_to("optim.lr_milestones"))
    """Steps from which the rate is multiplied by --lr-decay once more (default: none, a constant rate),
    e.g. --steps 5000 --lr-milestones 4000: a last 1000 steps at a tenth of the rate."""
    lr_decay: float | None = field(default=None, metadata=_to("optim.lr_decay"))
    """The factor applied at each of --lr-milestones (default 0.1)."""
    ema_decay: float | None = field(default=None, metadata=_to("optim.ema_decay"))
    """Also keep an exponential moving average of the weights (e.g. 0.999, about the last 1,000 steps;
    default 0: none); RUN/ema is then a run with the averaged weights (evf-rl evaluate --runs RUN/ema)."""
    init_from: Path | None = None
    """Start from the weights of this run's checkpoint (e.g. MAML from a trained SAVP; without it,
    training and meta-training start from scratch)."""
    image_size: int | None = field(default=None, metadata=_to("model.image_size"))
    """Frame side the model works at (default: the preset's; cpu 32); the dataset's frames are
    area-downsampled to it, so it must divide their side (64 for evf-rl generate's data); the
    generator takes multiples of 8 (16 with an experience encoder)."""
    ngf: int | None = field(default=None, metadata=_to("model.ngf"))
    """Generator width: ConvLSTM channels (ngf, 2ngf, 4ngf | 2ngf, ngf) (default: the preset's; cpu 8)."""
    conditioning: Literal["concat", "film"] | None = field(default=None, metadata=_to("model.conditioning"))
    """How the generator takes [a, z, c]: the paper's concatenation or FiLM (default: the preset's)."""
    interaction_dim: int | None = field(default=None, metadata=_to("model.interaction_dim"))
    """Width of an MLP over [a, z, c] whose output FiLM and the CDNA motion kernels also read, so that
    how a push moves the object can depend on its context (default 0: none, SAVP's linear conditioning)."""
    context_query: bool | None = field(default=None, metadata=_to("model.context_query"))
    """EVF: the experience encoder also reads the query's context frames."""
    context_dim: int | None = field(default=None, metadata=_to("model.context_dim"))
    """EVF: the size of c (default: the preset's; cpu 5). A run made with two_stage_world_model has
    its oracle's (4 on omnipush-sim): give it to train on from that run with --init-from."""
    context_mode: Literal["sample", "mean"] | None = field(default=None, metadata=_to("model.context_mode"))
    """EVF: the c that training, prediction and planning use, a draw from E(c|S) or its mean (default
    sample; a two-stage run uses the mean)."""
    experience_encoder: Literal["conv", "track"] | None = field(default=None,
                                                                 metadata=_to("model.experience_encoder"))
    """EVF: E(c|S)'s perception, the paper's conv net on pixels or a fixed object segmentation's
    moments (TrackingExperienceEncoder)."""
    oracle_frame: Literal["image", "object"] | None = field(default=None, metadata=_to("model.oracle_frame"))
    """Oracle (and the teacher head's target): centre-of-mass offset in the image or object frame."""
    oracle_properties: Literal["true", "constant", "pose", "look-alike"] | None = field(
        default=None, metadata=_to("model.oracle_properties"))
    """Oracle: its true properties, or a control: "constant" (c = 0 for every object: the same model and
    recipe without the properties, so that what they add can be told from the recipe) or "pose" (c = the
    cosine and sine of the query's first yaw, no property: what knowing the pose exactly adds) or "look-alike"
    (the mean properties of the object and its look-alike twins: what telling the twins apart adds)."""
    property_weight: float | None = field(default=None, metadata=_to("loss.property_weight"))
    """EVF teacher-student option: weight of regressing the true hidden properties from c."""
    free_nats: float | None = field(default=None, metadata=_to("loss.free_nats"))
    """Free bits on KL(z): each frame's KL is paid only above this many nats (default 0: the plain KL)."""
    beta: float | None = field(default=None, metadata=_to("loss.beta"))
    """Weight of KL(z) per frame (default: the preset's, 1e-3)."""
    motion_weight: float | None = field(default=None, metadata=_to("loss.motion_weight"))
    """Motion-weighted reconstruction: each pixel whose ground truth moves (the pusher excluded)
    counts 1 + w times (default 0: the plain loss)."""
    twin_weight: float | None = field(default=None, metadata=_to("loss.twin_weight"))
    """With --pair-twins: weight of the twin-difference term, the predicted difference between the twins'
    futures against the true one (default 0: off)."""
    seed: int | None = field(default=None, metadata=_to("seed"))
    """Override the preset's seed."""
    device: str | None = field(default=None, metadata=_to("device"))
    """cpu, cuda, cuda:1 ... (default: CUDA when available)."""
    threads: int | None = field(default=None, metadata=_to("threads"))
    """Torch CPU threads."""
    logger: Literal["csv", "tensorboard", "wandb", "mlflow"] | None = field(default=None, metadata=_to("log.logger"))
    """TorchRL logger backend (default csv, RUN/logs); tensorboard, wandb and mlflow need the extra of
    their name, e.g. pip install 'evf-rl[wandb]' (W&B reads WANDB_PROJECT, WANDB_MODE=offline, ...)."""
    meta: Literal["none", "maml", "fomaml"] | None = field(default=None, metadata=_to("meta.algorithm"))
    """Meta-train with MAML (second order) or first-order MAML: the SAVP-MAML baseline."""
    inner_steps: int | None = field(default=None, metadata=_to("meta.inner_steps"))
    """MAML inner Adam steps, the test-time adaptation rule (default 50; fewer on a CPU: evaluate reads
    the rule from the checkpoint)."""
    inner_lr: float | None = field(default=None, metadata=_to("meta.inner_lr"))
    """MAML inner Adam learning rate (default 5e-4)."""
    objects_per_batch: int | None = field(default=None, metadata=_to("data.objects_per_batch"))
    """Objects (tasks) per batch (default: the preset's 1; meta-training from a preset: 4; --pair-twins: 2)."""
    pair_twins: bool | None = field(default=None, metadata=_to("data.pair_twins"))
    """Batches of look-alike twins under the same pushes (data from evf-rl generate --paired-twins N):
    half of each batch from one object, half from its twin, with the same query starts."""
    precision: Literal["fp32", "bf16"] | None = field(default=None, metadata=_to("precision"))
    """bf16: the forward pass under torch.autocast (default fp32)."""
    compile: bool | None = field(default=None, metadata=_to("compile"))
    """torch.compile the graphs a step repeats (the generator step, the frame encoder; with CUDA graphs on
    a GPU): the first step compiles (minutes on a CPU), checkpoints stay those of an eager run."""
    grad_accumulation: int | None = field(default=None, metadata=_to("optim.grad_accumulation"))
    """Micro-batches per step (the same global batch in less memory); under torchrun the batch is
    split over the processes instead (torchrun --nproc_per_node N -m evf_rl train ...)."""
    progress: bool | None = None
    """tqdm bar over steps (default: only on a terminal; --progress also writes it to a redirected
    log, e.g. under nohup)."""

    def to_config(self) -> TrainConfig:
        """The run's :class:`TrainConfig`: the saved one when resuming (if present), else the preset's,
        with every override that is set.

        Raises:
            ValueError: ``preset`` / ``model`` differ from a saved run being resumed, or an override is
                out of range.
        """
        saved = Path(self.out) / "config.json"
        resuming = self.resume and saved.exists()
        if resuming:
            cfg = config_from_dict(json.loads(saved.read_text()))
            for flag, given, saved_value in (("--preset", self.preset, cfg.preset), ("--model", self.model, cfg.model.kind)):
                if given is not None and given != saved_value:
                    raise ValueError(f"{flag} {given} differs from the run's {saved} ({saved_value}); "
                                     f"drop {flag} to resume the saved run")
        else:
            cfg = preset(self.preset or "cpu", model=self.model or "evf")
        if resuming and self.image_size is not None and self.image_size != cfg.model.image_size:
            raise ValueError(f"--image-size {self.image_size} differs from the run's {saved} "
                             f"({cfg.model.image_size}): a checkpoint cannot change its frame size")
        if self.grad_accumulation is not None and self.grad_accumulation < 1:
            raise ValueError(f"grad_accumulation must be >= 1, got {self.grad_accumulation}")
        for f in dataclasses.fields(self):
            target, value = f.metadata.get("target"), getattr(self, f.name)
            if target is None or value is None:
                continue
            *path, name = target.split(".")
            section = cfg
            for part in path:
                section = getattr(section, part)
            setattr(section, name, value)
        cfg.optim = dataclasses.replace(cfg.optim)  # re-checks the schedule's overrides
        if self.objects_per_batch is None and self.meta not in (None, "none") and not resuming:
            cfg.data.objects_per_batch = 4  # a meta-batch of 4 tasks (objects), 2 query clips each
        if self.objects_per_batch is None and self.pair_twins and not resuming:
            cfg.data.objects_per_batch = 2  # one look-alike pair
        if cfg.loss.twin_weight > 0 and not cfg.data.pair_twins:
            raise ValueError("--twin-weight needs --pair-twins: the term compares the twins of a paired batch")
        if cfg.loss.twin_weight > 0 and cfg.optim.grad_accumulation > 1:
            raise ValueError("--twin-weight cannot split a paired batch into micro-batches (--grad-accumulation 1)")
        return cfg
