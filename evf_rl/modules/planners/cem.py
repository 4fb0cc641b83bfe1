"""Cross-entropy-method planner for visual MPC (CEM / iCEM), a drop-in for TorchRL's ``CEMPlanner``.

The CEM math (sample, score, refit) lives in :func:`cem_optimize`, a pure function over tensors;
:class:`VisualCEMPlanner` does the trajectory bookkeeping around it (warm start from the shifted
previous plan, history-free batched imagination through a model-based env, the returned action).

Dimension legend: ``B`` batch of start states (usually empty), ``N`` candidates, ``K`` elites,
``T`` planning horizon, ``A`` action dims (the env's action spec shape, usually one dim).

Reference: EVF paper §Real World Pushing ("our CEM planner samples 200 candidates and refits to the
best 10 samples"); iCEM: Pinneri et al., "Sample-efficient Cross-Entropy Method for Real-time
Planning" (CoRL 2020).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.envs.common import EnvBase
from torchrl.envs.utils import step_mdp
from torchrl.modules.planners import CEMPlanner

__all__ = ["CEMResult", "VisualCEMPlanner", "cem_optimize", "colored_noise"]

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
    generator: torch.Generator | None = None,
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
        generator: random generator for reproducible plans.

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
    if top_k < 2:
        raise ValueError(f"cem_optimize needs top_k >= 2 elites to refit a std, got top_k={top_k}.")
    if num_candidates < top_k:
        raise ValueError(f"num_candidates ({num_candidates}) must be >= top_k ({top_k}).")
    if not 0 <= keep_elites < num_candidates:
        raise ValueError(f"keep_elites must be in [0, num_candidates), got {keep_elites}.")
    if keep_elites > top_k:
        raise ValueError(f"keep_elites ({keep_elites}) must be <= top_k ({top_k}).")
    seq_dims = action_dims + 1  # T and A
    batch_shape = mean.shape[: mean.ndim - seq_dims]
    seq_shape = mean.shape[mean.ndim - seq_dims :]  # (T, *A)
    n_dim = len(batch_shape)  # the candidate dim in [*B, N, T, *A]
    device, dtype = mean.device, mean.dtype

    def _clamp(x: torch.Tensor) -> torch.Tensor:
        if low is not None or high is not None:
            x = torch.clamp(x, min=low, max=high)
        return x

    def _clamp_std(s: torch.Tensor) -> torch.Tensor:
        return torch.clamp(s, min=min_std, max=max_std)

    mean = _clamp(mean)
    std = _clamp_std(std.expand_as(mean).clone())
    best_action = mean.clone()
    best_return = torch.full(batch_shape, -math.inf, device=device, dtype=dtype)
    elite_return = best_return.clone()
    kept: torch.Tensor | None = None
    for it in range(iterations):
        # noise [*B, N, *A, T] (time last for the FFT), then time back before the action dims
        noise = colored_noise(
            (*batch_shape, num_candidates, *seq_shape[1:], seq_shape[0]),
            beta=noise_beta,
            generator=generator,
            device=device,
            dtype=dtype,
        ).movedim(-1, n_dim + 1)
        actions = _clamp(mean.unsqueeze(n_dim) + std.unsqueeze(n_dim) * noise)
        if kept is not None:
            actions = torch.cat([actions.narrow(n_dim, 0, num_candidates - keep_elites), kept], n_dim)
        if include_mean and it == iterations - 1:
            actions = torch.cat([mean.unsqueeze(n_dim), actions.narrow(n_dim, 1, num_candidates - 1)], n_dim)
        returns = objective(actions)
        if returns.shape != (*batch_shape, num_candidates):
            raise ValueError(
                f"objective must return shape {(*batch_shape, num_candidates)}, got {tuple(returns.shape)}."
            )
        # a NaN return (a diverging model) must never be picked as an elite
        returns = torch.nan_to_num(returns.to(dtype), nan=-math.inf)
        top_ret, top_idx = returns.topk(top_k, dim=-1)  # [*B, K], sorted
        idx = top_idx.reshape(*top_idx.shape, *([1] * seq_dims)).expand(*top_idx.shape, *seq_shape)
        elites = actions.gather(n_dim, idx)  # [*B, K, T, *A]
        new_mean = elites.mean(dim=n_dim)
        new_std = elites.std(dim=n_dim)
        mean = _clamp(momentum * mean + (1.0 - momentum) * new_mean)
        std = _clamp_std(momentum * std + (1.0 - momentum) * new_std)
        improved = top_ret[..., 0] > best_return
        best_return = torch.where(improved, top_ret[..., 0], best_return)
        mask = improved.reshape(*batch_shape, *([1] * seq_dims))
        best_action = torch.where(mask, elites.select(n_dim, 0), best_action)
        elite_return = top_ret.mean(dim=-1)
        kept = elites.narrow(n_dim, 0, keep_elites) if keep_elites > 0 else None
        logger.debug("CEM iteration %d: best %s, elite mean %s", it, best_return, elite_return)
    return CEMResult(mean=mean, std=std, best_action=best_action, best_return=best_return, elite_return=elite_return)


def _done_keys_ending_in_done(env: EnvBase) -> list[NestedKey]:
    keys = []
    for key in env.done_keys:
        key = unravel_key(key)
        last = key if isinstance(key, str) else key[-1]
        if last == "done":
            keys.append(unravel_key(("next", key)))
    return keys


class VisualCEMPlanner(CEMPlanner):
    """CEM (optionally iCEM) planner for learned pixel models, drop-in for TorchRL's ``CEMPlanner``.

    Differences from the stock planner (same constructor arguments, same ``planning(td)`` API):

    * all ``N`` candidates go through ``env.step`` as one batch per time step, without the rollout
      history (``env.step`` + ``step_mdp(keep_other=True)``, rewards accumulated on the fly), so memory
      does not grow with the horizon; constant keys (goal, first frame) stay expanded views;
    * everything runs under ``torch.no_grad()``;
    * warm start: the sampling mean starts from the previous plan shifted by one step (call
      :meth:`reset_plan` at every episode start; it is also reset when the batch/horizon changes);
    * the std is ``init_std`` times the half-range of the action bounds, kept in
      ``[min_std, max_std]`` (also fractions of the half-range); samples are clamped to the bounds;
    * ``action_key`` is honoured (the stock planner writes ``"action"`` whatever the key);
    * ``top_k >= 2`` is enforced; a ``seed``/``generator`` makes plans reproducible;
    * optional iCEM: colored noise (``noise_beta``), elites kept between iterations, the mean scored
      in the last iteration (``include_mean``) and the best sequence executed (``execute="best"``).

    The returned action is the first step of the final mean (``execute="mean"``, as TorchRL's CEM and
    the paper) or of the best sampled sequence (``execute="best"``, as iCEM). After each call,
    :attr:`last_plan` holds the whole mean sequence ``[*B, T, *A]``, :attr:`last_return` the mean
    imagined return of the final elites, :attr:`last_best_plan` / :attr:`last_best_return` the best
    sampled sequence, and :attr:`executed_plan` the one the returned action starts; :meth:`imagine`
    rolls a plan out with history (e.g. to make GIFs of the imagined frames).

    Args:
        env: a model-based env (``batch_size=()``, not batch-locked).
        planning_horizon: ``T``, env steps per candidate.
        optim_steps: CEM iterations per call.
        num_candidates: ``N`` (paper: 200).
        top_k: ``K`` elites (paper: 10), ``>= 2``.
        reward_key: where ``env.step`` writes the reward.
        action_key: the env's action key the planner writes.
        warm_start: start from the shifted previous plan.
        init_std: initial std, as a fraction of the action half-range.
        min_std: std floor, fraction of the half-range.
        max_std: std cap, fraction of the half-range.
        noise_beta: colored-noise exponent (0: white noise, iCEM: 2-2.5).
        keep_elites_frac: fraction of ``top_k`` elites kept between iterations (iCEM: 0.3).
        momentum: smoothing of the mean/std refit (iCEM's ``alpha``; 0 = plain CEM).
        include_mean: also score the mean in the last iteration (iCEM).
        execute: ``"mean"`` (CEM) or ``"best"`` (iCEM): which sequence's first step is returned.
        seed: seeds a private ``torch.Generator`` (same seed, same plans).
        generator: an explicit generator (overrides ``seed``).
        candidate_batch: ``None`` (default) steps all candidates as one batch; an int rolls them
            out in chunks of that many (same result, peak memory of the model divided accordingly).

    Examples:
        >>> from evf_rl.testing.toy import QuadraticToyEnv
        >>> env = QuadraticToyEnv(target=[0.5, -0.25])
        >>> planner = VisualCEMPlanner(env, planning_horizon=3, optim_steps=6, num_candidates=100,
        ...                            top_k=10, seed=0)
        >>> td = planner(env.reset())
        >>> torch.allclose(td["action"], torch.tensor([0.5, -0.25]), atol=0.05)
        True
        >>> planner.last_plan.shape
        torch.Size([3, 2])

    Reference: EVF §Real World Pushing; TorchRL ``CEMPlanner``; iCEM (Pinneri et al. 2020).
    """

    def __init__(
        self,
        env: EnvBase,
        planning_horizon: int,
        optim_steps: int,
        num_candidates: int = 200,
        top_k: int = 10,
        reward_key: NestedKey = ("next", "reward"),
        action_key: NestedKey = "action",
        *,
        warm_start: bool = True,
        init_std: float = 1.0,
        min_std: float = 0.05,
        max_std: float = 1.0,
        noise_beta: float = 0.0,
        keep_elites_frac: float = 0.0,
        momentum: float = 0.0,
        include_mean: bool = False,
        execute: Literal["mean", "best"] = "mean",
        seed: int | None = None,
        generator: torch.Generator | None = None,
        candidate_batch: int | None = None,
    ):
        if top_k < 2:
            raise ValueError(
                f"VisualCEMPlanner needs top_k >= 2 (the std of a single elite is undefined; "
                f"TorchRL's CEMPlanner returns NaN), got top_k={top_k}."
            )
        if num_candidates < top_k:
            raise ValueError(f"num_candidates ({num_candidates}) must be >= top_k ({top_k}).")
        if planning_horizon < 1 or optim_steps < 1:
            raise ValueError(
                f"planning_horizon and optim_steps must be >= 1, got {planning_horizon} and {optim_steps}."
            )
        if not 0.0 < min_std <= max_std:
            raise ValueError(f"need 0 < min_std <= max_std, got min_std={min_std}, max_std={max_std}.")
        if candidate_batch is not None and candidate_batch < 1:
            raise ValueError(f"candidate_batch must be None or >= 1, got {candidate_batch}.")
        if not 0.0 <= keep_elites_frac <= 1.0:
            raise ValueError(f"keep_elites_frac must be in [0, 1], got {keep_elites_frac}.")
        if execute not in ("mean", "best"):
            raise ValueError(f"execute: expected 'mean' or 'best', got {execute!r}.")
        action_key = unravel_key(action_key)
        if action_key not in env.full_action_spec.keys(True, True):
            raise KeyError(
                f"action_key {action_key!r} is not in the env's action spec "
                f"(keys: {list(env.full_action_spec.keys(True, True))})."
            )
        super().__init__(
            env=env,
            planning_horizon=planning_horizon,
            optim_steps=optim_steps,
            num_candidates=num_candidates,
            top_k=top_k,
            reward_key=reward_key,
            action_key=action_key,
        )
        self.action_key = action_key
        # MPCPlannerBase takes env.action_spec (the first action key); use the one we write.
        self.action_spec = env.full_action_spec[action_key]
        self.warm_start = warm_start
        self.init_std = init_std
        self.min_std = min_std
        self.max_std = max_std
        self.noise_beta = noise_beta
        self.keep_elites = min(int(round(keep_elites_frac * top_k)), top_k)
        self.momentum = momentum
        self.include_mean = bool(include_mean)
        self.execute = execute
        self.candidate_batch = candidate_batch
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(seed)
        self.generator = generator
        self._prev_mean: torch.Tensor | None = None
        self.last_plan: torch.Tensor | None = None
        self.last_return: torch.Tensor | None = None
        self.last_best_plan: torch.Tensor | None = None
        self.last_best_return: torch.Tensor | None = None

    def reset_plan(self) -> None:
        """Forgets the previous plan (call at every episode reset)."""
        self._prev_mean = None

    def set_seed(self, seed: int) -> None:
        """Re-seeds the planner's private generator."""
        self.generator = torch.Generator().manual_seed(seed)

    def _bounds(
        self, device: torch.device, dtype: torch.dtype
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor, torch.Tensor]:
        """Returns ``low, high, centre, half_range`` over the action shape (``None`` if unbounded)."""
        shape = self.action_spec.shape
        space = getattr(self.action_spec, "space", None)
        low = getattr(space, "low", None)
        high = getattr(space, "high", None)
        if low is None or high is None:
            zeros = torch.zeros(shape, device=device, dtype=dtype)
            return None, None, zeros, torch.ones_like(zeros)
        low = low.to(device=device, dtype=dtype).expand(shape)
        high = high.to(device=device, dtype=dtype).expand(shape)
        finite = torch.isfinite(low) & torch.isfinite(high)
        half = torch.where(finite, (high - low) / 2, torch.ones_like(low))
        centre = torch.where(finite, (high + low) / 2, torch.zeros_like(low))
        return low, high, centre, half

    def _initial_mean(self, shape: tuple[int, ...], centre: torch.Tensor) -> torch.Tensor:
        default = centre.expand(shape).clone()
        prev = self._prev_mean
        if not self.warm_start or prev is None or tuple(prev.shape) != shape or prev.device != centre.device:
            return default
        t_dim = len(shape) - self.action_spec.ndim - 1
        horizon = shape[t_dim]
        # shift by one env step: step t of the new plan is step t+1 of the old one, the last is new
        default.narrow(t_dim, 0, horizon - 1).copy_(prev.narrow(t_dim, 1, horizon - 1))
        return default

    def _objective(self, start: TensorDictBase) -> Callable[[torch.Tensor], torch.Tensor]:
        """Returns candidates ``[*B, N, T, *A]`` -> summed imagined rewards ``[*B, N]``."""
        env = self.env
        done_keys = _done_keys_ending_in_done(env)
        action_ndim = self.action_spec.ndim
        n_batch = start.batch_dims  # len(*B) + 1

        def objective(actions: torch.Tensor) -> torch.Tensor:
            chunk = self.candidate_batch
            n = actions.shape[n_batch - 1]
            if chunk is not None and chunk < n:
                parts = [
                    rollout(start[..., i : i + chunk], actions.narrow(n_batch - 1, i, min(chunk, n - i)))
                    for i in range(0, n, chunk)
                ]
                return torch.cat(parts, dim=-1)
            return rollout(start, actions)

        def rollout(start: TensorDictBase, actions: torch.Tensor) -> torch.Tensor:
            t_dim = actions.ndim - action_ndim - 1
            cur = start.clone(recurse=False)
            total = None
            alive = None
            for t in range(actions.shape[t_dim]):
                cur.set(self.action_key, actions.select(t_dim, t))
                cur = env.step(cur)
                reward = cur.get(self.reward_key)
                reward = reward.reshape(*reward.shape[:n_batch], -1).sum(-1)  # [*B, N]
                if alive is not None:
                    reward = torch.where(alive, reward, torch.zeros_like(reward))
                total = reward if total is None else total + reward
                done = None
                for key in done_keys:
                    flag = cur.get(key, None)
                    if flag is not None:
                        flag = flag.reshape(*flag.shape[:n_batch], -1).any(-1)
                        done = flag if done is None else done | flag
                if done is not None:
                    alive = ~done if alive is None else alive & ~done
                cur = step_mdp(
                    cur,
                    keep_other=True,
                    exclude_action=False,
                    reward_keys=env.reward_keys,
                    done_keys=env.done_keys,
                    action_keys=env.action_keys,
                )
            return total

        return objective

    @torch.no_grad()
    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Plans from the state(s) in ``tensordict`` and returns the first action ``[*B, *A]``."""
        batch_size = tensordict.batch_size
        device = tensordict.device
        if device is None:
            device = next((v.device for v in tensordict.values(True, True)), torch.device("cpu"))
        dtype = self.action_spec.dtype
        low, high, centre, half = self._bounds(device, dtype)
        shape = (*batch_size, self.planning_horizon, *self.action_spec.shape)
        mean = self._initial_mean(shape, centre)
        std = (self.init_std * half).expand(shape)
        # the start state, shared by every candidate as an expanded view (no copy per candidate)
        start = tensordict.exclude("next", self.action_key, *self.env.reward_keys)
        start = start.unsqueeze(-1).expand(*batch_size, self.num_candidates)
        result = cem_optimize(
            self._objective(start),
            mean,
            std,
            num_candidates=self.num_candidates,
            top_k=self.top_k,
            iterations=self.optim_steps,
            low=low,
            high=high,
            min_std=self.min_std * half,
            max_std=self.max_std * half,
            action_dims=self.action_spec.ndim,
            noise_beta=self.noise_beta,
            keep_elites=self.keep_elites,
            momentum=self.momentum,
            include_mean=self.include_mean,
            generator=self.generator,
        )
        self._prev_mean = result.mean
        self.last_plan = result.mean
        self.last_return = result.elite_return
        self.last_best_plan = result.best_action
        self.last_best_return = result.best_return
        t_dim = len(batch_size)
        return self.executed_plan.select(t_dim, 0)

    @property
    def executed_plan(self) -> torch.Tensor | None:
        """The sequence whose first step the last call returned: the mean or the best (``execute``)."""
        return self.last_best_plan if self.execute == "best" else self.last_plan

    @torch.no_grad()
    def imagine(self, tensordict: TensorDictBase, plan: torch.Tensor | None = None) -> TensorDictBase:
        """Rolls ``plan`` (default :attr:`last_plan`) out in the env, keeping the history.

        Args:
            tensordict: start state(s), batch ``[*B]``.
            plan: actions ``[*B, T, *A]``.

        Returns:
            The rollout, batch ``[*B, T]`` (imagined frames under ``("next", <pixels key>)``).
        """
        plan = self.last_plan if plan is None else plan
        if plan is None:
            raise RuntimeError("imagine() needs a plan: call the planner first or pass plan=.")
        t_dim = tensordict.batch_dims
        cur = tensordict.exclude("next", self.action_key, *self.env.reward_keys)
        steps = []
        for t in range(plan.shape[t_dim]):
            cur.set(self.action_key, plan.select(t_dim, t))
            cur = self.env.step(cur)
            steps.append(cur)
            cur = step_mdp(
                cur,
                keep_other=True,
                exclude_action=False,
                reward_keys=self.env.reward_keys,
                done_keys=self.env.done_keys,
                action_keys=self.env.action_keys,
            )
        return torch.stack(steps, dim=t_dim)
