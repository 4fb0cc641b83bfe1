"""SAVP-MAML: model-agnostic meta-learning of the world model over objects (tasks).

Dimension legend: ``B`` batch, ``K`` tasks (objects) per batch, ``M`` support clips, ``T`` time.

One meta-step on an :class:`~evf_rl.data.EpisodicDataset` batch drawn with ``objects_per_batch=K``
and ``with_actions=True`` (items grouped by ``"object_id"``): for each task k,

1. **adaptation support**: S_k is the support set of one of the task's items, chosen so that it
   shares no frame with *any* query clip of the task (:func:`disjoint_task_support`; the sampler
   only keeps each item's support disjoint from that item's own query); query items that every
   candidate support set overlaps are left out of the outer loss (``"dropped_queries"``);
2. **inner loop**: ``θ'_k = Adapt(θ; S_k)``, ``inner_steps`` steps of the set-level ELBO on the
   support clips used as training clips (see :func:`~evf_rl.adaptation.support_as_queries`);
3. **outer loss**: ``L(θ'_k; Q_k)``, the ELBO on the task's (kept) query items evaluated with the
   adapted weights (the items keep their own support sets, which drive an EVF model's context);

then the meta-gradient ``(1/K) Σ_k ∇_θ L(θ'_k; Q_k)`` is applied to the meta-parameters θ by the
optimiser (Adam in the training loop). ``first_order=False`` differentiates through the inner
steps (``create_graph=True``; the adapted weights are swapped into the model with
``TensorDict.from_module`` / ``to_module``); ``first_order=True`` (FOMAML) uses the outer gradient at
the adapted weights, ``∇_{θ'} L(θ'_k; Q_k)``, as the meta-gradient.

**Inner rule = test-time rule.** Meta-training adapts with the rule the meta-trained model is
adapted with at test time: by default (``inner_optimizer="adam"``) the inner loop is exactly
:func:`~evf_rl.adaptation.finetune`'s, a *fresh* Adam (torch's defaults, β = (0.9, 0.999),
ε = 1e-8) over all trainable weights, full-batch on the M support clips, written out functionally
so that second-order MAML can differentiate through it; ``finetune(model, S, steps=inner_steps,
lr=inner_lr)`` then reproduces the inner loop's adapted weights (up to float rounding) for the same
loss and noise. The loss is the training loss (its current β warm-up and ``motion_weight``; finetune
uses full β and no motion weight), and the model stays in train mode (it differs from eval mode only
with scheduled sampling, off by default). The paper's rule, 50 Adam steps at 5e-4, is the default (``MetaConfig``); it costs
about 50 forward/backward passes of the M support clips per task and meta-step, so on a CPU use
fewer steps (``--inner-steps``): ``evf-rl evaluate`` reads a SAVP-MAML run's ``inner_steps`` /
``inner_lr`` from its checkpoint and adapts with them (:func:`finetune_rule`). Plain SGD
(``inner_optimizer="sgd"``, classic MAML) remains available through the library API, but no
evaluation adapts with SGD.

Note on the paper's baseline: the reference code's "MAML" (``train_evf.py``, ``evaluate_reptile.py``)
is first-order **Reptile** (θ ← θ + ε (mean_k θ'_k - θ), with ε = 1 by default: plain multi-task
training), and no second-order MAML exists there. This module implements MAML proper, with a
first-order option; at test time the meta-trained model is adapted like SAVP-F (paper: 5 videos,
50 Adam steps, lr 5e-4).

Reference: EVF paper §Experiments (SAVP-MAML baseline); Finn et al. 2017, "Model-Agnostic
Meta-Learning" (Alg. 1, first-order approximation §5.2).
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Any, Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from evf_rl.adaptation.finetune import support_as_queries
from evf_rl.adaptation.tasks import disjoint_task_support, finetune_rule, task_indices
from evf_rl.objectives import NonFiniteLossError, check_finite, total_loss

__all__ = [
    "MAMLUpdate",
    "adapt_parameters",
    "disjoint_task_support",
    "task_indices",
    "finetune_rule",
    "trainable_parameters",
]

_ADAM_BETAS = (0.9, 0.999)  # torch.optim.Adam's defaults, which finetune uses
_ADAM_EPS = 1e-8
_INNER_OPTIMIZERS = ("adam", "sgd")


def trainable_parameters(module: nn.Module) -> TensorDictBase:
    """The parameters of ``module`` that require grad, as a nested TensorDict of the real ``nn.Parameter``s.

    ``with params.to_module(module):`` swaps (possibly non-leaf, adapted) values in temporarily.

    Examples:
        >>> net = nn.Sequential(nn.Linear(2, 3))
        >>> sorted(trainable_parameters(net).keys(include_nested=True, leaves_only=True))
        [('0', 'bias'), ('0', 'weight')]
    """
    params = TensorDict.from_module(module)
    keys = [k for k, v in params.items(include_nested=True, leaves_only=True)
            if isinstance(v, nn.Parameter) and v.requires_grad]
    return params.select(*keys)


def _loss_world_model(loss_fn: nn.Module) -> nn.Module:
    model = getattr(loss_fn, "world_model", None)
    if not isinstance(model, nn.Module):
        raise TypeError(f"loss_fn must hold the model as .world_model (like SetELBOLoss), got {type(loss_fn).__name__}")
    return model


def _dataset_size_key(loss_fn: nn.Module) -> NestedKey:
    keys = getattr(loss_fn, "tensor_keys", None)
    return getattr(keys, "dataset_size", "dataset_size")


def _cudnn_guard(create_graph: bool, params: TensorDictBase):
    # cuDNN's fused RNN kernels have no double backward; second-order MAML on CUDA runs without cuDNN.
    leaves = list(params.values(include_nested=True, leaves_only=True))
    if create_graph and leaves and leaves[0].is_cuda:
        return torch.backends.cudnn.flags(enabled=False)
    return contextlib.nullcontext()


def adapt_parameters(
    loss_fn: nn.Module,
    support: TensorDictBase,
    *,
    params: TensorDictBase | None = None,
    inner_steps: int = 50,
    inner_lr: float = 5e-4,
    optimizer: Literal["adam", "sgd"] = "adam",
    create_graph: bool = False,
    dataset_size: float | None = None,
) -> tuple[TensorDictBase, list[torch.Tensor]]:
    """The MAML inner loop: ``inner_steps`` steps of ``loss_fn`` on one task's support clips.

    With ``optimizer="adam"`` (default) this is :func:`~evf_rl.adaptation.finetune`'s rule written
    functionally: a fresh Adam (β = (0.9, 0.999), ε = 1e-8, the update of ``torch.optim.Adam``) over
    every weight that receives a gradient, full-batch on the M support clips. ``"sgd"`` is the
    classic MAML step ``θ ← θ - α ∇L``.

    The model (``loss_fn.world_model``) is not modified: the adapted weights are returned as a
    TensorDict to be swapped in with ``with fast.to_module(loss_fn.world_model): ...``.

    Args:
        loss_fn: a :class:`~evf_rl.objectives.SetELBOLoss` (anything holding ``.world_model`` and
            returning ``loss_*`` terms).
        support: one task's support set ``[M]`` with ``"pixels"`` and ``"action"`` (see
            :func:`~evf_rl.adaptation.support_as_queries`).
        params: the starting weights (default: :func:`trainable_parameters` of the model, i.e. the
            meta-parameters themselves).
        inner_steps: optimiser steps (0 returns ``params``).
        inner_lr: learning rate (Adam) or step size α (SGD).
        optimizer: ``"adam"`` (the test-time rule) or ``"sgd"``.
        create_graph: keep the graph of the inner gradients (second-order MAML): the result is then
            differentiable w.r.t. ``params`` through the updates (Adam's moments included). Without
            it each step's update is a constant, so ``d fast / d params`` is the identity (first-order
            MAML).
        dataset_size: ``|D|`` of the task for the context term (default ``M``).

    Returns:
        ``(fast, losses)``: the adapted weights and the detached inner loss before each step.

    Raises:
        evf_rl.training.NonFiniteLossError: an inner loss became NaN/inf.

    Examples:
        >>> from evf_rl.modules import make_world_model
        >>> from evf_rl.objectives import SetELBOLoss
        >>> loss = SetELBOLoss(make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2))
        >>> support = TensorDict({"pixels": torch.rand(2, 3, 3, 16, 16), "action": torch.rand(2, 3, 4)}, [2])
        >>> fast, losses = adapt_parameters(loss, support, inner_steps=2, inner_lr=1e-3)
        >>> len(losses)
        2

    Reference: Finn et al. 2017, Alg. 1 (inner update); Kingma & Ba 2015 (Adam).
    """

    if int(inner_steps) < 0:
        raise ValueError(f"inner_steps must be >= 0, got {inner_steps}")
    if optimizer not in _INNER_OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {_INNER_OPTIMIZERS}, got {optimizer!r}")
    model = _loss_world_model(loss_fn)
    fast = trainable_parameters(model) if params is None else params
    keys = list(fast.keys(include_nested=True, leaves_only=True))
    device = fast.get(keys[0]).device if keys else None
    batch = support_as_queries(support, model, dataset_size=dataset_size,
                               dataset_size_key=_dataset_size_key(loss_fn), who="MAML inner loop")
    if device is not None:
        batch = batch.to(device)
    b1, b2 = _ADAM_BETAS
    exp_avg: dict[Any, torch.Tensor] = {}
    exp_avg_sq: dict[Any, torch.Tensor] = {}
    count: dict[Any, int] = {}  # Adam's per-parameter step (parameters without a gradient are skipped)
    losses: list[torch.Tensor] = []
    with _cudnn_guard(create_graph, fast):
        for s in range(int(inner_steps)):
            with fast.to_module(model):
                total = total_loss(loss_fn(batch))
            if not torch.isfinite(total):
                raise NonFiniteLossError(f"non-finite MAML inner loss at inner step {s}: {total.item()}")
            losses.append(total.detach())
            leaves = [fast.get(k) for k in keys]
            grads = torch.autograd.grad(total, leaves, create_graph=create_graph, allow_unused=True)
            new = {}
            for k, p, g in zip(keys, leaves, grads):
                if g is None:
                    new[k] = p
                elif optimizer == "sgd":
                    new[k] = p - inner_lr * g
                else:  # torch.optim.Adam's single-tensor update, out of place
                    t = count[k] = count.get(k, 0) + 1
                    m_prev, v_prev = exp_avg.get(k), exp_avg_sq.get(k)  # None: zero state of a fresh Adam
                    m = exp_avg[k] = (1 - b1) * g if m_prev is None else b1 * m_prev + (1 - b1) * g
                    v = exp_avg_sq[k] = (1 - b2) * g * g if v_prev is None else b2 * v_prev + (1 - b2) * g * g
                    # sqrt has an infinite derivative at 0 (a weight whose gradient is exactly 0): clamp
                    # when differentiating through the update; the value changes by < 1e-18.
                    root = (v.clamp_min(1e-38) if create_graph else v).sqrt()
                    denom = root / (1 - b2**t) ** 0.5 + _ADAM_EPS
                    new[k] = p - (inner_lr / (1 - b1**t)) * m / denom
            fast = TensorDict(new, batch_size=[])
    return fast, losses


class MAMLUpdate:
    """One MAML meta-step; a drop-in replacement for :class:`evf_rl.training.ELBOUpdate`.

    ``update(batch, step)`` splits the batch into tasks by ``object_id_key``, picks each task's
    adaptation support set disjoint from all of the task's query clips
    (:func:`disjoint_task_support`), adapts the model on it (:func:`adapt_parameters`, by default
    with the test-time rule of :func:`~evf_rl.adaptation.finetune`: a fresh Adam), evaluates the
    set-level ELBO of the task's query items with the adapted weights, averages the meta-gradients
    over tasks (each task counts equally, whatever its number of items), optionally clips their
    global norm, and calls ``optimizer.step()``. See the module docstring for the maths and how this
    differs from the authors' Reptile.

    The training loop (:func:`evf_rl.training.train`) builds it as
    ``make_update(loss_fn, optimizer, grad_clip=...)``, e.g.
    ``make_update=functools.partial(MAMLUpdate, inner_steps=5, inner_lr=5e-4, first_order=False)``;
    its dataset must be built with ``with_actions=True`` and ``objects_per_batch=K``.

    Args:
        loss_fn: a :class:`~evf_rl.objectives.SetELBOLoss` over the world model (``loss_fn.world_model``).
        optimizer: the outer optimiser over the meta-parameters.
        grad_clip: global norm clip of the meta-gradient (None disables).
        inner_steps: inner steps on the support clips per task (0: multi-task training, no
            adaptation). Default 50, the paper's test-time rule.
        inner_lr: inner learning rate (default 5e-4, the paper's test-time rule).
        inner_optimizer: ``"adam"`` (finetune's rule, what evaluation adapts with) or ``"sgd"``.
        first_order: FOMAML (True) or second-order MAML through the inner steps (False).
        track_adaptation: also compute, without gradients, ``inner_loss_after`` (support loss at the
            adapted weights) and ``query_loss_before`` (query loss at the meta-weights): about one
            extra forward pass per task and two per task with ``inner_steps=0``.
        object_id_key: key grouping the items into tasks.
        query_start_key, support_start_key: first frames of the query clips ``[B]`` and of the
            support clips ``[B, M]`` (written by :class:`~evf_rl.data.EpisodicDataset`); needed for
            any task of more than one item, to keep its adaptation support off its queries.

    Returns (of ``__call__``):
        A detached TensorDict: the outer ``loss_*`` terms and diagnostics of the loss averaged over
        tasks, ``"loss"`` (the summed outer objective, averaged over tasks), ``"inner_loss_before"``
        (support loss at the meta-weights), ``"meta_grad_norm"`` (before clipping), ``"num_tasks"``,
        ``"dropped_queries"`` (query items left out because every candidate support set of their task
        overlapped them), and with ``track_adaptation`` ``"inner_loss_after"`` and ``"query_loss_before"``.

    Raises:
        NonFiniteLossError: an inner or outer loss or the meta-gradient is NaN/inf; raised before
            ``optimizer.step()`` (the gradients are cleared, no parameter is touched).
        ValueError: the batch has no ``object_id_key``, no support actions, or no clip starts for a
            task of several items.

    Examples:
        >>> from evf_rl.modules import make_world_model
        >>> from evf_rl.objectives import SetELBOLoss
        >>> wm = make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2)
        >>> loss = SetELBOLoss(wm)
        >>> update = MAMLUpdate(loss, torch.optim.Adam(wm.parameters(), 1e-3), inner_steps=2, first_order=False)
        >>> batch = TensorDict({"object_id": torch.tensor([0, 0, 1, 1]), "dataset_size": torch.full((4,), 3.0),
        ...     "query": {"pixels": torch.rand(4, 3, 3, 16, 16), "action": torch.rand(4, 3, 4),
        ...               "start": torch.tensor([0, 3, 0, 3])},
        ...     "support": {"pixels": torch.rand(4, 2, 3, 3, 16, 16), "action": torch.rand(4, 2, 3, 4),
        ...                 "start": torch.tensor([[6, 9], [9, 12], [6, 9], [9, 12]])}}, [4])
        >>> out = update(batch, step=0)
        >>> int(out["num_tasks"]), int(out["dropped_queries"]), bool(torch.isfinite(out["loss"]))
        (2, 0, True)

    Reference: EVF §Experiments (SAVP-MAML); Finn et al. 2017, Alg. 1 and §5.2 (first order).
    """

    def __init__(
        self,
        loss_fn: nn.Module,
        optimizer: torch.optim.Optimizer,
        *,
        grad_clip: float | None = None,
        inner_steps: int = 50,
        inner_lr: float = 5e-4,
        inner_optimizer: Literal["adam", "sgd"] = "adam",
        first_order: bool = True,
        track_adaptation: bool = False,
        object_id_key: NestedKey = "object_id",
        query_start_key: NestedKey = ("query", "start"),
        support_start_key: NestedKey = ("support", "start"),
    ) -> None:
        if int(inner_steps) < 0:
            raise ValueError(f"inner_steps must be >= 0, got {inner_steps}")
        if not inner_lr > 0:
            raise ValueError(f"inner_lr must be > 0, got {inner_lr}")
        if inner_optimizer not in _INNER_OPTIMIZERS:
            raise ValueError(f"inner_optimizer must be one of {_INNER_OPTIMIZERS}, got {inner_optimizer!r}")
        self.loss_fn = loss_fn
        self.world_model = _loss_world_model(loss_fn)
        self.optimizer = optimizer
        self.grad_clip = grad_clip
        self.inner_steps = int(inner_steps)
        self.inner_lr = float(inner_lr)
        self.inner_optimizer = inner_optimizer
        self.first_order = bool(first_order)
        self.track_adaptation = bool(track_adaptation)
        self.object_id_key = object_id_key
        self.query_start_key = query_start_key
        self.support_start_key = support_start_key
        self.params = [p for g in optimizer.param_groups for p in g["params"]]

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(inner_steps={self.inner_steps}, inner_lr={self.inner_lr}, "
                f"inner_optimizer={self.inner_optimizer!r}, first_order={self.first_order}, "
                f"grad_clip={self.grad_clip})")

    def _keys(self) -> tuple[NestedKey, NestedKey, NestedKey]:
        model = self.world_model
        return (getattr(model, "pixels_key", ("query", "pixels")),
                getattr(model, "support_pixels_key", ("support", "pixels")),
                getattr(model, "support_action_key", ("support", "action")))

    def _choose_support(self, batch: TensorDictBase, idx: torch.Tensor) -> tuple[int, torch.Tensor]:
        """``(item, kept query indices)`` of one task: see :func:`disjoint_task_support`."""
        if len(idx) == 1:  # the sampler keeps an item's support off its own query
            return int(idx[0]), idx
        keys = batch.keys(include_nested=True)
        missing = [k for k in (self.query_start_key, self.support_start_key) if k not in keys]
        if missing:
            raise ValueError(
                f"MAMLUpdate: batch has no {missing[0]!r}: a task of {len(idx)} items needs the clips' first "
                f"frames to keep its adaptation support disjoint from all of its queries (EpisodicDataset "
                f"batches carry them)"
            )
        pix_key, sup_key, _ = self._keys()
        j, keep = disjoint_task_support(batch.get(self.query_start_key)[idx], batch.get(pix_key).shape[1],
                                        batch.get(self.support_start_key)[idx], batch.get(sup_key).shape[2])
        if not bool(keep.any()):
            raise ValueError(f"MAMLUpdate: every support set of the task of items {idx.tolist()} overlaps all of "
                             f"its queries (an item's support must be disjoint from its own query)")
        return int(idx[j]), idx[keep]

    def _task_support(self, batch: TensorDictBase, first: int) -> tuple[TensorDict, float | None]:
        _, pix_key, act_key = self._keys()
        keys = batch.keys(include_nested=True)
        if pix_key not in keys:
            raise ValueError(f"MAMLUpdate: batch has no {pix_key!r} (the support clips of the inner loop)")
        if act_key not in keys:
            raise ValueError(
                f"MAMLUpdate: batch has no {act_key!r}: the inner loop trains on the support clips and needs "
                f"their actions; build the EpisodicDataset with with_actions=True (DataConfig.support_actions)"
            )
        pixels, action = batch.get(pix_key)[first], batch.get(act_key)[first]  # [M, T_s, ...]
        support = TensorDict({"pixels": pixels, "action": action}, batch_size=pixels.shape[:1])
        size_key = _dataset_size_key(self.loss_fn)
        size = float(batch.get(size_key)[first]) if size_key in keys else None
        return support, size

    def _clear_grads(self, meta: Sequence[torch.Tensor]) -> None:
        for p in list(meta) + self.params:
            p.grad = None

    def __call__(self, batch: TensorDictBase, step: int) -> TensorDictBase:

        if batch.batch_dims != 1:
            raise ValueError(f"MAMLUpdate: expected a batch of batch size [B], got {list(batch.batch_size)}")
        if self.object_id_key not in batch.keys(include_nested=True):
            raise ValueError(f"MAMLUpdate: batch has no {self.object_id_key!r} [B] to group items into tasks")
        self.loss_fn.set_step(step)
        params = trainable_parameters(self.world_model)
        meta = list(params.values(include_nested=True, leaves_only=True))
        tasks = task_indices(batch.get(self.object_id_key))
        K = len(tasks)
        self._clear_grads(meta)
        create_graph = not self.first_order
        outer_tds, totals, inner_before, inner_after, query_before = [], [], [], [], []
        dropped = 0
        try:
            for idx in tasks:
                first, kept = self._choose_support(batch, idx)
                dropped += len(idx) - len(kept)
                support, size = self._task_support(batch, first)
                query = batch[kept]
                fast, losses = adapt_parameters(
                    self.loss_fn, support, params=params, inner_steps=self.inner_steps, inner_lr=self.inner_lr,
                    optimizer=self.inner_optimizer, create_graph=create_graph, dataset_size=size,
                )
                with _cudnn_guard(create_graph, fast), fast.to_module(self.world_model):
                    loss_td = self.loss_fn(query)
                    total = check_finite(loss_td, total_loss(loss_td), f"non-finite MAML outer loss at step {step}")
                    # First order: fast = params - Σ const, so this backward is ∇_θ' L at the adapted weights.
                    (total / K).backward()
                    if self.track_adaptation:
                        with torch.no_grad():
                            inner_after.append(total_loss(self.loss_fn(
                                support_as_queries(support, self.world_model, dataset_size=size,
                                                   dataset_size_key=_dataset_size_key(self.loss_fn)).to(query.device)
                            )))
                if self.track_adaptation:
                    with torch.no_grad():
                        query_before.append(total_loss(self.loss_fn(query)))
                outer_tds.append(loss_td.detach())
                totals.append(total.detach())
                if losses:
                    inner_before.append(losses[0])
            grads = [p.grad for p in self.params if p.grad is not None]
            norm = (torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
                    if grads else torch.zeros(()))
            if not torch.isfinite(norm):
                raise NonFiniteLossError(f"non-finite MAML meta-gradient at step {step} (norm {float(norm)})")
        except BaseException:
            self._clear_grads(meta)
            raise
        if self.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.params, self.grad_clip)
        self.optimizer.step()

        out = torch.stack(outer_tds).apply(lambda x: x.float().mean(0), batch_size=[])
        out["loss"] = torch.stack(totals).mean()
        if inner_before:
            out["inner_loss_before"] = torch.stack(inner_before).mean()
        if self.track_adaptation:
            out["inner_loss_after"] = torch.stack(inner_after).mean()
            out["query_loss_before"] = torch.stack(query_before).mean()
        out["meta_grad_norm"] = norm.detach()
        out["num_tasks"] = torch.tensor(float(K))
        out["dropped_queries"] = torch.tensor(float(dropped))
        return out
