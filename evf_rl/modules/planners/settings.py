"""The settings of visual MPC: :class:`CEMSettings` (the search budget, the iCEM options and which plan
is executed, in one value that builds the :class:`~evf_rl.modules.planners.VisualCEMPlanner`) and
:class:`MPCKeys` (the observation and output keys of :class:`~evf_rl.modules.planners.VisualMPCPolicy`).

Reference: EVF paper §Real World Pushing (CEM: 200 samples refit to the best 10); iCEM: Pinneri et al.
(CoRL 2020).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Literal

from tensordict import NestedKey
from torchrl.envs import EnvBase

from evf_rl.modules.planners.cem import VisualCEMPlanner
from evf_rl.modules.planners.experience import SupportSet
from evf_rl.modules.planners.planning_context import PlanningContext

__all__ = ["CEMSettings", "MPCKeys", "policy_parts"]

_SUPPORT_OPTIONS = {"online_support": "online", "max_support": "max_support", "support_length": "length"}
_CONTEXT_OPTIONS = ("properties_key", "object_pose_key")


@dataclass(frozen=True)
class CEMSettings:
    """How visual MPC searches push sequences (the defaults are the paper's CEM).

    Attributes:
        planning_horizon: env steps (pushes) per candidate plan.
        num_candidates: samples per iteration (paper: 200).
        top_k: elites the sampling distribution is refit to (paper: 10), ``>= 2``.
        optim_steps: CEM iterations per replan (3).
        execute: ``"mean"`` runs the elite mean's first push (as TorchRL's CEM), ``"best"`` the best
            sampled plan's, ``"better"`` (default) whichever of the two the model scores higher (the
            elite mean of candidates that straddle the direction's wrap at ±pi points elsewhere).
        noise_beta: colored-noise exponent (0: white noise; iCEM: 2-2.5).
        keep_elites_frac: share of the elites kept between iterations (iCEM: 0.3).
        momentum: smoothing of the mean/std refit (iCEM's alpha; 0: plain CEM).
        include_mean: also score the mean in the last iteration (iCEM).
        init_std: initial std, a fraction of the action half-range.
        min_std: std floor, a fraction of the half-range.
        max_std: std cap, a fraction of the half-range.
        warm_start: start each replan from the previous plan shifted by one push.
        candidate_batch: imagine the candidates in chunks of this many (``None``: all at once;
            ``"auto"``: the planner's choice, chunks on a CPU): the same plans with a smaller peak memory
            (and, on a CPU, faster: the activations of a chunk stay in cache).

    Examples:
        >>> from evf_rl.testing.toy import QuadraticToyEnv
        >>> planner = CEMSettings(planning_horizon=3, num_candidates=50, top_k=5).build(QuadraticToyEnv(), seed=0)
        >>> planner.num_candidates, planner.planning_horizon, planner.execute
        (50, 3, 'mean')

    Reference: EVF §Real World Pushing; iCEM §3.
    """

    planning_horizon: int = 2
    num_candidates: int = 200
    top_k: int = 10
    optim_steps: int = 3
    execute: Literal["mean", "best", "better"] = "better"
    noise_beta: float = 0.0
    keep_elites_frac: float = 0.0
    momentum: float = 0.0
    include_mean: bool = False
    init_std: float = 1.0
    min_std: float = 0.05
    max_std: float = 1.0
    warm_start: bool = True
    candidate_batch: int | Literal["auto"] | None = "auto"

    def __post_init__(self) -> None:
        if self.execute not in ("mean", "best", "better"):
            raise ValueError(f"execute: expected 'mean', 'best' or 'better', got {self.execute!r}")
        if self.candidate_batch not in (None, "auto") and self.candidate_batch < 1:
            raise ValueError(f"candidate_batch must be None, 'auto' or >= 1, got {self.candidate_batch}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The field names (what ``CEMSettings(**options)`` takes)."""
        return tuple(f.name for f in fields(cls))

    def replace(self, **changes: Any) -> CEMSettings:
        """A copy with ``changes`` (field names) applied."""
        unknown = sorted(set(changes) - set(self.names()))
        if unknown:
            raise TypeError(f"CEMSettings: unknown settings {unknown} (known: {list(self.names())})")
        return CEMSettings(**{**{name: getattr(self, name) for name in self.names()}, **changes})

    def build(self, env: EnvBase, *, seed: int | None = None) -> VisualCEMPlanner:
        """The :class:`VisualCEMPlanner` over ``env`` with these settings (``"better"`` is the caller's
        choice between the elite mean and the best sample, so the planner itself returns the mean)."""
        return VisualCEMPlanner(
            env, planning_horizon=self.planning_horizon, optim_steps=self.optim_steps,
            num_candidates=self.num_candidates, top_k=self.top_k, warm_start=self.warm_start,
            init_std=self.init_std, min_std=self.min_std, max_std=self.max_std, noise_beta=self.noise_beta,
            keep_elites_frac=self.keep_elites_frac, momentum=self.momentum, include_mean=self.include_mean,
            execute="best" if self.execute == "best" else "mean", seed=seed, candidate_batch=self.candidate_batch,
        )  # fmt: skip


@dataclass(frozen=True)
class MPCKeys:
    """The keys :class:`~evf_rl.modules.planners.VisualMPCPolicy` reads and writes (``PushingEnv``'s).

    Attributes:
        push: the executed push's video, a sub-tensordict with ``pixels`` ``[T, 3, S', S']`` and
            ``action`` ``[T, 4]`` (under the ``pixels`` and ``action`` names below).
        pixels: the current frame ``[3, S', S']``.
        pusher_mask: the robot's own pusher in the frame ``[1, S', S']`` bool.
        pusher_pos: the pusher's position ``[2]`` (metres; read by the not-pushing check).
        goal: the goal image ``[3, S', S']``.
        is_init: TorchRL's ``InitTracker`` flag: an episode starts.
        action: the output push ``[2]``.
        stop: the output stop flag ``[1]`` bool.
    """

    push: NestedKey = "push"
    pixels: NestedKey = "pixels"
    pusher_mask: NestedKey = "pusher_mask"
    pusher_pos: NestedKey = "pusher_pos"
    goal: NestedKey = "goal_pixels"
    is_init: NestedKey = "is_init"
    action: NestedKey = "action"
    stop: NestedKey = "mpc_stop"

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The field names; ``MPCKeys.from_options(pixels_key=...)`` takes each with a ``_key`` suffix."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_options(cls, **options: NestedKey) -> MPCKeys:
        """The keys from ``<name>_key`` options (``goal_key="goal"``), the rest at their defaults."""
        unknown = sorted(k for k in options if not k.endswith("_key") or k[: -len("_key")] not in cls.names())
        if unknown:
            raise TypeError(f"MPCKeys: unknown keys {unknown} (known: {[n + '_key' for n in cls.names()]})")
        return cls(**{k[: -len("_key")]: v for k, v in options.items()})


def policy_parts(planner: CEMSettings | None, support: Any, context: PlanningContext | None, keys: MPCKeys | None,
                  options: dict[str, Any]) -> tuple[CEMSettings, SupportSet, PlanningContext, MPCKeys]:
    """:class:`~evf_rl.modules.planners.VisualMPCPolicy`'s parts, with evf-rl 0.1's flat options applied.

    Args:
        planner, support, context, keys: the parts given (``None``: the defaults; ``support`` may be
            given videos instead of a :class:`SupportSet`).
        options: the flat options, consumed: any field of :class:`CEMSettings`, ``online_support`` /
            ``max_support`` / ``support_length``, ``<name>_key`` of :class:`MPCKeys`, and
            ``properties_key`` / ``object_pose_key`` of :class:`PlanningContext`.

    Returns:
        ``(planner, support, context, keys)``.

    Raises:
        TypeError: an unknown option, or an option of a part that was also given.

    Examples:
        >>> planner, support, context, keys = policy_parts(None, None, None, None,
        ...                                                {"planning_horizon": 1, "online_support": True})
        >>> planner.planning_horizon, support.online, keys.goal
        (1, True, 'goal_pixels')
    """
    cem = {k: options.pop(k) for k in list(options) if k in CEMSettings.names()}
    sup = {_SUPPORT_OPTIONS[k]: options.pop(k) for k in list(options) if k in _SUPPORT_OPTIONS}
    ctx = {k: options.pop(k) for k in list(options) if k in _CONTEXT_OPTIONS}
    key = {k: options.pop(k) for k in list(options) if k.endswith("_key")}
    if options:
        raise TypeError(f"VisualMPCPolicy: unexpected arguments {sorted(options)}")
    planner = (planner if planner is not None else CEMSettings()).replace(**cem)
    if isinstance(support, SupportSet):
        if sup:
            raise TypeError(f"VisualMPCPolicy: {sorted(sup)} are the SupportSet's options; set them on it")
    else:
        support = SupportSet(support, **sup)
    if context is None:
        context = PlanningContext(**ctx)
    elif ctx:
        raise TypeError(f"VisualMPCPolicy: {sorted(ctx)} are the PlanningContext's options; set them on it")
    if keys is None:
        keys = MPCKeys.from_options(**key)
    elif key:
        raise TypeError(f"VisualMPCPolicy: {sorted(key)} are keys of the MPCKeys given; set them there")
    return planner, support, context, keys
