"""The cross-entropy method over action sequences as pure tensor functions: :func:`cem_optimize`
(CEM and the iCEM options) and its :func:`colored_noise`.

Dimension legend: ``B`` batch of start states, ``N`` candidates, ``K`` elites, ``T`` horizon, ``A``
action dims.

Reference: EVF paper §Real World Pushing (200 candidates refit to the best 10); iCEM: Pinneri et al.,
"Sample-efficient Cross-Entropy Method for Real-time Planning" (CoRL 2020).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

__all__ = ["CEMResult", "cem_optimize", "colored_noise"]

logger = logging.getLogger(__name__)


def colored_noise(
    shape: Sequence[int],
    *,
    beta: float,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Gaussian noise whose power spectrum falls as ``1 / f**beta`` along the last dimension.

    ``beta = 0`` is white noise; ``beta = 2`` is the red (Brownian-like) noise iCEM uses for smooth
    action sequences. Each entry has exactly unit variance (the spectrum construction of Timmer & König, as in
    the ``colorednoise`` package used by iCEM), so the noise can be scaled by a per-step std.

    Args:
        shape: output shape; the last dimension is time (``T``).
        beta: spectral exponent, ``>= 0``.
        generator: optional random generator (CPU noise is drawn on the generator's device).
        device: device of the returned tensor.
        dtype: dtype of the returned tensor.

    Returns:
        A tensor of ``shape``.

    Examples:
        >>> x = colored_noise((4096, 8), beta=2.0, generator=torch.Generator().manual_seed(0))
        >>> x.shape, round(x.var().item(), 1)
        (torch.Size([4096, 8]), 1.0)

    Reference: iCEM §3 (colored noise); Timmer & König (1995).
    """
    shape = tuple(shape)
    gen_device = generator.device if generator is not None else device
    n = shape[-1]
    if beta == 0.0 or n < 2:
        out = torch.randn(shape, generator=generator, device=gen_device, dtype=torch.float32)
        return out.to(device=device, dtype=dtype)
    freqs = torch.fft.rfftfreq(n, dtype=torch.float64)
    freqs[0] = 1.0 / n  # low-frequency cut-off at 1/T keeps the DC term finite
    scale = freqs ** (-beta / 2.0)
    # exact std of each output entry: DC (and Nyquist, n even) real with variance 2 s², others 4 s²
    weight = torch.full_like(scale, 4.0)
    weight[0] = 2.0
    if n % 2 == 0:
        weight[-1] = 2.0
    sigma = torch.sqrt((weight * scale**2).sum()) / n
    spec_shape = (*shape[:-1], freqs.numel())
    real = torch.randn(spec_shape, generator=generator, device=gen_device, dtype=torch.float64)
    imag = torch.randn(spec_shape, generator=generator, device=gen_device, dtype=torch.float64)
    scale = scale.to(real.device)
    real = real * scale
    imag = imag * scale
    # A real signal has real DC (and, for even T, real Nyquist) coefficients.
    imag[..., 0] = 0.0
    real[..., 0] *= math.sqrt(2.0)
    if n % 2 == 0:
        imag[..., -1] = 0.0
        real[..., -1] *= math.sqrt(2.0)
    out = torch.fft.irfft(torch.complex(real, imag), n=n, dim=-1) / sigma.to(real.device)
    return out.to(device=device, dtype=dtype)


@dataclass
class CEMResult:
    """Outcome of :func:`cem_optimize`.

    Attributes:
        mean: final sampling mean (the plan), ``[*B, T, *A]``, inside the bounds.
        std: final sampling std, ``[*B, T, *A]``.
        best_action: the best sampled sequence over all iterations, ``[*B, T, *A]``.
        best_return: its return, ``[*B]``.
        elite_return: mean return of the last iteration's elites, ``[*B]``.
    """

    mean: torch.Tensor
    std: torch.Tensor
    best_action: torch.Tensor
    best_return: torch.Tensor
    elite_return: torch.Tensor


def _check_cem(num_candidates: int, top_k: int, keep_elites: int) -> None:
    if top_k < 2:
        raise ValueError(f"cem_optimize needs top_k >= 2 elites to refit a std, got top_k={top_k}.")
    if num_candidates < top_k:
        raise ValueError(f"num_candidates ({num_candidates}) must be >= top_k ({top_k}).")
    if not 0 <= keep_elites < num_candidates:
        raise ValueError(f"keep_elites must be in [0, num_candidates), got {keep_elites}.")
    if keep_elites > top_k:
        raise ValueError(f"keep_elites ({keep_elites}) must be <= top_k ({top_k}).")


def _scored(objective: Callable[[torch.Tensor], torch.Tensor], actions: torch.Tensor, shape: tuple[int, ...],
            dtype: torch.dtype) -> torch.Tensor:
    """``objective(actions)``, checked to be ``shape``; a NaN (a diverging model) scores ``-inf``."""
    returns = objective(actions)
    if returns.shape != shape:
        raise ValueError(f"objective must return shape {shape}, got {tuple(returns.shape)}.")
    # a NaN return (a diverging model) must never be picked as an elite
    return torch.nan_to_num(returns.to(dtype), nan=-math.inf)


def _noise(batch_shape: torch.Size, num_candidates: int, seq_shape: torch.Size, *, beta: float,
           generator: torch.Generator | Sequence[torch.Generator] | None, device: torch.device,
           dtype: torch.dtype) -> torch.Tensor:
    """Candidate noise ``[*B, N, T, *A]``, from one generator or from one per start state."""
    tail = (num_candidates, *seq_shape[1:], seq_shape[0])  # [N, *A, T]: time last for the FFT
    if generator is None or isinstance(generator, torch.Generator):
        noise = colored_noise((*batch_shape, *tail), beta=beta, generator=generator, device=device, dtype=dtype)
    else:
        generators = list(generator)
        if len(generators) != math.prod(batch_shape):
            raise ValueError(f"generator: expected one generator per start state ({math.prod(batch_shape)} for "
                             f"batch {list(batch_shape)}), got {len(generators)}.")
        rows = [colored_noise(tail, beta=beta, generator=g, device=device, dtype=dtype) for g in generators]
        noise = torch.stack(rows).reshape(*batch_shape, *tail)
    return noise.movedim(-1, len(batch_shape) + 1)  # time back before the action dims


def _elites(returns: torch.Tensor, actions: torch.Tensor, top_k: int, n_dim: int, seq_shape: torch.Size
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``top_k`` best returns ``[*B, K]`` (sorted) and their sequences ``[*B, K, T, *A]``."""
    top_ret, top_idx = returns.topk(top_k, dim=-1)
    idx = top_idx.reshape(*top_idx.shape, *([1] * len(seq_shape))).expand(*top_idx.shape, *seq_shape)
    return top_ret, actions.gather(n_dim, idx)


def cem_optimize(
    objective: Callable[[torch.Tensor], torch.Tensor],
    mean: torch.Tensor,
    std: torch.Tensor,
    *,
    num_candidates: int,
    top_k: int,
    iterations: int,
    low: torch.Tensor | float | None = None,
    high: torch.Tensor | float | None = None,
    min_std: torch.Tensor | float = 0.0,
    max_std: torch.Tensor | float | None = None,
    action_dims: int = 1,
    noise_beta: float = 0.0,
    keep_elites: int = 0,
    momentum: float = 0.0,
    include_mean: bool = False,
    generator: torch.Generator | Sequence[torch.Generator] | None = None,
) -> CEMResult:
    """Maximises ``objective`` over action sequences with the cross-entropy method.

    Each iteration samples ``num_candidates`` sequences ``mean + std * noise`` (white or colored
    noise along time), clamps them to ``[low, high]``, scores all of them with one call of
    ``objective``, and refits ``mean``/``std`` to the ``top_k`` best. With ``keep_elites > 0`` the
    best ``keep_elites`` sequences of the previous iteration replace the last samples (iCEM). With
    ``include_mean`` the last iteration scores the sampling mean itself in place of its first sample
    (iCEM), so ``best_action`` is never worse than the mean it would otherwise return.

    Args:
        objective: maps candidates ``[*B, N, T, *A]`` to returns ``[*B, N]`` (higher is better).
        mean: initial mean ``[*B, T, *A]``.
        std: initial std, broadcastable to ``mean``.
        num_candidates: ``N``.
        top_k: ``K``, number of elites (``>= 2``: the std of one elite is undefined).
        iterations: number of sample/refit rounds.
        low: lower action bound, broadcastable to ``[*A]`` (``None``: unbounded).
        high: upper action bound, broadcastable to ``[*A]`` (``None``: unbounded).
        min_std: std floor, broadcastable to ``[*A]``.
        max_std: std cap, broadcastable to ``[*A]`` (``None``: no cap).
        action_dims: number of trailing action dims in ``mean`` (``len(A)``).
        noise_beta: colored-noise exponent along time (0: white, iCEM uses 2-2.5).
        keep_elites: elites carried over between iterations (iCEM), ``< num_candidates``.
        momentum: ``mean = momentum * old + (1 - momentum) * elite_mean`` (same for std).
        include_mean: score the mean as a candidate in the last iteration (iCEM).
        generator: random generator for reproducible plans, or one generator per start state (a
            sequence of ``prod(B)`` of them, in row-major order): each start state then draws its
            noise from its own stream, so its plan does not depend on the other start states.

    Returns:
        A :class:`CEMResult`.

    Examples:
        >>> target = torch.tensor([0.3, -0.5])
        >>> f = lambda a: -((a[..., 0, :] - target) ** 2).sum(-1)
        >>> res = cem_optimize(f, torch.zeros(1, 2), torch.ones(1, 2), num_candidates=100,
        ...                    top_k=10, iterations=8, low=-1.0, high=1.0,
        ...                    generator=torch.Generator().manual_seed(0))
        >>> torch.allclose(res.mean[0], target, atol=0.05)
        True

    Reference: EVF §Real World Pushing (CEM, 200 candidates, 10 elites); iCEM §3.
    """
    _check_cem(num_candidates, top_k, keep_elites)
    seq_dims = action_dims + 1  # T and A
    batch_shape = mean.shape[: mean.ndim - seq_dims]
    seq_shape = mean.shape[mean.ndim - seq_dims :]  # (T, *A)
    n_dim = len(batch_shape)  # the candidate dim in [*B, N, T, *A]
    device, dtype = mean.device, mean.dtype

    def _clamp(x: torch.Tensor) -> torch.Tensor:
        return x if low is None and high is None else torch.clamp(x, min=low, max=high)

    def _clamp_std(s: torch.Tensor) -> torch.Tensor:
        return torch.clamp(s, min=min_std, max=max_std)

    mean, std = _clamp(mean), _clamp_std(std.expand_as(mean).clone())
    best_action, kept = mean.clone(), None
    best_return = torch.full(batch_shape, -math.inf, device=device, dtype=dtype)
    elite_return = best_return.clone()
    for it in range(iterations):
        noise = _noise(batch_shape, num_candidates, seq_shape, beta=noise_beta, generator=generator, device=device,
                       dtype=dtype)
        actions = _clamp(mean.unsqueeze(n_dim) + std.unsqueeze(n_dim) * noise)
        if kept is not None:
            actions = torch.cat([actions.narrow(n_dim, 0, num_candidates - keep_elites), kept], n_dim)
        if include_mean and it == iterations - 1:
            actions = torch.cat([mean.unsqueeze(n_dim), actions.narrow(n_dim, 1, num_candidates - 1)], n_dim)
        returns = _scored(objective, actions, (*batch_shape, num_candidates), dtype)
        top_ret, elites = _elites(returns, actions, top_k, n_dim, seq_shape)  # [*B, K], [*B, K, T, *A]
        mean = _clamp(momentum * mean + (1.0 - momentum) * elites.mean(dim=n_dim))
        std = _clamp_std(momentum * std + (1.0 - momentum) * elites.std(dim=n_dim))
        improved = top_ret[..., 0] > best_return
        best_return = torch.where(improved, top_ret[..., 0], best_return)
        best_action = torch.where(improved.reshape(*batch_shape, *([1] * seq_dims)), elites.select(n_dim, 0),
                                  best_action)
        elite_return = top_ret.mean(dim=-1)
        kept = elites.narrow(n_dim, 0, keep_elites) if keep_elites > 0 else None
        logger.debug("CEM iteration %d: best %s, elite mean %s", it, best_return, elite_return)
    return CEMResult(mean=mean, std=std, best_action=best_action, best_return=best_return, elite_return=elite_return)
