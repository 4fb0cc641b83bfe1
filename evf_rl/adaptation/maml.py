"""SAVP-MAML: model-agnostic meta-learning of the world model over objects (tasks).

Dimension legend: ``B`` batch, ``K`` tasks (objects) per batch, ``M`` support clips, ``T`` time.

One meta-step on an :class:`~evf_rl.data.EpisodicDataset` batch drawn with ``objects_per_batch=K``
and ``with_actions=True`` (items grouped by ``"object_id"``): for each task k,

1. **inner loop**: ``θ'_k = θ - α ∇_θ L(θ; S_k)``, ``inner_steps`` plain SGD steps on the task's
   support clips S_k (the support set of its first item, used as training clips, see
   :func:`~evf_rl.adaptation.support_as_queries`) with the set-level ELBO;
2. **outer loss**: ``L(θ'_k; Q_k)``, the ELBO on the task's query items evaluated with the adapted
   weights (the items keep their own support sets, which drive an EVF model's context);

then the meta-gradient ``(1/K) Σ_k ∇_θ L(θ'_k; Q_k)`` is applied to the meta-parameters θ by the
optimiser (Adam in the training loop). ``first_order=False`` differentiates through the inner SGD
steps (``create_graph=True``; the adapted weights are swapped into the model with
``TensorDict.from_module`` / ``to_module``); ``first_order=True`` (FOMAML) uses the outer gradient at
the adapted weights, ``∇_{θ'} L(θ'_k; Q_k)``, as the meta-gradient.

Note on the paper's baseline: the reference code's "MAML" (``train_evf.py``, ``evaluate_reptile.py``)
is first-order **Reptile** (θ ← θ + ε (mean_k θ'_k - θ), with ε = 1 by default: plain multi-task
training), and no second-order MAML exists there (notes/reference-code.md §3). This module
implements MAML proper, with a first-order option. At test time the meta-trained model is adapted
like SAVP-F, with :func:`~evf_rl.adaptation.finetune` (paper: 5 videos, 50 Adam steps, lr 5e-4).

Reference: EVF paper §Experiments (SAVP-MAML baseline); Finn et al. 2017, "Model-Agnostic
Meta-Learning" (Alg. 1, first-order approximation §5.2); notes/reference-code.md §3.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from evf_rl.adaptation.finetune import _total_loss, support_as_queries

__all__ = ["MAMLUpdate", "adapt_parameters", "task_indices", "trainable_parameters"]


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
    inner_steps: int = 1,
    inner_lr: float = 5e-4,
    create_graph: bool = False,
    dataset_size: float | None = None,
) -> tuple[TensorDictBase, list[torch.Tensor]]:
    """The MAML inner loop: ``inner_steps`` SGD steps of ``loss_fn`` on one task's support clips.

    The model (``loss_fn.world_model``) is not modified: the adapted weights are returned as a
    TensorDict to be swapped in with ``with fast.to_module(loss_fn.world_model): ...``.

    Args:
        loss_fn: a :class:`~evf_rl.objectives.SetELBOLoss` (anything holding ``.world_model`` and
            returning ``loss_*`` terms).
        support: one task's support set ``[M]`` with ``"pixels"`` and ``"action"`` (see
            :func:`~evf_rl.adaptation.support_as_queries`).
        params: the starting weights (default: :func:`trainable_parameters` of the model, i.e. the
            meta-parameters themselves).
        inner_steps: SGD steps (0 returns ``params``).
        inner_lr: SGD step size α.
        create_graph: keep the graph of the inner gradients (second-order MAML): the result is then
            differentiable w.r.t. ``params`` through the updates. Without it each step's gradient is
            a constant, so ``d fast / d params`` is the identity (first-order MAML).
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
        >>> fast, losses = adapt_parameters(loss, support, inner_steps=2, inner_lr=1e-2)
        >>> len(losses)
        2

    Reference: Finn et al. 2017, Alg. 1 (inner update).
    """
    from evf_rl.training import NonFiniteLossError

    if int(inner_steps) < 0:
        raise ValueError(f"inner_steps must be >= 0, got {inner_steps}")
    model = _loss_world_model(loss_fn)
    fast = trainable_parameters(model) if params is None else params
    keys = list(fast.keys(include_nested=True, leaves_only=True))
    device = fast.get(keys[0]).device if keys else None
    batch = support_as_queries(support, model, dataset_size=dataset_size,
                               dataset_size_key=_dataset_size_key(loss_fn), who="MAML inner loop")
    if device is not None:
        batch = batch.to(device)
    losses: list[torch.Tensor] = []
    with _cudnn_guard(create_graph, fast):
        for s in range(int(inner_steps)):
            with fast.to_module(model):
                total = _total_loss(loss_fn(batch))
            if not torch.isfinite(total):
                raise NonFiniteLossError(f"non-finite MAML inner loss at inner step {s}: {total.item()}")
            losses.append(total.detach())
            leaves = [fast.get(k) for k in keys]
            grads = torch.autograd.grad(total, leaves, create_graph=create_graph, allow_unused=True)
            fast = TensorDict(
                {k: p if g is None else p - inner_lr * g for k, p, g in zip(keys, leaves, grads)}, batch_size=[]
            )
    return fast, losses


def task_indices(object_id: torch.Tensor) -> list[torch.Tensor]:
    """Group batch items by task: one index tensor per distinct ``object_id``, in order of first appearance.

    Examples:
        >>> [t.tolist() for t in task_indices(torch.tensor([3, 3, 1, 1, 1]))]
        [[0, 1], [2, 3, 4]]
    """
    if object_id.ndim != 1:
        raise ValueError(f"object_id: expected shape [B], got {list(object_id.shape)}")
    ids = object_id.tolist()
    groups: dict[int, list[int]] = {}
    for i, oid in enumerate(ids):
        groups.setdefault(int(oid), []).append(i)
    return [torch.tensor(v, dtype=torch.long, device=object_id.device) for v in groups.values()]


class MAMLUpdate:
    """One MAML meta-step; a drop-in replacement for :class:`evf_rl.training.ELBOUpdate`.

    ``update(batch, step)`` splits the batch into tasks by ``object_id_key``, adapts the model on
    each task's support clips (:func:`adapt_parameters`), evaluates the set-level ELBO of the task's
    query items with the adapted weights, averages the meta-gradients over tasks (each task counts
    equally, whatever its number of items), optionally clips their global norm, and calls
    ``optimizer.step()``. See the module docstring for the maths and how this differs from the
    authors' Reptile.

    The training loop (:func:`evf_rl.training.train`) builds it as
    ``make_update(loss_fn, optimizer, grad_clip=...)``, e.g.
    ``make_update=functools.partial(MAMLUpdate, inner_steps=1, inner_lr=5e-4, first_order=False)``;
    its dataset must be built with ``with_actions=True`` and ``objects_per_batch=K``.

    Args:
        loss_fn: a :class:`~evf_rl.objectives.SetELBOLoss` over the world model (``loss_fn.world_model``).
        optimizer: the outer optimiser over the meta-parameters.
        grad_clip: global norm clip of the meta-gradient (None disables).
        inner_steps: SGD steps on the support clips per task (0: multi-task training, no adaptation).
        inner_lr: inner SGD step size α.
        first_order: FOMAML (True) or second-order MAML through the inner steps (False).
        track_adaptation: also compute, without gradients, ``inner_loss_after`` (support loss at the
            adapted weights) and ``query_loss_before`` (query loss at the meta-weights): about one
            extra forward pass per task and two per task with ``inner_steps=0``.
        object_id_key: key grouping the items into tasks.

    Returns (of ``__call__``):
        A detached TensorDict: the outer ``loss_*`` terms and diagnostics of the loss averaged over
        tasks, ``"loss"`` (the summed outer objective, averaged over tasks), ``"inner_loss_before"``
        (support loss at the meta-weights), ``"meta_grad_norm"`` (before clipping), ``"num_tasks"``,
        and with ``track_adaptation`` ``"inner_loss_after"`` and ``"query_loss_before"``.

    Raises:
        NonFiniteLossError: an inner or outer loss or the meta-gradient is NaN/inf; raised before
            ``optimizer.step()`` (the gradients are cleared, no parameter is touched).
        ValueError: the batch has no ``object_id_key`` or no support actions.

    Examples:
        >>> from evf_rl.modules import make_world_model
        >>> from evf_rl.objectives import SetELBOLoss
        >>> wm = make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2)
        >>> loss = SetELBOLoss(wm)
        >>> update = MAMLUpdate(loss, torch.optim.Adam(wm.parameters(), 1e-3), first_order=False)
        >>> batch = TensorDict({"object_id": torch.tensor([0, 0, 1, 1]), "dataset_size": torch.full((4,), 3.0),
        ...     "query": {"pixels": torch.rand(4, 3, 3, 16, 16), "action": torch.rand(4, 3, 4)},
        ...     "support": {"pixels": torch.rand(4, 2, 3, 3, 16, 16), "action": torch.rand(4, 2, 3, 4)}}, [4])
        >>> out = update(batch, step=0)
        >>> int(out["num_tasks"]), bool(torch.isfinite(out["loss"]))
        (2, True)

    Reference: EVF §Experiments (SAVP-MAML); Finn et al. 2017, Alg. 1 and §5.2 (first order).
    """

    def __init__(
        self,
        loss_fn: nn.Module,
        optimizer: torch.optim.Optimizer,
        *,
        grad_clip: float | None = None,
        inner_steps: int = 1,
        inner_lr: float = 5e-4,
        first_order: bool = True,
        track_adaptation: bool = False,
        object_id_key: NestedKey = "object_id",
    ) -> None:
        if int(inner_steps) < 0:
            raise ValueError(f"inner_steps must be >= 0, got {inner_steps}")
        if not inner_lr > 0:
            raise ValueError(f"inner_lr must be > 0, got {inner_lr}")
        self.loss_fn = loss_fn
        self.world_model = _loss_world_model(loss_fn)
        self.optimizer = optimizer
        self.grad_clip = grad_clip
        self.inner_steps = int(inner_steps)
        self.inner_lr = float(inner_lr)
        self.first_order = bool(first_order)
        self.track_adaptation = bool(track_adaptation)
        self.object_id_key = object_id_key
        self.params = [p for g in optimizer.param_groups for p in g["params"]]

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(inner_steps={self.inner_steps}, inner_lr={self.inner_lr}, "
                f"first_order={self.first_order}, grad_clip={self.grad_clip})")

    def _task_support(self, batch: TensorDictBase, first: int) -> tuple[TensorDict, float | None]:
        model = self.world_model
        pix_key = getattr(model, "support_pixels_key", ("support", "pixels"))
        act_key = getattr(model, "support_action_key", ("support", "action"))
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
        from evf_rl.training import NonFiniteLossError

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
        try:
            for idx in tasks:
                support, size = self._task_support(batch, int(idx[0]))
                query = batch[idx]
                fast, losses = adapt_parameters(
                    self.loss_fn, support, params=params, inner_steps=self.inner_steps, inner_lr=self.inner_lr,
                    create_graph=create_graph, dataset_size=size,
                )
                with _cudnn_guard(create_graph, fast), fast.to_module(self.world_model):
                    loss_td = self.loss_fn(query)
                    total = _total_loss(loss_td)
                    if not torch.isfinite(total):
                        bad = {k: float(v.detach()) for k, v in loss_td.items() if k.startswith("loss_")}
                        raise NonFiniteLossError(f"non-finite MAML outer loss at step {step}: {bad}")
                    # First order: fast = params - Σ α·const, so this backward is ∇_θ' L at the adapted weights.
                    (total / K).backward()
                    if self.track_adaptation:
                        with torch.no_grad():
                            inner_after.append(_total_loss(self.loss_fn(
                                support_as_queries(support, self.world_model, dataset_size=size,
                                                   dataset_size_key=_dataset_size_key(self.loss_fn)).to(query.device)
                            )))
                if self.track_adaptation:
                    with torch.no_grad():
                        query_before.append(_total_loss(self.loss_fn(query)))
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
        return out
