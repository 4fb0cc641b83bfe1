"""Visual model-predictive control as a TensorDict policy: ``PushingEnv.rollout(n, VisualMPCPolicy(...))``.

:class:`VisualMPCPolicy` turns one observation of the real env (:class:`~evf_rl.envs.PushingEnv`, or
anything with its keys) into one push action, from images alone:

1. it finds the object in the observed frame (:func:`object_mask`: pixels that differ from the
   table, the robot's own pusher masked out) and its centroid (:func:`mask_centroid`);
2. it builds the world model's state: the context window from ``("push", "pixels")`` /
   ``("push", "action")``, c from the support set (given at construction, set with
   :meth:`~VisualMPCPolicy.set_support`, or grown online from the episode's own pushes), and the goal
   image ``"goal_pixels"``;
3. it runs :class:`~evf_rl.modules.planners.cem.VisualCEMPlanner` through a
   :class:`~evf_rl.envs.video_model_env.VideoModelEnv` whose pushes start where a pusher disc
   would first touch the object's pixel mask (:class:`MaskPushStart`, a ray cast in the image);
4. it writes the first push of the plan, in the library's push-action unit
   (``[direction / pi, offset / MAX_PUSH_OFFSET]``, the env's own), under ``"action"``.

The warm start (the shifted previous plan) and the online support reset at an episode start, read
from ``"is_init"`` (TorchRL's :class:`~torchrl.envs.transforms.InitTracker`), so the policy runs
unchanged in ``env.rollout`` and in a TorchRL ``Collector``. A batched observation (``SerialEnv`` /
``ParallelEnv``) is planned element by element, each with its own warm start and support set.

Nothing here reads simulator state, with two labelled exceptions, both upper bounds: the **oracle**
world model's c is the object's true hidden properties by definition, read from the privileged
observations ``"object_properties"`` and ``"object_pose"``; and :meth:`VisualMPCPolicy.simulator_ceiling`
plans with the simulator itself (:class:`~evf_rl.envs.simulator_model_env.SimulatorModelEnv`) from
the privileged ``"sim_state"`` / ``"sim_pushed"`` / ``"object_id"``.

Reference: EVF paper §Real World Pushing (visual MPC with CEM: 200 samples refit to the best 10,
pixel-wise L2 to the goal with the arm masked, replanning after every push).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

from evf_rl.envs.objects import catalogue as get_catalogue
from evf_rl.envs.pushing import (
    FRAMES_PER_PUSH,
    MAX_PUSH_OFFSET,
    VIEW_SIZE,
)
from evf_rl.envs.simulator_model_env import SimulatorModelEnv
from evf_rl.envs.rewards import RewardFn, resolve_reward
from evf_rl.envs.video_model_env import VideoModelEnv
from evf_rl.modules.planners.cem import VisualCEMPlanner
from evf_rl.modules.planners.experience import SupportSet, resize_frames
from evf_rl.modules.planners.perception import MaskPushStart, mask_centroid, object_mask
from evf_rl.utils.pixels import downsample_mask, to_float_pixels

__all__ = ["MaskPushStart", "VisualMPCPolicy", "mask_centroid", "object_mask"]


class VisualMPCPolicy(TensorDictModuleBase):
    """Visual MPC with a learned world model, as a TensorDict policy for :class:`~evf_rl.envs.PushingEnv`.

    Args:
        world_model: an ``EVFWorldModel`` (EVF, SAVP or the oracle); ``None`` with ``simulator``.
        support: EVF's support set: ``pixels [M, T_s, 3, S', S']`` (uint8 or float; ``S'`` a multiple
            of the model's size), or ``(pixels, actions [M, T_s, 4])`` for a model that reads support
            actions. ``None``: no support (c = 0, the prior's mean) until :meth:`set_support` or online
            experience gives one.
        online_support: grow the support set with the episode's own executed pushes (the last
            ``support_length`` frames of each; the set restarts at every episode start).
        max_support: keep at most this many videos (the most recent; None: all).
        support_length: frames per online support video (default: the model's training support
            length is unknown to the policy, so 10, the ``cpu`` preset's).
        planning_horizon, num_candidates, top_k, optim_steps: CEM settings (paper: 200 samples, top 10).
        noise_beta, keep_elites_frac, momentum, include_mean: iCEM options (see :class:`VisualCEMPlanner`).
        candidate_batch: imagine the candidates in chunks of this many (``None``: all): same plans, less memory.
        noop_check: also score not pushing (the model imagining a still pusher for one push; the
            simulator: the observed frame) and write ``stop_key`` True where the chosen push is
            predicted to end farther from the goal than staying put (e.g. to end an episode: every
            action is a ~5 cm push). ``stop_key`` is also True, whatever ``noop_check``, where the
            object is not in view (its pixel mask is empty, e.g. pushed out of the frame): a learned
            model has nothing to plan from, so the action written there (zeros) must not be executed.
        execute: ``"mean"`` runs the elite mean's first push (as TorchRL's CEM), ``"best"`` the best
            sampled plan's, ``"better"`` (default) whichever of the two the model scores higher (the
            elite mean of candidates that straddle the direction's wrap at ±pi points elsewhere).
        cost: the planner's objective for the last frame of each push against the goal: ``"pixel"``
            (the paper's masked pixel L2), ``"moments"`` (the object's position and orientation from
            image moments, which a faint drawing cannot lower; :mod:`~evf_rl.envs.rewards`) or a
            callable ``reward(pred, goal, pusher_mask, goal_mask) -> [..., 1]``.
        z_mode: the latent during imagination (``"zero"``: the prior mean).
        seed: seeds the planner's samples (re-seeded with ``seed + episode`` at each episode start).
        device: where the model runs (default: the model's device).
        push_key, pixels_key, pusher_mask_key, pusher_pos_key, goal_key, is_init_key, action_key,
        stop_key: observation and output keys.
        properties_key, object_pose_key: the oracle's privileged observations.
        simulator: a :class:`~evf_rl.envs.simulator_model_env.SimulatorModelEnv` to plan with instead of
            a world model (privileged; see :meth:`simulator_ceiling`).
        catalogue: the catalogue whose ``object_id`` the simulator reads (simulator only).

    Examples:
        >>> from torchrl.envs import TransformedEnv, InitTracker
        >>> from evf_rl.envs import PushingEnv
        >>> from evf_rl.modules import make_world_model
        >>> env = TransformedEnv(PushingEnv(image_size=32, seed=0), InitTracker())
        >>> wm = make_world_model("savp", action_dim=4, image_size=32, ngf=4, z_dim=2, nef=8)
        >>> policy = VisualMPCPolicy(wm, planning_horizon=1, num_candidates=8, top_k=2, optim_steps=1)
        >>> env.rollout(2, policy)["action"].shape
        torch.Size([2, 2])
    """

    def __init__(
        self,
        world_model: torch.nn.Module | None = None,
        *,
        support: torch.Tensor | tuple[torch.Tensor, torch.Tensor | None] | None = None,
        online_support: bool = False,
        max_support: int | None = None,
        support_length: int = 10,
        planning_horizon: int = 2,
        num_candidates: int = 200,
        top_k: int = 10,
        optim_steps: int = 3,
        noise_beta: float = 0.0,
        keep_elites_frac: float = 0.0,
        momentum: float = 0.0,
        include_mean: bool = False,
        candidate_batch: int | None = None,
        execute: Literal["mean", "best", "better"] = "better",
        noop_check: bool = False,
        cost: str | RewardFn = "pixel",
        z_mode: Literal["zero", "sample"] = "zero",
        seed: int = 0,
        device: torch.device | str | None = None,
        push_key: NestedKey = "push",
        pixels_key: NestedKey = "pixels",
        pusher_mask_key: NestedKey = "pusher_mask",
        pusher_pos_key: NestedKey = "pusher_pos",
        stop_key: NestedKey = "mpc_stop",
        goal_key: NestedKey = "goal_pixels",
        is_init_key: NestedKey = "is_init",
        action_key: NestedKey = "action",
        properties_key: NestedKey = "object_properties",
        object_pose_key: NestedKey = "object_pose",
        simulator: EnvBase | None = None,
        catalogue: str = "omnipush-sim",
    ) -> None:
        super().__init__()
        if (world_model is None) == (simulator is None):
            raise ValueError("VisualMPCPolicy: pass exactly one of world_model and simulator")
        if execute not in ("mean", "best", "better"):
            raise ValueError(f"execute: expected 'mean', 'best' or 'better', got {execute!r}")
        self.wm, self.simulator, self.catalogue = world_model, simulator, catalogue
        if simulator is not None:
            self.device = torch.device("cpu")
            self.kind, self.image_size = "simulator", simulator.image_size
        else:
            self.device = torch.device(device) if device is not None else next(world_model.parameters()).device
            self.kind = getattr(world_model, "kind", "evf" if world_model.context_dim > 0 else "savp")
            if getattr(world_model, "oracle_properties", "true") == "look-alike":
                raise ValueError("VisualMPCPolicy: the oracle's look-alike control reads the mean properties of the "
                                 "object's look-alike group, which PushingEnv does not observe; plan with another oracle")
            self.image_size = world_model.image_size
        self.supports = SupportSet(self.image_size, reads_actions=bool(getattr(world_model, "support_action", False)),
                                   max_support=max_support, length=support_length)
        self.execute, self.seed, self.noop_check = execute, seed, noop_check
        self.reward_fn = resolve_reward(cost)
        self.choices = {"elite_mean": 0, "best_sample": 0}  # which plan was executed, over all calls
        self.out_of_view = 0  # observations without the object in view (no plan: stop_key True), over all calls
        self.online_support = online_support
        self.keys = {"push": push_key, "pixels": pixels_key, "pusher_mask": pusher_mask_key, "goal": goal_key,
                     "is_init": is_init_key, "action": action_key, "properties": properties_key,
                     "object_pose": object_pose_key, "pusher_pos": pusher_pos_key, "stop": stop_key}
        self.in_keys = [unravel_key((push_key, pixels_key)), unravel_key((push_key, action_key)),
                        unravel_key(pixels_key), unravel_key(goal_key)]
        self.out_keys = [action_key, stop_key]
        self.start_fn = MaskPushStart()
        self.still_env = None
        if simulator is not None:
            self.model_env = simulator
            simulator.reward_fn = self.reward_fn  # the simulator plans with the same objective
            self._sim_object: int | None = None
        else:
            self.model_env = VideoModelEnv(world_model, start_fn=self.start_fn, max_offset=MAX_PUSH_OFFSET,
                                           z_mode=z_mode, device=self.device, reward=self.reward_fn,
                                           generator=torch.Generator(device=self.device).manual_seed(seed))
            if noop_check:  # the same model imagining a still pusher: its own cost of not pushing
                self.still_env = VideoModelEnv(world_model, action_mode="frame", z_mode="zero", device=self.device,
                                               reward=self.reward_fn)
        self._last_reset: TensorDict | None = None
        self.planner = VisualCEMPlanner(self.model_env, planning_horizon=planning_horizon, optim_steps=optim_steps,
                                        num_candidates=num_candidates, top_k=top_k, noise_beta=noise_beta,
                                        keep_elites_frac=keep_elites_frac, momentum=momentum,
                                        include_mean=include_mean, candidate_batch=candidate_batch, seed=seed)
        self._given_support = self._as_support(support)
        self._state: dict[int, dict] = {}  # per batch element: warm start, online support, episode count
        self.last_imagined: torch.Tensor | None = None  # float [*B, 3, S, S]: the chosen push's imagined last frame
        self.last_imagined_reward: torch.Tensor | None = None

    @classmethod
    def simulator_ceiling(cls, *, catalogue: str = "omnipush-sim", image_size: int = 32,
                          render_size: int | None = None, **kwargs) -> VisualMPCPolicy:
        """The simulator-as-model ceiling: the same MPC loop, planning with the simulator itself.

        Privileged: each candidate push is simulated from the real env's physics state
        (``"sim_state"``, ``"sim_pushed"``, the object from ``"object_id"``), so only the model differs
        from visual MPC with a learned model.

        Args:
            catalogue: the catalogue of the env's ``object_id``.
            image_size: size of the frames scored against the goal.
            render_size: rendering size (a multiple of ``image_size``; default ``image_size``).
            **kwargs: the planner settings of the constructor.
        """
        spec = get_catalogue(catalogue).objects[0]
        sim = SimulatorModelEnv(spec, image_size=image_size, render_size=render_size)
        return cls(None, simulator=sim, catalogue=catalogue, **kwargs)

    # ------------------------------------------------------------------ support set
    def _as_support(self, support) -> tuple[torch.Tensor, torch.Tensor | None] | None:
        if support is not None and self.wm is None:
            raise ValueError("support: the simulator ceiling takes no support set")
        return self.supports.prepare(support)

    def set_support(self, support) -> None:
        """Replaces the support set given at construction (``pixels`` or ``(pixels, actions)``)."""
        self._given_support = self._as_support(support)

    def reset(self) -> None:
        """Forgets every episode's warm start and online support (``is_init`` does it per episode)."""
        self._state.clear()
        self.planner.reset_plan()

    def support_size(self, index: int = 0) -> int:
        """Videos in batch element ``index``'s support set now."""
        support = self._support(self._state.get(index, {}))
        return 0 if support is None else int(support[0].shape[0])

    def _support(self, state: dict) -> tuple[torch.Tensor, torch.Tensor | None] | None:
        return self.supports.join(self._given_support, state.get("online", []))

    # ------------------------------------------------------------------ helpers
    def _resize(self, pixels: torch.Tensor) -> torch.Tensor:
        return resize_frames(pixels, self.image_size)

    def _context(self, td: TensorDictBase, state: dict, frames: torch.Tensor) -> torch.Tensor | None:
        wm = self.wm
        if wm is None or wm.context_dim == 0:
            return None
        if getattr(wm, "context_source", "encoder") == "oracle":  # privileged by definition
            k = self.keys
            missing = [key for key in (k["properties"], k["object_pose"]) if key not in td.keys(True, True)]
            if missing:
                raise KeyError(f"VisualMPCPolicy: the oracle's c needs the privileged observations {missing}")
            batch = TensorDict({wm.properties_key: td.get(k["properties"]).float().reshape(1, -1),
                                wm.object_pose_key: td.get(k["object_pose"]).float().reshape(1, 1, 3)}, [1])
            return wm.oracle_context(batch.to(self.device))[0]
        support = self._support(state)
        if support is None:
            return torch.zeros(wm.context_dim, device=self.device)  # no experience: the prior's mean
        query = frames[None].to(self.device) if getattr(wm, "context_query", False) else None
        if query is None and state.get("context") is not None and state.get("context_n") == support[0].shape[0]:
            return state["context"]
        pixels, action = support
        action = None if not getattr(wm, "support_action", False) else action[None].to(self.device)
        c = wm.encode_context(pixels[None].to(self.device), action, query)[0][0]
        state["context"], state["context_n"] = c, support[0].shape[0]
        return c

    def _record(self, state: dict, push: TensorDictBase) -> None:
        """Adds the executed push (the observation's ``push`` entry) to the online support set."""
        video = self.supports.record(push.get(self.keys["pixels"]), push.get(self.keys["action"]))
        if video is not None:
            state.setdefault("online", []).append(video)

    # ------------------------------------------------------------------ planning
    @torch.no_grad()
    def _plan_one(self, td: TensorDictBase, index: int
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        k = self.keys
        _check_keys(td, self.in_keys)
        init = td.get(k["is_init"], None)
        state = self._state.get(index)
        if state is None or (init is not None and bool(init.reshape(-1)[0])):
            episodes = 0 if state is None else state["episodes"] + 1
            state = self._state[index] = {"episodes": episodes, "prev_mean": None, "online": []}
            self.planner.set_seed(self.seed + 1000 * index + episodes)
        elif self.online_support:
            self._record(state, td.get(k["push"]))
        if self.simulator is not None:
            start = self._simulator_start(td)
        else:
            mask = object_mask(td.get(k["pixels"]), td.get(k["pusher_mask"], None))
            if not bool(mask.any()):  # the object left the view: a learned model has nothing to plan from
                self.out_of_view += 1
                frame = to_float_pixels(self._resize(td.get(k["pixels"]))).float().to(self.device)
                return (torch.zeros(2, device=self.device), frame, torch.zeros(1, device=self.device),
                        torch.tensor([True]))
            start = self._model_start(td, state, mask)
        self.planner._prev_mean = state["prev_mean"]
        self.planner(start)
        state["prev_mean"] = self.planner._prev_mean
        plans = torch.stack([self.planner.last_plan, self.planner.last_best_plan])  # [2, T, 2]
        roll = self.planner.imagine(start.exclude(self.planner.action_key).expand(2).clone(), plans)
        returns = roll["next", "reward"].reshape(2, -1).sum(-1)
        choice = {"mean": 0, "best": 1, "better": int(returns.argmax())}[self.execute]
        self.choices["elite_mean" if choice == 0 else "best_sample"] += 1
        reward = roll["next", "reward"][choice, 0]
        stop = torch.tensor([False])
        if self.noop_check:
            stop = torch.tensor([float(reward.sum()) < self._still_reward(td)])
        return plans[choice, 0], roll["next", "pixels"][choice, 0].float(), reward, stop

    @torch.no_grad()
    def imagine(self, tensordict: TensorDictBase, actions: torch.Tensor) -> TensorDict:
        """What the model imagines each of ``actions`` does from this observation: for inspecting a plan.

        The start is built as for planning (context window, c from the current support set or the
        oracle's observations, push starts on the observed mask, the goal image), but nothing of the
        policy's episode state changes: no warm start, no online support is recorded.

        Args:
            tensordict: one observation of the env (batch ``[]``), with the policy's ``in_keys``.
            actions: ``[N, 2]`` pushes (one each) or ``[N, H, 2]`` plans, in the env's push unit.

        Returns:
            TensorDict ``[N]``: ``"pixels"`` ``[3, S, S]`` the imagined frame at the end of the plan
            (float in [0, 1]; the simulator: its rendering) and ``"reward"``, the summed predicted
            reward (the planner's objective, ``cost``).
        """
        if tensordict.batch_dims:
            raise ValueError(f"imagine: one observation (batch []), got batch {list(tensordict.batch_size)}")
        _check_keys(tensordict, self.in_keys)
        plans = actions[:, None] if actions.ndim == 2 else actions
        if plans.ndim != 3 or plans.shape[-1] != 2:
            raise ValueError(f"imagine: actions must be [N, 2] or [N, H, 2], got {list(actions.shape)}")
        state = dict(self._state.get(0, {}))  # a copy: a context computed here is not cached for planning
        saved = self._last_reset
        start = self._simulator_start(tensordict) if self.simulator is not None else self._model_start(tensordict,
                                                                                                       state)
        self._last_reset = saved
        n = plans.shape[0]
        roll = self.planner.imagine(start.exclude(self.planner.action_key).expand(n).clone(),
                                    plans.to(self.device).float())
        return TensorDict({"pixels": to_float_pixels(roll["next", "pixels"][:, -1]).float().cpu(),
                           "reward": roll["next", "reward"].reshape(n, -1).sum(-1).cpu()}, [n])

    def _still_reward(self, td: TensorDictBase) -> float:
        """The predicted reward of not pushing for one push (the simulator: the observed frame's)."""
        k = self.keys
        if self.still_env is None:  # the simulator: the scene stays as observed
            frame = to_float_pixels(self._resize(td.get(k["pixels"])))
            goal = to_float_pixels(self._resize(td.get(k["goal"])))
            mask = td.get(k["pusher_mask"])
            mask = downsample_mask(mask, mask.shape[-1] // self.image_size)
            return float(self.reward_fn(frame, goal, mask.bool()).sum())
        env = self.still_env
        cur = env.reset(self._last_reset)
        xy = td.get(k["pusher_pos"]).float().reshape(2).to(self.device) / (VIEW_SIZE / 2)
        still = torch.cat([xy.clamp(-1, 1), torch.zeros(2, device=self.device)])
        reward = 0.0
        for _ in range(FRAMES_PER_PUSH):
            cur.set("action", still)
            cur = env.step(cur)
            reward = float(cur.get(("next", "reward")).sum())
            cur = step_mdp(cur, keep_other=True)
        return reward

    def _simulator_start(self, td: TensorDictBase) -> TensorDictBase:
        missing = [key for key in ("sim_state", "sim_pushed", "object_id") if key not in td.keys()]
        if missing:
            raise KeyError(f"VisualMPCPolicy.simulator_ceiling: needs the privileged observations {missing}")
        oid = int(td.get("object_id"))
        if oid != self._sim_object:
            self.simulator.set_object(get_catalogue(self.catalogue).objects[oid])
            self._sim_object = oid
        goal = self._resize(td.get(self.keys["goal"]))
        return self.simulator.reset(TensorDict({"sim_state": td.get("sim_state"), "sim_pushed": td.get("sim_pushed"),
                                                "goal_pixels": goal}, []))

    def _context_window(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The model's context frames and actions: the last frames of the observed push, padded with its first."""
        push, tc = td.get(self.keys["push"]), self.wm.context_frames
        frames, actions = push.get(self.keys["pixels"]), push.get(self.keys["action"])
        if frames.shape[0] < tc:  # pad with the first frame (a still start)
            frames = torch.cat([frames[:1].expand(tc - frames.shape[0], *frames.shape[1:]), frames])
            actions = torch.cat([actions[:1].expand(tc - actions.shape[0], -1), actions])
        return self._resize(frames[-tc:]), actions[-tc:].float()

    @torch.no_grad()
    def context(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """The c ``[Dc]`` this policy plans with from one observation (batch ``[]``), for inspection.

        EVF's encoding of the current support set (with the context window, for an encoder that reads
        the query's frames); zeros without a support set; the oracle's true properties; None for a model
        without c (SAVP) and the simulator. The episode state is left alone, as by :meth:`imagine`.
        """
        if tensordict.batch_dims:
            raise ValueError(f"context: one observation (batch []), got batch {list(tensordict.batch_size)}")
        if self.wm is None:
            return None
        _check_keys(tensordict, self.in_keys)
        return self._context(tensordict, dict(self._state.get(0, {})), self._context_window(tensordict)[0])

    def _model_start(self, td: TensorDictBase, state: dict, mask: torch.Tensor | None = None) -> TensorDictBase:
        k = self.keys
        frames, actions = self._context_window(td)
        if mask is None:
            mask = object_mask(td.get(k["pixels"]), td.get(k["pusher_mask"], None))
        centre = self.start_fn.observe(mask)
        goal = self._resize(td.get(k["goal"]))
        reset = TensorDict({"context_pixels": frames, "context_action": actions, "goal_pixels": goal,
                            "push_centre": centre.float()}, []).to(self.device)
        context = self._context(td, state, frames)
        if context is not None:
            reset["context"] = context
        self._last_reset = reset
        return self.model_env.reset(reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Plans one push for every batch element of ``tensordict`` and writes ``action_key``."""
        bs = tensordict.batch_size
        flat = tensordict.reshape(-1) if len(bs) else tensordict.unsqueeze(0)
        actions, frames, rewards, stops = [], [], [], []
        for i in range(flat.shape[0]):
            a, f, r, stop = self._plan_one(flat[i], i)
            actions.append(a), frames.append(f), rewards.append(r), stops.append(stop)
        out_device = tensordict.device if tensordict.device is not None else torch.device("cpu")
        action = torch.stack(actions).to(out_device).reshape(*bs, -1)
        self.last_imagined = torch.stack(frames).cpu().reshape(*bs, *frames[0].shape)
        self.last_imagined_reward = torch.stack(rewards).cpu().reshape(*bs, -1)
        tensordict.set(self.keys["action"], action)
        tensordict.set(self.keys["stop"], torch.stack(stops).reshape(*bs, 1).to(out_device))
        return tensordict


def _check_keys(td: TensorDictBase, keys: Sequence[NestedKey]) -> None:
    missing = [k for k in keys if k not in td.keys(True, True)]
    if missing:
        raise KeyError(f"VisualMPCPolicy: missing observation keys {missing} (an env with PushingEnv's "
                       f"observations is needed; got {sorted(map(str, td.keys(True, True)))})")
