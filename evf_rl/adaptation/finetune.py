"""SAVP-F: adapt a trained world model to one object by finetuning on its support videos.

Dimension legend: ``M`` support clips, ``T`` clip length, ``C, H, W`` image, ``A`` action dim.

The paper's SAVP-F baseline is "SAVP finetuned with 5 videos in the support set with learning rate
5e-4 for 50 steps": at test time the M support clips of a novel object are the only data, so they
are used as *query* clips of the same set-level ELBO the model was trained with
(:class:`~evf_rl.objectives.SetELBOLoss`). For SAVP (``context_dim=0``) the loss has no context
term; for EVF the same clips also form every item's support set, so E_φ and g_θ are finetuned
together (the context term then uses ``|D| = M``).

Deviations from the authors' released ``finetune_evaluate.py``, on purpose:

- a **fresh Adam** per adaptation (the authors restored the Adam slot variables of the checkpoint);
- the adapted model is a **deep copy**: the input model is never modified;
- the batch is the M distinct support clips (the authors drew batches of 8 from a shuffled,
  repeated 5-video set, so batches had duplicates), or a random subset of ``batch_size`` of them;
- full β (no warm-up), as the authors' restored global step gave.

Reference: EVF paper §Experiments (baselines: "SAVP-F ... finetuned with 5 videos in the support
set with learning rate 5e-4 for 50 steps").
"""

from __future__ import annotations

import contextlib
import copy
import logging
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from tqdm.auto import tqdm

from evf_rl.objectives import SetELBOLoss, check_finite, total_loss

__all__ = ["finetune", "support_as_queries"]

log = logging.getLogger(__name__)


def _support_arrays(support: Any, world_model: torch.nn.Module, pixels_key: NestedKey, action_key: NestedKey,
                    who: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The support set's pixels ``[M, T, C, H, W]`` and actions ``[M, T, A]``, checked against the model."""
    if not isinstance(support, TensorDictBase):
        raise TypeError(f"{who}: support must be a TensorDict of batch size [M], got {type(support).__name__}")
    if support.batch_dims != 1:
        raise ValueError(
            f"{who}: support must be one object's support set, a TensorDict of batch size [M] "
            f"(e.g. batch['support'][i]), got batch size {list(support.batch_size)}"
        )
    M = support.batch_size[0]
    if M < 1:
        raise ValueError(f"{who}: the support set is empty (batch size [0]); need at least one clip")
    keys = support.keys(include_nested=True)
    if pixels_key not in keys:
        raise ValueError(f"{who}: support has no {pixels_key!r} (expected [M, T, C, H, W] uint8 or float); "
                         f"keys: {sorted(map(str, keys))}")
    if action_key not in keys:
        raise ValueError(
            f"{who}: support has no {action_key!r}: gradient-based adaptation (SAVP-F finetuning, the MAML "
            f"inner loop) trains on the support clips as query clips and needs their actions [M, T, A]; build "
            f"the EpisodicDataset with with_actions=True"
        )
    pixels, action = support.get(pixels_key), support.get(action_key)
    C = getattr(world_model, "channels", None)
    S = getattr(world_model, "image_size", None)
    A = getattr(world_model, "action_dim", None)
    shape_ok = pixels.ndim == 5 and pixels.shape[1] >= 2
    shape_ok = shape_ok and (C is None or pixels.shape[2] == C) and (S is None or tuple(pixels.shape[3:]) == (S, S))
    if not shape_ok or not (pixels.dtype == torch.uint8 or pixels.is_floating_point()):
        raise ValueError(
            f"{who}: support {pixels_key!r}: expected shape [M, T>=2, {C or 'C'}, {S or 'H'}, {S or 'W'}] and dtype "
            f"uint8 or float, got shape {list(pixels.shape)} dtype {pixels.dtype}"
        )
    T = pixels.shape[1]
    action_ok = action.ndim == 3 and action.shape[1] == T and (A is None or action.shape[2] == A)
    if not (action_ok and action.is_floating_point()):
        raise ValueError(
            f"{who}: support {action_key!r}: expected shape [{M}, {T}, {A or 'A'}] float (one action per frame), "
            f"got shape {list(action.shape)} dtype {action.dtype}"
        )
    return pixels, action


def support_as_queries(
    support: TensorDictBase,
    world_model: nn.Module,
    *,
    dataset_size: float | None = None,
    pixels_key: NestedKey = "pixels",
    action_key: NestedKey = "action",
    dataset_size_key: NestedKey = "dataset_size",
    who: str = "support_as_queries",
) -> TensorDict:
    """Turn one object's support set ``[M]`` into a training batch ``[M]`` whose query clips are the support clips.

    The batch is written under the world model's own keys (``pixels_key``, ``action_key``; for a
    model with a context also ``support_pixels_key`` and, with ``support_action=True``,
    ``support_action_key``), so remapped models work. With a context every item's support set is
    the whole set of M clips (an expanded view, no copy).

    Args:
        support: TensorDict of batch size ``[M]`` with ``pixels_key`` ``[M, T, C, H, W]`` (uint8 or
            float in [0, 1]) and ``action_key`` ``[M, T, A]``, e.g. ``batch["support"][i]`` of an
            :class:`~evf_rl.data.EpisodicDataset` batch built with ``with_actions=True``.
        world_model: the model the batch is for (reads its key attributes, ``context_dim`` and, if
            present, ``channels`` / ``image_size`` / ``action_dim`` for validation).
        dataset_size: ``|D|`` written under ``dataset_size_key`` (default ``M``: the support set is
            all the data there is).
        pixels_key, action_key: keys inside ``support``.
        dataset_size_key: key of ``|D|`` in the returned batch (the loss's ``tensor_keys.dataset_size``).
        who: name used in error messages.

    Returns:
        TensorDict ``[M]`` (on ``support``'s device).

    Raises:
        TypeError: ``support`` is not a TensorDict.
        ValueError: wrong batch size, missing ``action_key`` (gradient-based adaptation needs the
            support actions), or shapes/dtypes that do not match the model.

    Examples:
        >>> from evf_rl.modules import make_world_model
        >>> wm = make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2)
        >>> support = TensorDict({"pixels": torch.zeros(2, 3, 3, 16, 16, dtype=torch.uint8),
        ...                       "action": torch.zeros(2, 3, 4)}, batch_size=[2])
        >>> td = support_as_queries(support, wm)
        >>> td["query", "pixels"].shape, td["dataset_size"].tolist()
        (torch.Size([2, 3, 3, 16, 16]), [2.0, 2.0])

    Reference: EVF §Experiments (SAVP-F finetunes on the support videos).
    """
    pixels, action = _support_arrays(support, world_model, pixels_key, action_key, who)
    M = support.batch_size[0]
    size = float(M if dataset_size is None else dataset_size)
    if not size > 0:
        raise ValueError(f"{who}: dataset_size must be > 0, got {dataset_size}")

    td = TensorDict(batch_size=[M], device=support.device)
    td.set(getattr(world_model, "pixels_key", ("query", "pixels")), pixels)
    td.set(getattr(world_model, "action_key", ("query", "action")), action)
    td.set(dataset_size_key, torch.full((M,), size, dtype=torch.float32, device=pixels.device))
    if getattr(world_model, "context_dim", 0) > 0:  # every item's support set is the whole set: [M, M, T, ...]
        key = getattr(world_model, "support_pixels_key", ("support", "pixels"))
        td.set(key, pixels[None].expand(M, *pixels.shape))
        if getattr(world_model, "support_action", False):
            key = getattr(world_model, "support_action_key", ("support", "action"))
            td.set(key, action[None].expand(M, *action.shape))
    return td


def _seeded_global_rng(generator: torch.Generator | None, device: torch.device):
    """Fork the global torch RNG(s) of ``device`` and seed them from ``generator`` (no-op without one).

    The world model draws its z's (and c) with the global RNG; forking makes :func:`finetune`
    reproducible under ``generator`` without perturbing the caller's RNG state.
    """
    if generator is None:
        return contextlib.nullcontext()
    seed = int(torch.randint(0, 2**62, (1,), generator=generator, device=generator.device))
    stack = contextlib.ExitStack()
    cuda = device.type == "cuda"
    index = (device.index if device.index is not None else torch.cuda.current_device()) if cuda else None
    stack.enter_context(torch.random.fork_rng(devices=[index] if cuda else []))
    torch.random.default_generator.manual_seed(seed)
    if cuda:
        with torch.cuda.device(index):
            torch.cuda.manual_seed(seed)
    return stack


def _adam_steps(loss_fn: torch.nn.Module, batch: TensorDictBase, params: list[torch.nn.Parameter], *, steps: int,
                lr: float, batch_size: int | None, generator: torch.Generator | None, device: torch.device,
                progress: bool) -> None:
    """``steps`` checked Adam steps on ``batch`` (or seeded random ``batch_size`` subsets of it)."""
    M = batch.batch_size[0]
    optimizer = torch.optim.Adam(params, lr=lr)
    with _seeded_global_rng(generator, device):
        bar = tqdm(range(steps), disable=not progress, desc="finetune", dynamic_ncols=True, leave=False)
        for step in bar:
            td = batch
            if batch_size is not None and int(batch_size) < M:
                gen_device = generator.device if generator is not None else torch.device("cpu")
                idx = torch.randperm(M, generator=generator, device=gen_device)[: int(batch_size)]
                td = batch[idx.to(device)]
            loss_td = loss_fn(td)
            total = check_finite(loss_td, total_loss(loss_td), f"finetune: non-finite loss at step {step}",
                                 hint=" (lower lr)")
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            if progress:
                bar.set_postfix(loss=f"{total.item():.4f}")
            if step == 0 or step == steps - 1:
                log.debug("finetune step %d/%d: loss %.5f", step + 1, steps, total.item())
        bar.close()


def finetune(
    model: nn.Module,
    support: TensorDictBase,
    *,
    steps: int = 50,
    lr: float = 5e-4,
    batch_size: int | None = None,
    beta: float | None = None,
    generator: torch.Generator | None = None,
    progress: bool = False,
    loss_kwargs: dict[str, Any] | None = None,
    pixels_key: NestedKey = "pixels",
    action_key: NestedKey = "action",
) -> nn.Module:
    """SAVP-F: a copy of ``model`` finetuned on one object's support clips with the set-level ELBO.

    The model is deep-copied (``model`` is left untouched), a fresh Adam is built over the copy's
    trainable parameters, and ``steps`` Adam steps minimise the summed ``loss_*`` terms of a fresh
    :class:`~evf_rl.objectives.SetELBOLoss` on the support clips used as query clips (see
    :func:`support_as_queries`). For SAVP (``context_dim=0``) there is no context term. For EVF the
    support set also drives the context, and encoder and generator are finetuned together (the
    context KL uses ``|D| = M``).

    The copy is optimised and returned in eval mode: in this library train and eval mode differ only
    in the generator's scheduled sampling, which a trained model has annealed away (the authors
    restored the global step, so their finetuning fed no ground truth beyond the context frames
    either). β is the loss's full weight (no warm-up).

    Args:
        model: a trained :class:`~evf_rl.modules.EVFWorldModel` (SAVP or EVF).
        support: one object's support set, TensorDict ``[M]`` with ``pixels_key`` uint8
            ``[M, T, 3, H, W]`` and ``action_key`` ``[M, T, A]`` (e.g. ``batch["support"][i]`` of an
            :class:`~evf_rl.data.EpisodicDataset` batch with ``with_actions=True``). Moved to the
            model's device.
        steps: Adam steps (paper: 50).
        lr: Adam learning rate (paper: 5e-4).
        batch_size: clips per step; ``None`` uses all M every step, otherwise a random subset of
            ``batch_size`` distinct clips is drawn per step.
        beta: z-KL weight of the loss (``None``: :class:`SetELBOLoss`'s default, 1e-3); may not be
            given twice (here and in ``loss_kwargs``).
        generator: a ``torch.Generator`` driving the subset draws and, through a forked and seeded
            global RNG, the model's z/c samples: same generator state, same adapted weights. Without
            it the global RNG is used (and advanced).
        progress: show a tqdm bar.
        loss_kwargs: other :class:`SetELBOLoss` arguments (``gamma``, ``reconstruction``, ...).
        pixels_key, action_key: keys inside ``support``.

    Returns:
        The adapted copy, in eval mode, with no gradients stored.

    Raises:
        ValueError: bad ``support`` (see :func:`support_as_queries`: missing actions, wrong shapes),
            ``steps < 0``, ``lr <= 0``, ``batch_size`` not in ``[1, M]``, ``beta`` given twice.
        evf_rl.training.NonFiniteLossError: the loss became NaN/inf (names the step).

    Examples:
        >>> from evf_rl.modules import make_world_model
        >>> wm = make_world_model("savp", action_dim=4, image_size=16, ngf=4, nef=4, z_dim=2)
        >>> support = TensorDict({"pixels": torch.randint(0, 256, (2, 3, 3, 16, 16), dtype=torch.uint8),
        ...                       "action": torch.rand(2, 3, 4)}, batch_size=[2])
        >>> adapted = finetune(wm, support, steps=2, generator=torch.Generator().manual_seed(0))
        >>> adapted is wm, adapted.training
        (False, False)

    Reference: EVF §Experiments (SAVP-F: 5 support videos, lr 5e-4, 50 steps).
    """

    steps = int(steps)
    if steps < 0:
        raise ValueError(f"finetune: steps must be >= 0, got {steps}")
    if not lr > 0:
        raise ValueError(f"finetune: lr must be > 0, got {lr}")
    kwargs = dict(loss_kwargs or {})
    if beta is not None:
        if "beta" in kwargs:
            raise ValueError("finetune: beta given both as an argument and in loss_kwargs")
        kwargs["beta"] = beta

    adapted = copy.deepcopy(model)
    adapted.eval()
    params = [p for p in adapted.parameters() if p.requires_grad]
    loss_fn = SetELBOLoss(adapted, **kwargs)
    device = params[0].device if params else torch.device("cpu")
    batch = support_as_queries(support, adapted, pixels_key=pixels_key, action_key=action_key,
                               dataset_size_key=loss_fn.tensor_keys.dataset_size, who="finetune").to(device)
    M = batch.batch_size[0]
    if batch_size is not None and not 1 <= int(batch_size) <= M:
        raise ValueError(f"finetune: batch_size must be in [1, {M}] (the support set has M={M} clips) or None, "
                         f"got {batch_size}")
    if not params or steps == 0:
        return adapted

    _adam_steps(loss_fn, batch, params, steps=steps, lr=lr, batch_size=batch_size, generator=generator,
                device=device, progress=progress)
    for p in params:
        p.grad = None
    return adapted.eval()
