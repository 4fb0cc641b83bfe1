"""Cross-entropy-method planner for visual MPC (CEM / iCEM), a drop-in for TorchRL's ``CEMPlanner``.

The CEM math (sample, score, refit) lives in :func:`cem_optimize`, a pure function over tensors
(:mod:`evf_rl.modules.planners.cem_core`);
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
from collections.abc import Callable, Sequence
from typing import Literal

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.envs.common import EnvBase
from torchrl.envs.utils import step_mdp
from torchrl.modules.planners import CEMPlanner

from evf_rl.modules.planners.cem_core import CEMResult, cem_optimize, colored_noise

__all__ = ["CPU_CANDIDATE_BATCH", "CEMResult", "VisualCEMPlanner", "cem_optimize", "colored_noise"]

logger = logging.getLogger(__name__)

CPU_CANDIDATE_BATCH = 50
"""Candidates imagined at once on a CPU with ``candidate_batch="auto"`` (``benchmarks/bench_planner.py``:
chunks of 50-100 were the fastest for the 32 px models, and hold a quarter of the activations of 200)."""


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
        candidate_batch: ``None`` steps all candidates as one batch; an int rolls them out in chunks
            of that many (same result, peak memory of the model divided accordingly); ``"auto"``
            (default): chunks of :data:`CPU_CANDIDATE_BATCH` on a CPU (where a chunk's activations stay
            in cache: faster, and a fraction of the memory), all at once on an accelerator.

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
        candidate_batch: int | Literal["auto"] | None = "auto",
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
        if candidate_batch != "auto" and candidate_batch is not None and candidate_batch < 1:
            raise ValueError(f"candidate_batch must be None, 'auto' or >= 1, got {candidate_batch}.")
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

    def initial_mean(self, previous: torch.Tensor | None, *, batch_size: tuple[int, ...] = (),
                     device: torch.device | str = "cpu") -> torch.Tensor:
        """The sampling mean a search starts from: ``previous`` (a plan ``[*B, T, *A]``) shifted by one
        step, its last step the centre of the bounds; the centre everywhere without ``warm_start`` or
        when ``previous`` is None or of another shape.

        Examples:
            >>> from evf_rl.testing.toy import QuadraticToyEnv
            >>> planner = VisualCEMPlanner(QuadraticToyEnv(target=[0.5, -0.25]), planning_horizon=3, optim_steps=1)
            >>> planner.initial_mean(torch.tensor([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]])).tolist()
            [[0.30000001192092896, 0.4000000059604645], [0.5, 0.6000000238418579], [0.0, 0.0]]
        """
        device = torch.device(device)
        centre = self._bounds(device, self.action_spec.dtype)[2]
        shape = (*batch_size, self.planning_horizon, *self.action_spec.shape)
        return self._shifted(previous, shape, centre)

    def _initial_mean(self, shape: tuple[int, ...], centre: torch.Tensor) -> torch.Tensor:
        return self._shifted(self._prev_mean, shape, centre)

    def _shifted(self, prev: torch.Tensor | None, shape: tuple[int, ...], centre: torch.Tensor) -> torch.Tensor:
        default = centre.expand(shape).clone()
        if not self.warm_start or prev is None or tuple(prev.shape) != shape or prev.device != centre.device:
            return default
        t_dim = len(shape) - self.action_spec.ndim - 1
        horizon = shape[t_dim]
        # shift by one env step: step t of the new plan is step t+1 of the old one, the last is new
        default.narrow(t_dim, 0, horizon - 1).copy_(prev.narrow(t_dim, 1, horizon - 1))
        return default

    def _objective(self, start: TensorDictBase) -> Callable[[torch.Tensor], torch.Tensor]:
        """Returns candidates ``[*B, N, T, *A]`` -> summed imagined rewards ``[*B, N]``."""
        n_batch = start.batch_dims  # len(*B) + 1

        def objective(actions: torch.Tensor) -> torch.Tensor:
            chunk = self.candidate_batch
            if chunk == "auto":
                chunk = CPU_CANDIDATE_BATCH if actions.device.type == "cpu" else None
            n = actions.shape[n_batch - 1]
            if chunk is not None and chunk < n:
                parts = [
                    self._rollout(start[..., i : i + chunk], actions.narrow(n_batch - 1, i, min(chunk, n - i)))
                    for i in range(0, n, chunk)
                ]
                return torch.cat(parts, dim=-1)
            return self._rollout(start, actions)

        return objective

    def _rollout(self, start: TensorDictBase, actions: torch.Tensor,
                 first_step: list[TensorDictBase] | None = None) -> torch.Tensor:
        """Summed rewards ``[*B, N]`` of ``actions`` ``[*B, N, T, *A]`` from ``start`` ``[*B, N]``, no history
        (rewards after a ``done`` count 0); ``first_step`` receives the first step's ``"next"``."""
        env = self.env
        n_batch = start.batch_dims
        t_dim = actions.ndim - self.action_spec.ndim - 1
        done_keys = _done_keys_ending_in_done(env)
        cur = start.clone(recurse=False)
        total = alive = None
        for t in range(actions.shape[t_dim]):
            cur.set(self.action_key, actions.select(t_dim, t))
            cur = env.step(cur)
            if first_step is not None and t == 0:
                first_step.append(cur.get("next"))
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
            cur = step_mdp(cur, keep_other=True, exclude_action=False, reward_keys=env.reward_keys,
                           done_keys=env.done_keys, action_keys=env.action_keys)
        return total

    @torch.no_grad()
    def evaluate(self, tensordict: TensorDictBase, plans: torch.Tensor) -> tuple[torch.Tensor, TensorDictBase]:
        """Scores given plans as the search scores its candidates, without keeping their history.

        Args:
            tensordict: start state(s), batch ``[*B]``.
            plans: ``[*B, M, T, *A]``, ``M`` plans per start state.

        Returns:
            ``(returns [*B, M], first)``: the summed imagined rewards and the env's ``"next"`` after the
            first step of each plan (e.g. its imagined frame), batch ``[*B, M]``.
        """
        bs = tensordict.batch_size
        if tuple(plans.shape[: len(bs)]) != tuple(bs) or plans.ndim != len(bs) + 2 + self.action_spec.ndim:
            raise ValueError(f"plans: expected [*B, M, T, *A] with B = {list(bs)}, got {list(plans.shape)}.")
        start = tensordict.exclude("next", self.action_key, *self.env.reward_keys)
        start = start.unsqueeze(-1).expand(*bs, plans.shape[len(bs)])
        first: list[TensorDictBase] = []
        returns = self._rollout(start, plans, first_step=first)
        return returns, first[0]

    @torch.no_grad()
    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Plans from the state(s) in ``tensordict`` and returns the first action ``[*B, *A]``."""
        self.search(tensordict)
        return self.executed_plan.select(tensordict.batch_dims, 0)

    @torch.no_grad()
    def search(
        self,
        tensordict: TensorDictBase,
        *,
        initial_mean: torch.Tensor | None = None,
        generator: torch.Generator | Sequence[torch.Generator] | None = None,
    ) -> CEMResult:
        """CEM from the start state(s) in ``tensordict`` (batch ``[*B]``): all of them in one search.

        Args:
            tensordict: the start states, batch ``[*B]``.
            initial_mean: the sampling mean to start from, ``[*B, T, *A]`` (default: the shifted
                previous plan, :meth:`initial_mean`); e.g. each start state's own warm start.
            generator: the random stream(s) of the candidates (default the planner's own); one
                generator per start state makes each plan independent of the others in the batch
                (:func:`cem_optimize`).

        Returns:
            The :class:`CEMResult` (also kept as :attr:`last_plan`, :attr:`last_best_plan`, ...).
        """
        batch_size = tensordict.batch_size
        device = tensordict.device
        if device is None:
            device = next((v.device for v in tensordict.values(True, True)), torch.device("cpu"))
        dtype = self.action_spec.dtype
        low, high, centre, half = self._bounds(device, dtype)
        shape = (*batch_size, self.planning_horizon, *self.action_spec.shape)
        if initial_mean is None:
            mean = self._initial_mean(shape, centre)
        elif tuple(initial_mean.shape) != shape:
            raise ValueError(f"initial_mean: expected shape {list(shape)} ([*B, T, *A]), got {list(initial_mean.shape)}.")
        else:
            mean = initial_mean.to(device=device, dtype=dtype)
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
            generator=self.generator if generator is None else generator,
        )
        self._prev_mean = result.mean
        self.last_plan = result.mean
        self.last_return = result.elite_return
        self.last_best_plan = result.best_action
        self.last_best_return = result.best_return
        return result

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
