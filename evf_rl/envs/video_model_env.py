"""The learned video model (imagination mode) as a TorchRL model-based env, for visual MPC.

One env step imagines the frames of one action with the world model's step-wise API and scores the
last imagined frame against a goal image with a pixel L2 that ignores the pusher (or another
objective, :mod:`~evf_rl.envs.rewards`). Everything the next step needs is in ``observation_spec``
(current frame, first frame, every recurrent tensor of ``wm.state_shapes()``, the context ``c``, the
goal and its mask), because ``ModelBasedEnvBase._step`` silently drops every other key.

The world model is anything with this small protocol (:class:`~evf_rl.modules.EVFWorldModel` has it;
:class:`~evf_rl.testing.toy.ToyVideoWorldModel` is a minimal one):

* ``image_size``, ``action_dim``, ``context_dim`` (0: no context);
* ``state_shapes() -> {name: per-sample shape}`` of the recurrent state;
* ``initial_state(context_pixels [n, Tc, 3, H, W], context_action [n, Tc, A], context [n, Dc] | None,
  *, generator) -> state``: the state after the context frames;
* ``imagine_step(frame, first_frame, action [n, A], context, state, *, generator) -> (next frame, state)``:
  one imagined frame (its latent drawn as TorchRL's exploration type says: the prior's mean under
  ``DETERMINISTIC``, a draw under ``RANDOM``);
* ``encode_context(support_pixels, support_action=None) -> (loc, scale)``: only for resets that give a
  support set instead of c.

Action parametrisations (``action_mode``):

* ``"push"`` (default): one env step is one push, the action is 2-d in ``[-1, 1]``:
  ``[direction / pi, lateral_offset / max_offset]``. The push starts at
  ``start_fn(direction, offset, centre)`` (default: on a circle of radius ``approach_radius`` around
  the ``push_centre`` observation, shifted sideways by the offset, pushing towards the centre) and
  expands to ``frames_per_push`` per-frame 4-d actions: one teleport to the start (velocity 0),
  then ``frames_per_push - 1`` steps of ``push_distance / (frames_per_push - 1)`` along the
  direction (velocity = the unit direction), exactly the per-frame action of the dataset. A
  planning horizon of 1-3 pushes is enough; the model runs ``frames_per_push`` steps per env step.
  The learned model cannot ray-cast, so the starts come from ``push_centre`` (set it at reset to the
  object position, known in simulation or estimated) or from a custom ``start_fn`` such as
  :func:`physics_push_start_fn`; the centre is not moved during imagination, so starts of a second
  or third push are approximate. To execute the first push of a plan in the simulator, use
  ``direction = a[0] * pi`` and ``offset = a[1] * max_offset`` (the sim's ``push_start`` convention:
  offset positive to the left of the push), or the per-frame actions of :meth:`per_frame_actions`.
* ``"frame"``: the env action is the per-frame 4-d action itself (horizon = frames).

Dimension legend: ``b`` the td's batch (e.g. ``[N]`` candidates), ``n = prod(b)``, ``Tc`` context
frames, ``K`` frames per env step, ``H = W`` image size, ``Dz``, ``Dc`` latent and context dims.

Reference: EVF paper §Real World Pushing (pixel-wise L2 to the goal, robot arm masked).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from evf_rl.envs.pushing import (
    FRAMES_PER_PUSH,
    VIEW_SIZE,
    pusher_mask_from_xy,
)
from evf_rl.envs.push_geometry import (
    PUSH_TRAVEL,
    StartFn,
    circle_push_start,
    physics_push_start_fn,
    push_frame_actions,
)
from evf_rl.envs.rewards import RewardFn, masked_l2_reward, resolve_reward
from evf_rl.utils.pixels import to_float_pixels

__all__ = [
    "PUSH_TRAVEL",
    "VideoModelEnv",
    "circle_push_start",
    "masked_l2_reward",
    "physics_push_start_fn",
    "push_frame_actions",
]

MaskFn = Callable[[torch.Tensor, int], torch.Tensor]


def _to_float_pixels(x: torch.Tensor) -> torch.Tensor:
    return to_float_pixels(x).float()


def _compiled(fn: Callable, options: bool | dict[str, Any]) -> Callable | None:
    """``torch.compile(fn, **options)`` (``True``: the defaults below), or None for ``False``."""
    if options is False:
        return None
    kwargs = {"dynamic": False} if options is True else dict(options)
    return torch.compile(fn, **kwargs)


class _ImagineStep(TensorDictModuleBase):
    """``td -> td`` with the next frame, recurrent state and reward (the env's world model)."""

    def __init__(self, env_cfg: dict[str, Any], world_model: torch.nn.Module):
        super().__init__()
        self.wm = world_model
        self.cfg = env_cfg
        c = env_cfg
        self.in_keys = [c["pixels_key"], c["first_pixels_key"], c["state_key"], c["goal_key"], c["action_key"]]
        self.out_keys = [c["pixels_key"], c["state_key"], c["reward_key"]]

    def per_frame_actions(self, td: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        """Env action ``[n, A_env]`` -> per-frame actions ``[n, K, A]``."""
        c = self.cfg
        if c["action_mode"] == "frame":
            return action[:, None]
        n = action.shape[0]
        direction = action[:, 0] * math.pi
        offset = action[:, 1] * c["max_offset"]
        centre = td.get(c["push_centre_key"]).reshape(n, 2).to(action.dtype)
        start = c["start_fn"](direction, offset, centre)
        if start.shape != (n, 2):
            raise ValueError(f"start_fn must return [n, 2] = {[n, 2]} start positions, got {list(start.shape)}.")
        return push_frame_actions(
            start, direction, frames=c["frames_per_push"], push_distance=c["push_distance"], view_size=c["view_size"]
        )

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        c = self.cfg
        wm = self.wm
        bs = td.batch_size
        n = math.prod(bs)
        S = wm.image_size

        def flat(x: torch.Tensor) -> torch.Tensor:
            return x.reshape(n, *x.shape[len(bs) :])

        frame = flat(td.get(c["pixels_key"]))
        first = flat(td.get(c["first_pixels_key"]))
        state_td = td.get(c["state_key"])
        state = {k: flat(state_td.get(k)) for k in c["state_names"]}
        context = flat(td.get(c["context_key"])) if wm.context_dim > 0 else None
        action = td.get(c["action_key"])
        if action is None:
            raise KeyError(f"VideoModelEnv: the action key {c['action_key']!r} is missing from the tensordict.")
        actions = self.per_frame_actions(td, flat(action))  # [n, K, A]
        step = c["imagine_step"] if c["imagine_step"] is not None else wm.imagine_step
        for k in range(actions.shape[1]):
            frame, state = step(frame, first, actions[:, k], context, state, generator=c["generator"])
        xy = actions[:, -1, :2] * (c["view_size"] / 2.0)  # pusher position in the last imagined frame
        pusher = c["mask_fn"](xy, S).reshape(n, 1, S, S)
        goal = _to_float_pixels(flat(td.get(c["goal_key"])))
        goal_mask = td.get(c["goal_mask_key"], None)
        goal_mask = flat(goal_mask) if goal_mask is not None else None
        reward = c["reward_fn"](frame, goal, pusher, goal_mask)
        td.set(c["pixels_key"], frame.reshape(*bs, *frame.shape[1:]))
        td.set(
            c["state_key"],
            TensorDict({k: v.reshape(*bs, *v.shape[1:]) for k, v in state.items()}, batch_size=bs),
        )
        td.set(c["reward_key"], reward.reshape(*bs, 1))
        return td


class VideoModelEnv(ModelBasedEnvBase):
    """A world model (EVF or SAVP) in imagination mode as a model-based env for CEM planning.

    Observation spec (all float32 unless noted): ``pixels [3, H, W]`` (current frame in [0, 1]),
    ``first_pixels [3, H, W]``, ``predictor_state/<name>`` for every entry of
    ``wm.state_shapes()``, ``context [Dc]`` (EVF only), ``goal_pixels [3, H, W]``,
    ``goal_mask [1, H, W]`` bool (True where the goal counts), and ``push_centre [2]`` (metres, push
    mode only). Constant entries (first frame, context, goal) are shared, not copied, between steps.

    Reset: ``env.reset(td)`` with ``context_pixels [Tc, 3, H, W]`` (uint8 or float; the last one is
    the current frame), ``context_action [Tc, 4]`` (per-frame actions; the last one is unused), the
    context (``context [Dc]``, or ``support_pixels [M, T_s, 3, H, W]`` to encode with
    ``wm.encode_context``; EVF only), ``goal_pixels`` and optionally ``goal_mask`` and
    ``push_centre``. The predictor state is warmed up by teacher forcing over the context frames
    (``wm.initial_state``). ``env.reset()`` without these keys returns zeros (for spec checks).
    Every latent is drawn as TorchRL's exploration type says (``set_exploration_type``): the mean
    under ``DETERMINISTIC`` / ``MEAN`` / ``MODE`` (the planners' default), a fresh draw per frame under
    ``RANDOM``.

    Reward: ``reward`` (default :func:`~evf_rl.envs.rewards.masked_l2_reward`, the paper's pixel L2) of
    the last imagined frame of the step against the goal, the pusher masked out by
    ``mask_fn(pusher_xy, H)`` at the pusher position of that frame.

    Args:
        world_model: an ``EVFWorldModel`` (or anything with its planning API, e.g.
            :class:`~evf_rl.testing.toy.ToyVideoWorldModel`).
        action_mode: ``"push"`` (2-d push action, one push per step) or ``"frame"`` (4-d per-frame).
        frames_per_push: per-frame actions per push (push mode).
        push_distance: pusher travel per push in metres (push mode; default as in the data).
        max_offset: lateral offset in metres at action ``±1`` (push mode).
        approach_radius: push start distance from ``push_centre`` for the default ``start_fn``.
        start_fn: ``(direction [n] rad, offset [n] m, centre [n, 2] m) -> start [n, 2] m``; default
            :func:`circle_push_start` with ``radius=approach_radius``.
        generator: random generator of the latent draws (under ``RANDOM``).
        mask_fn: ``(xy [n, 2] m, image_size) -> bool [n, 1, H, W]`` pusher mask
            (default ``pusher_mask_from_xy``).
        view_size: metres covered by the view.
        reward: the planner's objective, a name of :data:`~evf_rl.envs.rewards.REWARDS` (``"pixel"``,
            ``"moments"``) or ``reward(pred, goal, pusher_mask, goal_mask) -> [..., 1]``.
        compile: ``torch.compile`` the world model's ``imagine_step`` (``True``, or a dict of
            ``torch.compile`` arguments): the same frames to float tolerance, faster once compiled
            (the first steps of each new batch size wait for the compilation, minutes on a CPU).
        pixels_key, first_pixels_key, state_key, context_key, goal_key, goal_mask_key,
        push_centre_key, action_key, reward_key: the env's keys.
        context_pixels_key, context_action_key, support_pixels_key, support_action_key: reset inputs.
        device: the env device.

    Examples:
        >>> from evf_rl.testing.toy import ToyVideoWorldModel
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = VideoModelEnv(ToyVideoWorldModel(image_size=16, context_dim=3, hidden=4))
        >>> check_env_specs(env)
        >>> td = env.reset(TensorDict({"context_pixels": torch.rand(2, 3, 16, 16),
        ...     "context_action": torch.zeros(2, 4), "context": torch.zeros(3),
        ...     "goal_pixels": torch.rand(3, 16, 16)}))
        >>> td["action"] = torch.tensor([0.5, 0.0])
        >>> env.step(td)["next", "reward"].shape
        torch.Size([1])

    Reference: EVF §Real World Pushing.
    """

    def __init__(
        self,
        world_model: torch.nn.Module,
        *,
        action_mode: Literal["push", "frame"] = "push",
        frames_per_push: int = FRAMES_PER_PUSH,
        push_distance: float = PUSH_TRAVEL,
        max_offset: float = 0.03,
        approach_radius: float = 0.07,
        start_fn: StartFn | None = None,
        generator: torch.Generator | None = None,
        mask_fn: MaskFn | None = None,
        view_size: float = VIEW_SIZE,
        reward: str | RewardFn = "pixel",
        compile: bool | dict[str, Any] = False,
        pixels_key: NestedKey = "pixels",
        first_pixels_key: NestedKey = "first_pixels",
        state_key: NestedKey = "predictor_state",
        context_key: NestedKey = "context",
        goal_key: NestedKey = "goal_pixels",
        goal_mask_key: NestedKey = "goal_mask",
        push_centre_key: NestedKey = "push_centre",
        action_key: NestedKey = "action",
        reward_key: NestedKey = "reward",
        context_pixels_key: NestedKey = "context_pixels",
        context_action_key: NestedKey = "context_action",
        support_pixels_key: NestedKey = "support_pixels",
        support_action_key: NestedKey = "support_action",
        device: torch.device | str = "cpu",
    ):
        if action_mode not in ("push", "frame"):
            raise ValueError(f"action_mode: expected 'push' or 'frame', got {action_mode!r}.")
        if action_mode == "push" and frames_per_push < 2:
            raise ValueError(f"frames_per_push must be >= 2, got {frames_per_push}.")
        if start_fn is None:

            def start_fn(direction, offset, centre):
                return circle_push_start(direction, offset, centre, radius=approach_radius)

        state_shapes = dict(world_model.state_shapes())
        cfg = {
            "action_mode": action_mode, "frames_per_push": frames_per_push, "push_distance": push_distance,
            "max_offset": max_offset, "start_fn": start_fn, "generator": generator,
            "mask_fn": mask_fn if mask_fn is not None else pusher_mask_from_xy, "view_size": view_size,
            "pixels_key": pixels_key, "first_pixels_key": first_pixels_key, "state_key": state_key,
            "context_key": context_key, "goal_key": goal_key, "goal_mask_key": goal_mask_key,
            "push_centre_key": push_centre_key, "action_key": action_key, "reward_key": reward_key,
            "state_names": list(state_shapes), "reward_fn": resolve_reward(reward),
            "imagine_step": _compiled(world_model.imagine_step, compile),
        }  # fmt: skip
        super().__init__(_ImagineStep(cfg, world_model), device=device)
        self.cfg = cfg
        self.action_mode = action_mode
        self.context_pixels_key = context_pixels_key
        self.context_action_key = context_action_key
        self.support_pixels_key = support_pixels_key
        self.support_action_key = support_action_key
        S = world_model.image_size
        C = 3
        obs = {
            pixels_key: Unbounded((C, S, S), device=device),
            first_pixels_key: Unbounded((C, S, S), device=device),
            state_key: Composite(
                {k: Unbounded(tuple(v), device=device) for k, v in state_shapes.items()}, device=device
            ),
            goal_key: Unbounded((C, S, S), device=device),
            goal_mask_key: Categorical(2, (1, S, S), dtype=torch.bool, device=device),
        }
        if world_model.context_dim > 0:
            obs[context_key] = Unbounded((world_model.context_dim,), device=device)
        if action_mode == "push":
            obs[push_centre_key] = Unbounded((2,), device=device)
        self.observation_spec = Composite(obs, device=device)
        action_dim = 2 if action_mode == "push" else world_model.action_dim
        self.full_action_spec = Composite({action_key: Bounded(-1.0, 1.0, (action_dim,), device=device)})
        self.full_reward_spec = Composite({reward_key: Unbounded((1,), device=device)})

    @property
    def wm(self) -> torch.nn.Module:
        """The world model."""
        return self.world_model.wm

    def per_frame_actions(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The per-frame 4-d actions the env action of ``tensordict`` expands to, ``[*b, K, 4]``.

        Use it to execute a planned push in a real env that takes per-frame actions.
        """
        bs = tensordict.batch_size
        action = tensordict.get(self.cfg["action_key"]).reshape(-1, self.action_spec.shape[-1])
        out = self.world_model.per_frame_actions(tensordict.reshape(-1), action)
        return out.reshape(*bs, *out.shape[1:])

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        c = self.cfg
        wm = self.wm
        if tensordict is None or self.context_pixels_key not in tensordict.keys(True, True):
            bs = tensordict.batch_size if tensordict is not None else self.batch_size
            out = self.full_observation_spec.zero(bs)
            out.set(c["goal_mask_key"], torch.ones_like(out.get(c["goal_mask_key"])))
            return out
        bs = tensordict.batch_size
        n = math.prod(bs)
        missing = [k for k in (self.context_action_key, c["goal_key"]) if k not in tensordict.keys(True, True)]
        if missing:
            raise KeyError(f"VideoModelEnv.reset: missing keys {missing} (needed with {self.context_pixels_key!r}).")
        frames = _to_float_pixels(tensordict.get(self.context_pixels_key))
        Tc = frames.shape[len(bs)]
        S = wm.image_size
        if tuple(frames.shape[len(bs) :]) != (Tc, 3, S, S) or Tc < 1:
            raise ValueError(
                f"{self.context_pixels_key!r}: expected [*b, Tc, 3, {S}, {S}], got {list(frames.shape)}."
            )
        frames = frames.reshape(n, Tc, 3, S, S)
        actions = tensordict.get(self.context_action_key).reshape(n, Tc, -1).to(frames.dtype)
        context = None
        if wm.context_dim > 0:
            keys = tensordict.keys(True, True)
            if c["context_key"] in keys:
                context = tensordict.get(c["context_key"]).reshape(n, wm.context_dim).to(frames.dtype)
            elif self.support_pixels_key in keys:
                support = tensordict.get(self.support_pixels_key)
                support = support.reshape(n, *support.shape[len(bs) :])
                support_action = tensordict.get(self.support_action_key, None)
                if support_action is not None:
                    support_action = support_action.reshape(n, *support_action.shape[len(bs) :])
                context = wm.encode_context(support, support_action)[0].to(frames.dtype)
            else:
                raise KeyError(
                    f"VideoModelEnv.reset: an EVF model needs {c['context_key']!r} [Dc={wm.context_dim}] or "
                    f"{self.support_pixels_key!r} [M, T_s, 3, {S}, {S}] in the reset tensordict."
                )
        with torch.no_grad():
            state = wm.initial_state(frames, actions, context, generator=c["generator"])
        out = TensorDict(
            {
                c["pixels_key"]: frames[:, -1].reshape(*bs, 3, S, S),
                c["first_pixels_key"]: frames[:, 0].reshape(*bs, 3, S, S),
                c["state_key"]: TensorDict({k: v.reshape(*bs, *v.shape[1:]) for k, v in state.items()}, batch_size=bs),
                c["goal_key"]: _to_float_pixels(tensordict.get(c["goal_key"])).reshape(*bs, 3, S, S),
            },
            batch_size=bs,
            device=self.device,
        )
        goal_mask = tensordict.get(c["goal_mask_key"], None)
        if goal_mask is None:
            goal_mask = torch.ones(*bs, 1, S, S, dtype=torch.bool, device=frames.device)
        out.set(c["goal_mask_key"], goal_mask.reshape(*bs, 1, S, S).bool())
        if context is not None:
            out.set(c["context_key"], context.reshape(*bs, wm.context_dim))
        if self.action_mode == "push":
            centre = tensordict.get(c["push_centre_key"], None)
            if centre is None:
                centre = torch.zeros(*bs, 2, device=frames.device)
            out.set(c["push_centre_key"], centre.reshape(*bs, 2).float())
        return out

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None and self.cfg["generator"] is not None:
            self.cfg["generator"].manual_seed(seed)

    def any_done(self, tensordict: TensorDictBase) -> bool:
        """Imagined episodes never end (no CPU/GPU sync on done flags)."""
        return False

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """No partial resets in imagination."""
        return tensordict
