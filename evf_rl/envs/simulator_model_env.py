"""The pushing simulator as a planner's model: the ceiling of the paper's Table 1.

:class:`SimulatorModelEnv` is a TorchRL ``ModelBasedEnvBase`` with the push-level action and the
reward of :class:`~evf_rl.envs.video_model_env.VideoModelEnv` (the masked pixel L2, or another
objective of :mod:`~evf_rl.envs.rewards`), but each candidate push is
simulated (from an exact copy of the physics state) and rendered instead of imagined, so a planner
driving it differs from visual MPC with a learned model only in the model.

Reference: EVF paper §Real World Pushing.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from evf_rl.envs.pushing import (
    MAX_PUSH_OFFSET,
    PushingPhysics,
    pusher_mask_from_xy,
    ray_push_start,
)
from evf_rl.envs.rendering import RasterRenderer
from evf_rl.envs.rewards import RewardFn, resolve_reward
from evf_rl.utils.pixels import downsample_pixels, to_float_pixels

__all__ = ["MAX_OFFSET", "SimulatorModelEnv", "ray_push_start"]

MAX_OFFSET = MAX_PUSH_OFFSET
"""Lateral push offset (metres) at action ``a[1] = ±1`` (the library's push-action unit)."""


class _SimulateStep(TensorDictModuleBase):
    """``td [N] -> td`` with the final frame, the new physics state and the reward of one push."""

    def __init__(self, owner: SimulatorModelEnv):
        super().__init__()
        self._owner = [owner]  # a list: not a registered submodule (no recursion through the env)
        k = owner.keys
        self.in_keys = [k["state"], k["pushed"], k["goal"], k["action"]]
        self.out_keys = [k["pixels"], k["state"], k["pushed"], k["reward"]]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        return self._owner[0]._simulate(td)


class SimulatorModelEnv(ModelBasedEnvBase):
    """The pushing simulator used as the planner's model (the ceiling of Table 1).

    Same action space as :class:`~evf_rl.envs.video_model_env.VideoModelEnv` in ``"push"`` mode
    (``[direction / pi, offset / max_offset]`` in ``[-1, 1]``), same reward (``reward`` of the last
    frame of the push, pusher masked out; default the masked pixel L2); each candidate is simulated from its own copy of the physics state (``sim_state``:
    ``qpos, qvel, act``) exactly as :class:`PushingEnv` executes a push (settling interval when the
    object was pushed before, ray-cast start, ``FRAMES_PER_PUSH - 1`` frames of straight push) and
    its final frame is drawn by the dataset's renderer (:class:`~evf_rl.envs.rendering.RasterRenderer`,
    all candidates in one vectorised call).

    Reset: ``env.reset(td)`` with ``sim_state`` (float64 ``[D]``, e.g.
    ``physics.get_state()``), ``sim_pushed`` (bool ``[1]``: whether :class:`PushingEnv` will settle
    first), ``goal_pixels`` and optionally ``goal_mask``. Call :meth:`set_object` first.

    Args:
        spec: the object's :class:`~evf_rl.envs.objects.ObjectSpec`.
        image_size: S, the size of the frames scored against the goal.
        render_size: rendering size, a multiple of S (frames are area-downsampled to S as the
            dataset's are); default S.
        max_offset: lateral offset in metres at action ±1.
        reward: the objective, a name of :data:`~evf_rl.envs.rewards.REWARDS` or a callable
            ``reward(pred, goal, pusher_mask, goal_mask) -> [..., 1]``; the attribute ``reward_fn``
            holds the function.
        pixels_key, state_key, pushed_key, goal_key, goal_mask_key, action_key, reward_key: keys.

    Examples:
        >>> from evf_rl.envs.pushing_env import PushingEnv
        >>> real = PushingEnv(image_size=16, object_id=0)
        >>> sim = SimulatorModelEnv(real.object_spec, image_size=16)
        >>> td = sim.reset(TensorDict({"sim_state": torch.as_tensor(real._physics.get_state()),
        ...     "sim_pushed": torch.tensor([False]), "goal_pixels": real.render_goal((0.05, 0, 0))}))
        >>> td["action"] = torch.tensor([0.0, 0.0])
        >>> sim.step(td)["next", "reward"].shape
        torch.Size([1])
        >>> sim.close(); real.close()

    Reference: EVF §Real World Pushing.
    """

    def __init__(self, spec: Any, *, image_size: int = 64, render_size: int | None = None,
                 max_offset: float = MAX_OFFSET, reward: str | RewardFn = "pixel",
                 pixels_key: NestedKey = "pixels", state_key: NestedKey = "sim_state",
                 pushed_key: NestedKey = "sim_pushed", goal_key: NestedKey = "goal_pixels",
                 goal_mask_key: NestedKey = "goal_mask", action_key: NestedKey = "action",
                 reward_key: NestedKey = "reward") -> None:

        self.keys = {"pixels": pixels_key, "state": state_key, "pushed": pushed_key, "goal": goal_key,
                     "goal_mask": goal_mask_key, "action": action_key, "reward": reward_key}
        self.image_size = image_size
        self.render_size = image_size if render_size is None else render_size
        if self.render_size % image_size:
            raise ValueError(f"render_size={self.render_size} must be a multiple of image_size={image_size}")
        self._k = self.render_size // image_size
        self.max_offset = max_offset
        self.reward_fn = resolve_reward(reward)
        self._renderer = RasterRenderer(image_size=self.render_size)
        self._physics = None
        self._set_spec(spec)
        super().__init__(_SimulateStep(self), device="cpu")
        S = image_size
        D = int(self._physics.get_state().shape[0])
        self.observation_spec = Composite({
            pixels_key: Unbounded((3, S, S)),
            state_key: Unbounded((D,), dtype=torch.float64),
            pushed_key: Categorical(2, (1,), dtype=torch.bool),
            goal_key: Unbounded((3, S, S)),
            goal_mask_key: Categorical(2, (1, S, S), dtype=torch.bool),
        })
        self.full_action_spec = Composite({action_key: Bounded(-1.0, 1.0, (2,))})
        self.full_reward_spec = Composite({reward_key: Unbounded((1,))})

    def _set_spec(self, spec: Any) -> None:

        self._physics = PushingPhysics.from_spec(spec, image_size=self.render_size)
        self._renderer.set_objects([spec])  # one arena: render() draws it at every pose given

    def set_object(self, spec: Any) -> None:
        """Swaps the simulated object (same state layout for every object of a catalogue)."""
        self._set_spec(spec)

    def simulate_push(self, state: np.ndarray, pushed: bool, direction: float, offset: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One push from ``state``: returns ``(new_state, object_pose [3], pusher_xy [2])``.

        Args:
            state: physics state ``[D]`` (``qpos, qvel, act``).
            pushed: whether the object was pushed since it was placed (then it settles one interval).
            direction: push direction (radians).
            offset: lateral offset (metres, + left), converted as :class:`PushingEnv` does.
        """

        p = self._physics
        with p.reset_context():
            p.set_state(np.asarray(state, dtype=np.float64))
        if pushed:
            p.advance((0.0, 0.0))
        start = ray_push_start(p, direction, offset)
        if start is not None:  # an object out of reach stays put (the pusher is parked)
            p.execute_push(start, direction)
        return p.get_state().copy(), p.object_pose(), p.pusher_pos()

    def _simulate(self, td: TensorDictBase) -> TensorDictBase:

        k = self.keys
        bs = td.batch_size
        n = math.prod(bs)
        S = self.image_size
        states = td.get(k["state"]).reshape(n, -1).detach().cpu().double().numpy()
        pushed = td.get(k["pushed"]).reshape(n).detach().cpu().numpy()
        action = td.get(k["action"]).reshape(n, 2).detach().cpu().double().numpy()
        new_states, poses, pusher = [], [], []
        for i in range(n):
            s, pose, xy = self.simulate_push(states[i], bool(pushed[i]), float(action[i, 0]) * math.pi,
                                             float(action[i, 1]) * self.max_offset)
            new_states.append(s), poses.append(pose), pusher.append(xy)
        poses_np, pusher_np = np.stack(poses), np.stack(pusher)
        frames = self._renderer.render(poses_np, pusher_np)
        frame = to_float_pixels(downsample_pixels(torch.from_numpy(frames), self._k))  # [n, 3, S, S]
        mask = pusher_mask_from_xy(torch.as_tensor(pusher_np, dtype=torch.float32), S).reshape(n, 1, S, S)
        goal = td.get(k["goal"]).reshape(n, 3, S, S).float()
        goal_mask = td.get(k["goal_mask"], None)
        goal_mask = goal_mask.reshape(n, 1, S, S) if goal_mask is not None else None
        reward = self.reward_fn(frame, goal, mask, goal_mask)
        td.set(k["pixels"], frame.reshape(*bs, 3, S, S))
        td.set(k["state"], torch.from_numpy(np.stack(new_states)).reshape(*bs, -1))
        td.set(k["pushed"], torch.ones(*bs, 1, dtype=torch.bool))
        td.set(k["reward"], reward.reshape(*bs, 1))
        return td

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        k = self.keys
        if tensordict is None or k["state"] not in tensordict.keys(True, True):
            bs = tensordict.batch_size if tensordict is not None else self.batch_size
            out = self.full_observation_spec.zero(bs)
            out.set(k["state"], torch.as_tensor(self._physics.get_state()).expand(*bs, -1).clone())
            out.set(k["goal_mask"], torch.ones_like(out.get(k["goal_mask"])))
            return out
        bs = tensordict.batch_size
        S = self.image_size
        if k["goal"] not in tensordict.keys(True, True):
            raise KeyError(f"SimulatorModelEnv.reset: missing {k['goal']!r} (goal image [3, {S}, {S}]).")
        goal = tensordict.get(k["goal"])
        goal = to_float_pixels(goal).float()
        state = tensordict.get(k["state"]).double()
        with self._physics.reset_context():
            self._physics.set_state(state.reshape(-1, state.shape[-1])[0].cpu().numpy())
        frame = self._renderer.render(self._physics.object_pose()[None], self._physics.pusher_pos()[None])[0]
        frame = downsample_pixels(torch.from_numpy(frame), self._k).numpy()
        pushed = tensordict.get(k["pushed"], None)
        if pushed is None:
            pushed = torch.zeros(*bs, 1, dtype=torch.bool)
        goal_mask = tensordict.get(k["goal_mask"], None)
        if goal_mask is None:
            goal_mask = torch.ones(*bs, 1, S, S, dtype=torch.bool)
        return TensorDict({
            k["pixels"]: to_float_pixels(torch.from_numpy(frame)).expand(*bs, 3, S, S).clone(),
            k["state"]: state, k["pushed"]: pushed.reshape(*bs, 1).bool(),
            k["goal"]: goal.reshape(*bs, 3, S, S), k["goal_mask"]: goal_mask.reshape(*bs, 1, S, S).bool(),
        }, batch_size=bs)

    def _set_seed(self, seed: int | None) -> None:
        pass  # deterministic

    def any_done(self, tensordict: TensorDictBase) -> bool:
        return False

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict

    def close(self, *, raise_if_closed: bool = True) -> None:
        renderer = self.__dict__.get("_renderer")
        if renderer is not None:
            renderer.close()
        super().close(raise_if_closed=raise_if_closed)
