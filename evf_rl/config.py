"""Dataclass configs and the named training presets (``debug`` / ``cpu`` / ``paper``).

Configs are plain dataclasses: the CLI, ``examples/`` and tests build them, library functions take
their fields as keyword arguments. Nothing writes derived values back into a config.

Presets (``preset(name, model=...)``):

- ``debug``: tiny widths and 32x32 frames so the whole pipeline runs on a CPU in seconds.
- ``cpu``: the strongest model that trains on 2 CPU cores within an hour (64x64 frames); its measured
  speed is in the README.
- ``kth``: the paper's KTH settings (10 context + 10 predicted frames of action-free 64x64 video,
  the support set the query group's other videos), widths and schedule as ``paper``; ``kth-cpu``:
  the same protocol at the ``cpu`` preset's sizes.
- ``paper``: the paper's Omnipush settings (64x64, 2 context + 10 predicted frames, support of 5,
  batch of 8 from one object, Adam 1e-3, SAVP widths ngf=32, z 8, context 5, β = γ = 1e-3 with the
  KL warm-up of the reference code).

Reference: paper §Omnipush Dataset and §Model Architectures; the authors' released settings.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

__all__ = [
    "DataConfig",
    "LogConfig",
    "LossConfig",
    "MetaConfig",
    "ModelConfig",
    "OptimConfig",
    "TrainConfig",
    "PRESETS",
    "preset",
    "config_from_dict",
]


@dataclass
class ModelConfig:
    """World-model architecture (arguments of :func:`evf_rl.modules.make_world_model`)."""

    kind: Literal["evf", "savp", "oracle"] = "evf"
    """``"evf"`` (experience encoder + context), ``"savp"`` (the same generator, no context) or
    ``"oracle"`` (c = the object's true hidden properties from the batch: the upper bound)."""
    image_size: int = 64
    """Frame side in pixels; must match the dataset."""
    ngf: int = 32
    """Generator width: ConvLSTM channels are (ngf, 2ngf, 4ngf | 2ngf, ngf)."""
    z_dim: int = 8
    """Per-step stochastic latent size (SAVP nz)."""
    context_dim: int = 5
    """Size of the context embedding c (ignored for ``savp``, which has none)."""
    context_frames: int = 2
    """Ground-truth frames the predictor is conditioned on."""
    conditioning: Literal["concat", "film"] = "concat"
    """How the generator takes ``[a, z, c]``: tiled concatenation (the paper) or concatenation plus FiLM."""
    interaction_dim: int = 0
    """Width of the generator's action-context interaction MLP, read by FiLM and the CDNA layer (0: none)."""
    context_query: bool = False
    """EVF only: the experience encoder also reads the query's context frames (c in the query's frame)."""
    context_mode: Literal["sample", "mean"] = "sample"
    """EVF only: the c that training, prediction and planning use, a draw from E_φ(c | S) or its mean."""
    oracle_frame: Literal["image", "object"] = "image"
    """The oracle's c, and an EVF teacher head's target: the centre-of-mass offset in the image frame (turned by
    the first frame's yaw) or in the object's."""
    oracle_properties: Literal["true", "constant", "pose", "look-alike"] = "true"
    """Oracle only: its controls, the same model and recipe with c = 0 for every object (``"constant"``), with
    c = (cos, sin) of the query's first yaw and no property (``"pose"``), or with the mean properties of the
    object's look-alike group (``"look-alike"``: what its twins share, not what tells them apart)."""
    experience_encoder: Literal["conv", "track"] = "conv"
    """EVF only: E_φ's perception, the paper's per-frame conv net or the fixed object track (moments)."""
    nef: int = 64
    """Width of the generator's frame encoder (SAVP: 64)."""
    lstm_kernel_size: int = 5
    """ConvLSTM kernel size (SAVP: 5)."""
    encoder_conv_channels: tuple[int, int, int, int] = (32, 64, 64, 64)
    """EVF: channels of the experience encoder's four per-frame convolutions (recorded for every kind)."""
    encoder_feature_dim: int = 128
    """EVF only: per-frame feature size of the experience encoder."""
    encoder_hidden_dim: int = 128
    """EVF only: LSTM size of the experience encoder."""

    def world_model_kwargs(self, *, action_dim: int, properties_dim: int = 0) -> dict[str, Any]:
        """Keyword arguments for :func:`evf_rl.modules.make_world_model`.

        Args:
            action_dim: the dataset's ``A``.
            properties_dim: the dataset's number of hidden properties (the oracle's ``context_dim``).
        """
        kwargs: dict[str, Any] = dict(
            kind=self.kind,
            action_dim=action_dim,
            image_size=self.image_size,
            ngf=self.ngf,
            z_dim=self.z_dim,
            context_frames=self.context_frames,
            conditioning=self.conditioning,
            interaction_dim=self.interaction_dim,
            nef=self.nef,
            lstm_kernel_size=self.lstm_kernel_size,
            encoder_conv_channels=tuple(self.encoder_conv_channels),
            encoder_feature_dim=self.encoder_feature_dim,
            encoder_hidden_dim=self.encoder_hidden_dim,
        )
        if self.kind == "evf":
            kwargs["context_dim"] = self.context_dim
            kwargs["context_query"] = self.context_query
            kwargs["context_mode"] = self.context_mode
            kwargs["oracle_frame"] = self.oracle_frame  # the teacher head's target (property_weight > 0)
            kwargs["experience_encoder"] = self.experience_encoder
        elif self.kind == "oracle":
            if properties_dim < 1:
                raise ValueError("model kind 'oracle' needs a dataset whose objects record hidden properties")
            kwargs["context_dim"] = properties_dim
            kwargs["oracle_frame"] = self.oracle_frame
            kwargs["oracle_properties"] = self.oracle_properties
        return kwargs


@dataclass
class DataConfig:
    """Episodic sampling (arguments of :class:`evf_rl.data.EpisodicDataset`)."""

    clip_length: int = 12
    """Frames per query clip: ``context_frames`` given, the rest predicted."""
    support_size: int = 5
    """M, support videos per query (drawn without replacement, disjoint from the query)."""
    support_length: int = 12
    """Frames per support video."""
    batch_size: int = 8
    """Query clips per optimisation step."""
    objects_per_batch: int = 1
    """Objects a batch is drawn from (1 = the paper's batch of 8 from one object)."""
    pair_twins: bool = False
    """Draw the objects as look-alike pairs sharing their query starts (objects_per_batch even; data
    generated with ``--paired-twins N``): the twins' different futures under the same push pay for
    using the context."""
    support_actions: bool = False
    """Feed support actions to the experience encoder (the paper learns from observations: off)."""
    support_exclude: Literal["query", "video"] = "query"
    """What a support set must not touch: the query window, or the query's whole video (KTH: the
    support set is the group's other videos)."""
    train_split: Literal["seen", "unseen", "all"] = "seen"
    """Split the model is trained on."""
    eval_split: Literal["seen", "unseen", "all"] = "unseen"
    """Split the periodic prediction GIFs are drawn from."""


@dataclass
class LossConfig:
    """Set-level ELBO weights (arguments of :class:`evf_rl.objectives.SetELBOLoss`)."""

    beta: float = 1e-3
    """Weight of KL(q(z)||p(z)) per step (SAVP ``kl_weight``)."""
    gamma: float = 1e-3
    """Weight of KL(E(c|S)||p(c)), divided by |D| (the paper's stochastic bound) and by the T-1 predicted frames."""
    beta_warmup_steps: int = 0
    """Linear warm-up of β from 0 over this many steps (0 = full weight from the start)."""
    beta_warmup_start: int = 0
    """Step at which the β warm-up starts (β = 0 before it, full β at start + beta_warmup_steps)."""
    free_nats: float = 0.0
    """Free bits on KL(z): each predicted frame's KL(q(z_t)||p(z_t)) is paid only above this many nats
    (``max(KL_t, free_nats)``, as Dreamer's ``free_nats``), so the posterior may carry that much for free
    (0 = the plain KL)."""
    motion_weight: float = 0.0
    """Extra reconstruction weight w on moving, non-pusher pixels (error × (1 + w) there; 0 = plain loss)."""
    property_weight: float = 0.0
    """EVF teacher-student option: weight of the MSE of a head regressing the true hidden properties
    from c during training (0 = off; > 0 gives the model that head). Never used at test time."""
    twin_weight: float = 0.0
    """Weight of the twin-difference term (batches from ``data.pair_twins``): the predicted difference
    between twins pushed alike must match the true one (0 = off)."""


@dataclass
class MetaConfig:
    """Meta-training (the SAVP-MAML baseline); ``algorithm="none"`` is plain ELBO training.

    The inner loop is the test-time adaptation rule of :func:`evf_rl.adaptation.finetune` (a fresh
    Adam on the task's support clips used as query clips), so a meta-trained model is adapted at test
    time exactly as it was meta-trained; the defaults are the paper's SAVP-F/SAVP-MAML rule (50 Adam
    steps at 5e-4). ``evf-rl evaluate`` reads ``inner_steps``/``inner_lr`` from a SAVP-MAML run's
    checkpoint for its adaptation.
    """

    algorithm: Literal["none", "maml", "fomaml"] = "none"
    """``"maml"`` (second order) or ``"fomaml"`` (first order), or ``"none"``."""
    inner_optimizer: Literal["adam"] = "adam"
    """Optimiser of the inner loop: Adam, the test-time rule (recorded so a checkpoint names its rule)."""
    inner_steps: int = 50
    """Adam steps on each task's support clips inside a meta-step (and at test time)."""
    inner_lr: float = 5e-4
    """Learning rate of the inner Adam steps (and of the test-time adaptation)."""

    def __post_init__(self) -> None:
        if self.inner_optimizer != "adam":
            raise ValueError(f"MetaConfig.inner_optimizer: only 'adam' (the test-time rule), "
                             f"got {self.inner_optimizer!r}")


@dataclass
class OptimConfig:
    """Optimiser and schedule."""

    lr: float = 1e-3
    """Adam learning rate (before the first of ``lr_milestones``)."""
    steps: int = 1000
    """Total optimisation steps."""
    lr_milestones: tuple[int, ...] = ()
    """Steps from which the rate is multiplied by ``lr_decay`` once more (a step schedule). The rate is
    a function of the step alone (:meth:`lr_at`), so a resumed run follows it exactly. Empty: a
    constant rate."""
    lr_decay: float = 0.1
    """The factor applied at each of ``lr_milestones``."""
    grad_clip: float | None = 10.0
    """Global gradient-norm clip (None disables)."""
    ema_decay: float = 0.0
    """Keep an exponential moving average of the weights with this decay (0: none; e.g. 0.999, about
    the last 1,000 steps). Each checkpoint then also holds the average, and ``RUN/ema`` is a run
    whose model is it, to evaluate or plan with beside the trained weights."""
    grad_accumulation: int = 1
    """Micro-batches per step (gradients summed, then one Adam step): the same global batch in less
    memory. With more than one micro-batch (or under ``torchrun``), each micro-batch's latent noise
    is seeded by ``(seed, step, micro-batch)``, so a run with ``N`` processes equals a one-process
    run with ``grad_accumulation=N``."""

    def __post_init__(self) -> None:
        self.lr_milestones = tuple(int(m) for m in self.lr_milestones)  # a JSON list from a saved config
        if any(m < 1 for m in self.lr_milestones) or list(self.lr_milestones) != sorted(set(self.lr_milestones)):
            raise ValueError(f"OptimConfig.lr_milestones: expected increasing steps >= 1, got {list(self.lr_milestones)}")
        if not self.lr_decay > 0:
            raise ValueError(f"OptimConfig.lr_decay: expected a factor > 0, got {self.lr_decay}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"OptimConfig.ema_decay: expected 0 (off) or a decay in (0, 1), got {self.ema_decay}")

    def lr_at(self, step: int) -> float:
        """The rate of the update at (0-based) ``step``: ``lr`` times ``lr_decay`` for each milestone
        ``<= step``. With ``lr_milestones=(4000,)`` steps 0..3999 use ``lr`` and 4000 on ``lr * lr_decay``."""
        return self.lr * self.lr_decay ** sum(step >= m for m in self.lr_milestones)


@dataclass
class LogConfig:
    """Logging, checkpoints and preview GIFs."""

    log_every: int = 10
    """Steps between scalar logs."""
    checkpoint_every: int = 100
    """Steps between atomic checkpoints (one is always written at the end)."""
    gif_every: int = 200
    """Steps between prediction-vs-ground-truth GIFs on ``eval_split`` objects (0 disables)."""
    gif_clips: int = 4
    """Clips shown in each GIF."""
    logger: Literal["csv", "tensorboard", "wandb", "mlflow"] = "csv"
    """TorchRL logger backend: ``"csv"`` (no extra package), or ``"tensorboard"``, ``"wandb"``,
    ``"mlflow"``, each needing the extra of its name (``pip install 'evf-rl[wandb]'``). The run's
    config goes to it once as hyperparameters, the preview GIFs' frames as videos."""


@dataclass
class TrainConfig:
    """Everything one training run needs."""

    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    log: LogConfig = field(default_factory=LogConfig)
    meta: MetaConfig = field(default_factory=MetaConfig)
    seed: int = 0
    """Seeds model initialisation, batch sampling and latent sampling."""
    device: str | None = None
    """``"cpu"``, ``"cuda"``, ... (None: CUDA when available, else CPU)."""
    threads: int | None = None
    """``torch.set_num_threads`` for CPU training (None leaves torch's default)."""
    precision: str = "fp32"
    """``"fp32"``, or ``"bf16"``: the forward pass under ``torch.autocast(dtype=torch.bfloat16)``
    (weights, gradients and Adam stay float32). Off by default until measured on the target GPU."""
    compile: bool = False
    """``torch.compile`` the graphs a training step repeats, the generator step (once per predicted frame)
    and the frame encoder (:func:`evf_rl.training.update.compile_world_model`); on CUDA with CUDA graphs
    (mode ``"reduce-overhead"``). The first step pays the compilation (minutes on a CPU; inductor caches
    it for later runs of the same shapes); the weights, and so the checkpoints, are the eager model's.
    Off by default (``benchmarks/bench_train_step.py --compile`` measures what it gains)."""
    preset: str = "custom"
    """Name of the preset this config came from (informational)."""

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (see :func:`config_from_dict`)."""
        return dataclasses.asdict(self)


def config_from_dict(d: dict[str, Any]) -> TrainConfig:
    """Rebuild a :class:`TrainConfig` from :meth:`TrainConfig.to_dict` output.

    Raises:
        ValueError: naming any unknown field.
    """
    sections = {"model": ModelConfig, "data": DataConfig, "loss": LossConfig,
                "optim": OptimConfig, "log": LogConfig, "meta": MetaConfig}
    kwargs: dict[str, Any] = {}
    top_fields = {f.name for f in dataclasses.fields(TrainConfig)}
    for key, value in d.items():
        if key not in top_fields:
            raise ValueError(f"unknown TrainConfig field {key!r}")
        if key in sections:
            cls = sections[key]
            if key == "model" and "extra" in value:  # configs saved before the typed fields: move them over
                value = {**{k: v for k, v in value.items() if k != "extra"}, **value["extra"]}
            if key == "model" and "encoder_conv_channels" in value:
                value = {**value, "encoder_conv_channels": tuple(value["encoder_conv_channels"])}
            names = {f.name for f in dataclasses.fields(cls)}
            unknown = set(value) - names
            if unknown:
                raise ValueError(f"unknown {cls.__name__} field(s) {sorted(unknown)}")
            kwargs[key] = cls(**value)
        else:
            kwargs[key] = value
    return TrainConfig(**kwargs)


def _debug() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(
            image_size=32, ngf=4, z_dim=2, context_dim=2, lstm_kernel_size=3, nef=8,
            encoder_conv_channels=(4, 8, 8, 8), encoder_feature_dim=8, encoder_hidden_dim=8,
        ),
        data=DataConfig(clip_length=5, support_size=2, support_length=5, batch_size=2),
        loss=LossConfig(beta=1e-3, gamma=1e-3),
        optim=OptimConfig(lr=1e-3, steps=20),
        log=LogConfig(log_every=5, checkpoint_every=10, gif_every=10, gif_clips=2),
        preset="debug",
    )


def _cpu() -> TrainConfig:
    # Sized for 2 CPU cores: SAVP, the oracle and EVF train side by side, one thread each, in about
    # 90 minutes (4000 steps): 32x32 frames (area-downsampled from the default 64 px dataset at load
    # time), ngf 8 with 3x3 ConvLSTM kernels, a slim experience encoder, 2 context + 8 predicted
    # frames. FiLM conditioning and a query-conditioned encoder: with the paper's concatenation the
    # generator ignores even a perfect context at this budget (README "Results").
    # Measured speed: README "Results" (benchmarks/bench_train_step.py).
    return TrainConfig(
        model=ModelConfig(
            image_size=32, ngf=8, z_dim=8, context_dim=5, conditioning="film", context_query=True,
            lstm_kernel_size=3, nef=16, encoder_conv_channels=(8, 16, 16, 16), encoder_feature_dim=32,
            encoder_hidden_dim=32,
        ),
        data=DataConfig(clip_length=10, support_size=3, support_length=10, batch_size=8),
        loss=LossConfig(beta=1e-3, gamma=1e-3, beta_warmup_steps=500),
        optim=OptimConfig(lr=1e-3, steps=4000),
        log=LogConfig(log_every=20, checkpoint_every=250, gif_every=500, gif_clips=4),
        threads=1,
        preset="cpu",
    )


def _paper() -> TrainConfig:
    # 64x64, 2 context + 10 predicted, batch 8 from one object, Adam 1e-3, L1 + 1e-3 KL with the
    # reference code's linear anneal: β = 0 until step 50k, then linear to full β at step 100k
    # (beta_warmup_start=50k, beta_warmup_steps=50k), nz 8, context 5, ngf 32.
    return TrainConfig(
        model=ModelConfig(image_size=64, ngf=32, z_dim=8, context_dim=5),
        data=DataConfig(clip_length=12, support_size=5, support_length=12, batch_size=8),
        loss=LossConfig(beta=1e-3, gamma=1e-3, beta_warmup_start=50_000, beta_warmup_steps=50_000),
        optim=OptimConfig(lr=1e-3, steps=100_000, grad_clip=None),
        log=LogConfig(log_every=50, checkpoint_every=1000, gif_every=5000, gif_clips=4),
        preset="paper",
    )


def _kth() -> TrainConfig:
    # The paper's KTH setting: 64x64 gray video (repeated to RGB), no actions, 10 context + 10
    # predicted frames, the support set the other videos of the query's (person, action) group
    # (3 clips of 20 frames), the SAVP/paper widths and KL schedule of the `paper` preset.
    cfg = _paper()
    cfg.model.context_frames = 10
    cfg.data = DataConfig(clip_length=20, support_size=3, support_length=20, batch_size=8, support_exclude="video")
    cfg.preset = "kth"
    return cfg


def _kth_cpu() -> TrainConfig:
    # The kth protocol (10 + 10 frames, support = the group's other videos) at the cpu preset's
    # sizes (32 px, ngf 8), for the procedural walkers benchmark on 2 CPU cores.
    cfg = _cpu()
    cfg.model.context_frames = 10
    cfg.data = DataConfig(clip_length=20, support_size=3, support_length=20, batch_size=8, support_exclude="video")
    cfg.optim.steps = 1200
    cfg.preset = "kth-cpu"
    return cfg


PRESETS = {"debug": _debug, "cpu": _cpu, "paper": _paper, "kth": _kth, "kth-cpu": _kth_cpu}


def preset(name: str, *, model: Literal["evf", "savp", "oracle"] = "evf") -> TrainConfig:
    """Return a fresh :class:`TrainConfig` for a named preset.

    Args:
        name: ``"debug"``, ``"cpu"`` or ``"paper"``.
        model: ``"evf"``, ``"savp"`` or ``"oracle"``.

    Examples:
        >>> cfg = preset("debug", model="savp")
        >>> cfg.model.kind, cfg.model.image_size
        ('savp', 32)
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    if model not in ("evf", "savp", "oracle"):
        raise ValueError(f"unknown model kind {model!r}; choose 'evf', 'savp' or 'oracle'")
    cfg = PRESETS[name]()
    cfg.model.kind = model
    return cfg
