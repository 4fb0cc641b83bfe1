"""One optimisation step of the set-level ELBO (:class:`ELBOUpdate`): loss, finite check, backward,
clip, Adam; micro-batches, torchrun's ranks and bf16 autocast included.

Under torchrun the loss module (which owns the model) is wrapped in
:class:`torch.nn.parallel.DistributedDataParallel`, which averages the gradients over the ranks during
backward (gloo on CPU, NCCL on GPUs); the model itself is never wrapped, so checkpoints keep its own
parameter names (no ``module.`` prefix).

With ``compile=True`` the graphs that a step repeats are compiled in place
(:func:`compile_world_model`): the generator step, which the rollout calls once per predicted frame,
and the frame encoder. Compiling the whole unrolled rollout (or the loss around it) instead hands
inductor one graph of ``T - 1`` copies of the step, which on a 2-core CPU had not compiled after
9 minutes; the loss's own arithmetic and the clipped Adam update are about 1 % of a step at the
``cpu`` preset (4 ms of clip + Adam over 0.33 M parameters in 121 tensors), so they stay eager.
``nn.Module.compile`` keeps the module and its parameter names (no ``_orig_mod.`` prefix), so a
compiled run's checkpoints load in an eager process and resume as an eager run would. On CUDA the
parts run under CUDA graphs (mode ``"reduce-overhead"``: the shapes of a training step are static)
and each update starts a new CUDA-graph step (``torch.compiler.cudagraph_mark_step_begin``).
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import nn

from evf_rl.objectives.checked import check_finite, total_loss

__all__ = ["COMPILED_PARTS", "ELBOUpdate", "compile_world_model"]

COMPILED_PARTS = ("predictor", "frame_encoder")
"""The world-model attributes :func:`compile_world_model` compiles: the graphs a training step repeats
(the generator step, ``T - 1`` times per clip) or that are small and stable (the frame encoder)."""


def compile_world_model(world_model: nn.Module, *, mode: str | None = None) -> list[str]:
    """Compile, in place, the parts of a world model that a training step repeats (:data:`COMPILED_PARTS`).

    Each part is compiled with ``nn.Module.compile`` (static shapes): the module object, its
    parameters and their names stay as they are, so ``state_dict`` and checkpoints are those of the
    eager model, and copies (a weight average) compile their own. The generator step is the
    predictor's ``forward``, which its ``rollout`` calls once per frame; a new batch size or train /
    eval mode compiles once more.

    Args:
        world_model: an :class:`~evf_rl.modules.EVFWorldModel` (or any module with such attributes).
        mode: ``torch.compile``'s mode; ``"reduce-overhead"`` adds CUDA graphs (CUDA only).

    Returns:
        The names of the compiled parts.

    Raises:
        ValueError: the model has none of the parts.
    """
    parts = [name for name in COMPILED_PARTS if isinstance(getattr(world_model, name, None), nn.Module)]
    if not parts:
        raise ValueError(f"compile_world_model: {type(world_model).__name__} has none of {list(COMPILED_PARTS)}")
    for name in parts:
        getattr(world_model, name).compile(mode=mode, dynamic=False)
    return parts


class ELBOUpdate:
    """One optimisation step of the set-level ELBO: loss → finite check → backward → clip → Adam.

    The training loop calls ``update(batch, step)``; other update rules (e.g.
    :class:`evf_rl.adaptation.MAMLUpdate`) implement the same call so they share the loop, its
    checkpoints, logs and resume logic.

    Args:
        loss_fn: a :class:`~evf_rl.objectives.SetELBOLoss` (anything with ``set_step`` and returning
            ``loss_*`` terms).
        optimizer: the optimiser over the model's parameters.
        grad_clip: global gradient-norm clip (None disables).
        micro_batches: equal chunks of this rank's share of the batch, back-propagated one after the
            other (gradients summed, scaled by ``1 / micro_batches``), then one optimiser step.
        world_size, rank: torchrun's (the default process group must be initialised when
            ``world_size > 1``): the global batch is split into ``world_size x micro_batches`` chunks,
            this rank takes its own, and ``DistributedDataParallel`` averages the gradients.
        seed: with chunks, chunk ``c``'s latent noise is seeded by ``(seed, step, c)``, so ``N`` ranks
            equal one process with ``micro_batches=N``.
        autocast_dtype: run the loss under ``torch.autocast`` with this dtype (None: fp32).
        compile: compile the world model's repeated graphs in place (:func:`compile_world_model`; CUDA
            graphs on CUDA); needs ``loss_fn.world_model``.

    Returns (of ``__call__``):
        The detached loss TensorDict plus ``"loss"``, the summed objective.

    Raises:
        NonFiniteLossError: before any parameter is touched.
        ValueError: ``compile`` with a loss that has no ``world_model``.
    """

    def __init__(self, loss_fn: torch.nn.Module, optimizer: torch.optim.Optimizer, *,
                 grad_clip: float | None = None, micro_batches: int = 1, world_size: int = 1, rank: int = 0,
                 seed: int = 0, autocast_dtype: torch.dtype | None = None, compile: bool = False) -> None:
        if micro_batches < 1 or world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"ELBOUpdate: need micro_batches >= 1 and 0 <= rank < world_size, got "
                             f"{micro_batches}, rank {rank} of {world_size}")
        self.loss_fn = loss_fn
        self.optimizer = optimizer
        self.grad_clip = grad_clip
        self.params = [p for g in optimizer.param_groups for p in g["params"]]
        self.micro_batches, self.world_size, self.rank, self.seed = micro_batches, world_size, rank, seed
        self.autocast_dtype = autocast_dtype
        self.cuda_graphs = False
        if compile:
            world_model = getattr(loss_fn, "world_model", None)
            if not isinstance(world_model, nn.Module):
                raise ValueError(f"ELBOUpdate(compile=True): {type(loss_fn).__name__} has no world_model to compile")
            self.cuda_graphs = self.params[0].device.type == "cuda"
            compile_world_model(world_model, mode="reduce-overhead" if self.cuda_graphs else None)
        self.forward_fn: torch.nn.Module = loss_fn
        if world_size > 1:
            device = self.params[0].device
            # every parameter of the world models gets a gradient each step: no search for unused ones.
            # broadcast_buffers=False: each rank keeps its own buffers (the loss's step counter is set alike)
            self.forward_fn = torch.nn.parallel.DistributedDataParallel(
                loss_fn, device_ids=[device] if device.type == "cuda" else None, broadcast_buffers=False)

    def _loss(self, batch: TensorDictBase) -> TensorDictBase:
        if self.autocast_dtype is None:
            return self.forward_fn(batch)
        device = batch.device if batch.device is not None else next(iter(self.params)).device
        with torch.autocast(device_type=torch.device(device).type, dtype=self.autocast_dtype):
            out = self.forward_fn(batch)
        return out.apply(lambda x: x.float() if x.is_floating_point() else x)

    def __call__(self, batch: TensorDictBase, step: int) -> TensorDictBase:
        self.loss_fn.set_step(step)
        if self.cuda_graphs:  # the last step's graph outputs may be overwritten from here on
            torch.compiler.cudagraph_mark_step_begin()
        if self.micro_batches == 1 and self.world_size == 1:  # the plain step (the global torch RNG stream)
            loss_td = self._loss(batch)
            total = self._checked_total(loss_td, step)
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            return self._step(loss_td, total)
        # the global batch in world_size x micro_batches equal chunks; this rank takes its own
        chunks = self.world_size * self.micro_batches
        B = batch.batch_size[0]
        if B % chunks:
            raise ValueError(f"batch_size {B} must be divisible by world_size x grad_accumulation = {chunks}")
        size = B // chunks
        self.optimizer.zero_grad(set_to_none=True)
        parts = []
        for j in range(self.micro_batches):
            c = self.rank * self.micro_batches + j
            torch.manual_seed(int(np.random.SeedSequence([self.seed, step, c]).generate_state(1)[0]))
            last = j == self.micro_batches - 1
            # DDP averages the summed gradients over the ranks in the last micro-batch's backward
            with contextlib.nullcontext() if last or self.world_size == 1 else self.forward_fn.no_sync():
                loss_td = self._loss(batch[c * size:(c + 1) * size])
                total = self._checked_total(loss_td, step)
                (total / self.micro_batches).backward()
            out = loss_td.detach()
            out["loss"] = total.detach()
            parts.append(out)
        mean = parts[0].clone()
        for key in mean.keys(True, True):
            if mean.get(key).is_floating_point():
                mean.set(key, torch.stack([part.get(key) for part in parts]).mean(0))
        if self.world_size > 1:  # the logged terms: the mean over the ranks
            mean = mean.apply(lambda x: _all_mean(x) if x.is_floating_point() else x)
        return self._step(mean, None)

    def _checked_total(self, loss_td: TensorDictBase, step: int) -> torch.Tensor:
        total = total_loss(loss_td)
        finite = bool(torch.isfinite(total))
        if self.world_size > 1:  # every rank stops together (else the others would wait forever)
            import torch.distributed as dist

            flag = torch.tensor([0.0 if finite else 1.0], device=total.device)
            dist.all_reduce(flag)
            finite = bool(flag.item() == 0)
        return check_finite(loss_td, total, f"non-finite loss at step {step}", finite=finite)

    def _step(self, loss_td: TensorDictBase, total: torch.Tensor | None) -> TensorDictBase:
        if self.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.params, self.grad_clip)
        self.optimizer.step()
        out = loss_td.detach()
        if total is not None:
            out["loss"] = total.detach()
        return out


def _all_mean(x: torch.Tensor) -> torch.Tensor:
    import torch.distributed as dist

    x = x.clone()
    dist.all_reduce(x)
    return x / dist.get_world_size()
