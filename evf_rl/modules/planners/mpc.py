"""Visual model-predictive control as a TensorDict policy: ``PushingEnv.rollout(n, VisualMPCPolicy(...))``.

:class:`VisualMPCPolicy` turns an observation of the real env (:class:`~evf_rl.envs.PushingEnv`, or
anything with its keys) into one push action, from images alone. It composes three parts:

* the **planner**, :class:`~evf_rl.modules.planners.CEMSettings` (the paper's CEM by default), which
  builds the :class:`~evf_rl.modules.planners.VisualCEMPlanner`;
* the **support set**, :class:`~evf_rl.modules.planners.SupportSet` (the videos given, and the
  episode's own pushes with ``online=True``), kept per env;
* the **context**, :class:`~evf_rl.modules.planners.PlanningContext`: how c is obtained (the encoder
  of the support set, the oracle's privileged observations, or none).

Each replan:

1. finds the object in the observed frame (:func:`object_mask`, the robot's pusher masked out);
2. builds the world model's start state: the context window from ``("push", "pixels")`` /
   ``("push", "action")``, c, and the goal image ``"goal_pixels"``; the context frames are run (the
   recurrent warm-up) once per env, and the start state is broadcast to every candidate;
3. runs the planner through a :class:`~evf_rl.envs.video_model_env.VideoModelEnv` whose pushes start
   where a pusher disc would first touch the object's pixel mask (:class:`MaskPushStart`);
4. writes the first push of the chosen plan, in the library's push-action unit
   (``[direction / pi, offset / MAX_PUSH_OFFSET]``), under ``"action"``.

A batched observation (``SerialEnv`` / ``ParallelEnv``, or any batch ``[B]``) is planned in **one**
planner call: every env keeps its own warm start (the shifted previous plan), support set, c and
random stream (seeded ``seed + 1000 * env + episode``), so an env's plan is the one it gets planned
alone. The per-env state restarts at an episode start, read from ``"is_init"`` (TorchRL's
:class:`~torchrl.envs.transforms.InitTracker`), so the policy runs unchanged in ``env.rollout`` and
in a TorchRL ``Collector``.

Nothing here reads simulator state, with two labelled exceptions, both upper bounds: the **oracle**
world model's c is the object's true hidden properties by definition, read from the privileged
observations ``"object_properties"`` and ``"object_pose"``; and :meth:`VisualMPCPolicy.simulator_ceiling`
plans with the simulator itself (:class:`~evf_rl.envs.simulator_model_env.SimulatorModelEnv`) from
the privileged ``"sim_state"`` / ``"sim_pushed"`` / ``"object_id"`` (env by env: one simulated object).

Reference: EVF paper §Real World Pushing (visual MPC with CEM: 200 samples refit to the best 10,
pixel-wise L2 to the goal with the arm masked, replanning after every push).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from evf_rl.envs.objects import catalogue as get_catalogue
from evf_rl.envs.pushing import FRAMES_PER_PUSH, MAX_PUSH_OFFSET, VIEW_SIZE
from evf_rl.envs.rewards import RewardFn, resolve_reward
from evf_rl.envs.simulator_model_env import SimulatorModelEnv
from evf_rl.envs.video_model_env import VideoModelEnv
from evf_rl.modules.planners.experience import Support, SupportSet, resize_frames
from evf_rl.modules.planners.perception import MaskPushStart, mask_centroid, object_mask
from evf_rl.modules.planners.planning_context import PlanningContext
from evf_rl.modules.planners.settings import CEMSettings, MPCKeys, policy_parts
from evf_rl.utils.pixels import downsample_mask, to_float_pixels

__all__ = ["MaskPushStart", "VisualMPCPolicy", "mask_centroid", "object_mask"]

@dataclass
class _EnvState:
    """One env's planning state: its episode count, random stream, warm start and cached c."""

    episodes: int
    generator: torch.Generator
    prev_mean: torch.Tensor | None = None
    context_cache: dict = field(default_factory=dict)


class VisualMPCPolicy(TensorDictModuleBase):
    """Visual MPC with a learned world model, as a TensorDict policy for :class:`~evf_rl.envs.PushingEnv`.

    Args:
        world_model: an ``EVFWorldModel`` (EVF, SAVP or the oracle); ``None`` with ``simulator``.
        planner: the search, :class:`CEMSettings` (default: the paper's CEM, 200 candidates refit to
            the best 10, 3 iterations, a horizon of 2 pushes, ``execute="better"``).
        support: EVF's support set: a :class:`SupportSet`, or its given videos ``pixels
            [M, T_s, 3, S', S']`` (``S'`` a multiple of the model's size) or ``(pixels, actions
            [M, T_s, 4])`` for a model that reads support actions. ``None``: none (c = 0, the prior's
            mean) until :meth:`set_support` gives one.
        context: how c is obtained, :class:`PlanningContext` (default: as the world model says).
        cost: the objective for the last frame of each push against the goal: ``"pixel"`` (the
            paper's masked pixel L2), ``"moments"`` (the object's position and orientation from image
            moments; :mod:`~evf_rl.envs.rewards`) or ``reward(pred, goal, pusher_mask, goal_mask) -> [..., 1]``.
        noop_check: also score not pushing (the model imagining a still pusher for one push; the
            simulator: the observed frame) and write ``keys.stop`` True where the chosen push is
            predicted to end farther from the goal than staying put. ``keys.stop`` is also True,
            whatever ``noop_check``, where the object is not in view (an empty pixel mask): a learned
            model has nothing to plan from, so the action written there (zeros) must not be executed.
        latent_exploration: the exploration type the model imagines under (TorchRL's
            ``set_exploration_type``): ``DETERMINISTIC`` (default: every latent at its mean, the prior's
            z = 0) or ``RANDOM`` (a fresh prior draw per imagined frame, from one stream for the batch).
        seed: seeds each env's candidate stream (``seed + 1000 * env + episode`` at each episode start).
        keys: the observation and output keys, :class:`MPCKeys`.
        compile: ``torch.compile`` the world model's imagination step (:class:`VideoModelEnv`'s
            ``compile``): faster replans after a compilation of minutes on a CPU.
        device: where the model runs; must be the model's (default).
        simulator: a :class:`~evf_rl.envs.simulator_model_env.SimulatorModelEnv` to plan with instead of
            a world model (privileged; see :meth:`simulator_ceiling`).
        catalogue: the catalogue whose ``object_id`` the simulator reads (simulator only).
        **options: the flat options of evf-rl 0.1, each mapped to its part: any field of
            :class:`CEMSettings` (``planning_horizon=1``), ``online_support`` / ``max_support`` /
            ``support_length`` (:class:`SupportSet`), ``<name>_key`` (:class:`MPCKeys`), and
            ``properties_key`` / ``object_pose_key`` (:class:`PlanningContext`).

    Examples:
        >>> from torchrl.envs import TransformedEnv, InitTracker
        >>> from evf_rl.envs import PushingEnv
        >>> from evf_rl.modules import make_world_model
        >>> env = TransformedEnv(PushingEnv(image_size=32, seed=0), InitTracker())
        >>> wm = make_world_model("savp", action_dim=4, image_size=32, ngf=4, z_dim=2, nef=8)
        >>> settings = CEMSettings(planning_horizon=1, num_candidates=8, top_k=2, optim_steps=1)
        >>> policy = VisualMPCPolicy(wm, planner=settings)
        >>> env.rollout(2, policy)["action"].shape
        torch.Size([2, 2])

    Reference: EVF §Real World Pushing.
    """

    def __init__(
        self,
        world_model: torch.nn.Module | None = None,
        *,
        planner: CEMSettings | None = None,
        support: SupportSet | torch.Tensor | Support | None = None,
        context: PlanningContext | None = None,
        cost: str | RewardFn = "pixel",
        noop_check: bool = False,
        latent_exploration: ExplorationType = ExplorationType.DETERMINISTIC,
        seed: int = 0,
        keys: MPCKeys | None = None,
        compile: bool = False,
        device: torch.device | str | None = None,
        simulator: EnvBase | None = None,
        catalogue: str = "omnipush-sim",
        **options: Any,
    ) -> None:
        super().__init__()
        if (world_model is None) == (simulator is None):
            raise ValueError("VisualMPCPolicy: pass exactly one of world_model and simulator")
        planner, support, context, keys = policy_parts(planner, support, context, keys, options)
        self.wm, self.simulator, self.catalogue = world_model, simulator, catalogue
        self.kind = "simulator" if simulator is not None else getattr(
            world_model, "kind", "evf" if world_model.context_dim > 0 else "savp")
        self.image_size = simulator.image_size if simulator is not None else world_model.image_size
        model_device = torch.device("cpu") if simulator is not None else next(world_model.parameters()).device
        if device is not None and torch.device(device) != model_device:
            raise ValueError(f"device: the model is on {model_device}, got device={device!r}; move the model")
        self.planning_context = context.bind(world_model)
        if support.has_videos and world_model is None:
            raise ValueError("support: the simulator ceiling takes no support set")
        self.support = support.bind(image_size=self.image_size, reads_actions=self.planning_context.reads_support_action)
        self.settings, self.keys = planner, keys
        self.execute, self.seed, self.noop_check = planner.execute, seed, noop_check
        self.latent_exploration = latent_exploration
        self.reward_fn = resolve_reward(cost)
        self.choices = {"elite_mean": 0, "best_sample": 0}  # which plan was executed, over all calls
        self.out_of_view = 0  # observations without the object in view (no plan: stop True), over all calls
        self.in_keys = [unravel_key((keys.push, keys.pixels)), unravel_key((keys.push, keys.action)),
                        unravel_key(keys.pixels), unravel_key(keys.goal)]
        self.out_keys = [keys.action, keys.stop]
        self.start_fn = MaskPushStart()
        self.still_env = None
        if simulator is not None:
            self.model_env = simulator
            simulator.reward_fn = self.reward_fn  # the simulator plans with the same objective
            self._sim_object: int | None = None
        else:
            self.model_env = VideoModelEnv(world_model, start_fn=self.start_fn, max_offset=MAX_PUSH_OFFSET,
                                           device=model_device, reward=self.reward_fn, compile=compile,
                                           generator=torch.Generator(device=model_device).manual_seed(seed))
            if noop_check:  # the same model imagining a still pusher: its own cost of not pushing
                self.still_env = VideoModelEnv(world_model, action_mode="frame", device=model_device,
                                               reward=self.reward_fn)
        self._last_reset: TensorDict | None = None
        self.planner = planner.build(self.model_env, seed=seed)
        self._state: dict[int, _EnvState] = {}  # per env of the batch
        self.last_imagined: torch.Tensor | None = None  # float [*B, 3, S, S]: the chosen push's imagined last frame
        self.last_imagined_reward: torch.Tensor | None = None

    @classmethod
    def simulator_ceiling(cls, *, catalogue: str = "omnipush-sim", image_size: int = 32,
                          render_size: int | None = None, **kwargs: Any) -> VisualMPCPolicy:
        """The simulator-as-model ceiling: the same MPC loop, planning with the simulator itself.

        Privileged: each candidate push is simulated from the real env's physics state
        (``"sim_state"``, ``"sim_pushed"``, the object from ``"object_id"``), so only the model differs
        from visual MPC with a learned model.

        Args:
            catalogue: the catalogue of the env's ``object_id``.
            image_size: size of the frames scored against the goal.
            render_size: rendering size (a multiple of ``image_size``; default ``image_size``).
            **kwargs: the constructor's other arguments (``planner``, ``cost``, ...).
        """
        spec = get_catalogue(catalogue).objects[0]
        sim = SimulatorModelEnv(spec, image_size=image_size, render_size=render_size)
        return cls(None, simulator=sim, catalogue=catalogue, **kwargs)

    @property
    def device(self) -> torch.device:
        """Where the model runs (the world model's parameters; the simulator: the CPU)."""
        return torch.device("cpu") if self.wm is None else next(self.wm.parameters()).device

    # ------------------------------------------------------------------ support set and episodes
    def set_support(self, support: torch.Tensor | Support | None, index: int | None = None) -> None:
        """Replaces the given support videos (``pixels`` or ``(pixels, actions)``) of every env, or of env ``index``."""
        if support is not None and self.wm is None:
            raise ValueError("support: the simulator ceiling takes no support set")
        self.support.set_given(support, index)

    def reset(self) -> None:
        """Forgets every env's warm start, random stream and online support (``is_init`` does it per env)."""
        self._state.clear()
        self.support.clear()
        self.planner.reset_plan()

    def support_size(self, index: int = 0) -> int:
        """Videos in env ``index``'s support set now."""
        return self.support.size(index)

    def _begin(self, obs: TensorDictBase, index: int) -> None:
        """Env ``index``'s episode bookkeeping: a fresh state at an episode start, else its push recorded."""
        init = obs.get(self.keys.is_init, None)
        state = self._state.get(index)
        if state is None or (init is not None and bool(init.reshape(-1)[0])):
            episodes = 0 if state is None else state.episodes + 1
            generator = torch.Generator().manual_seed(self.seed + 1000 * index + episodes)
            self._state[index] = _EnvState(episodes, generator)
            self.support.start_episode(index)
        else:
            push = obs.get(self.keys.push)
            self.support.observe(index, push.get(self.keys.pixels), push.get(self.keys.action))

    # ------------------------------------------------------------------ planning
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Plans one push for every env of ``tensordict`` (batch ``[]`` or ``[*B]``) and writes ``keys.action``."""
        bs = tensordict.batch_size
        flat = tensordict.reshape(-1) if len(bs) else tensordict.unsqueeze(0)
        _check_keys(flat, self.in_keys)
        with torch.no_grad(), set_exploration_type(self.latent_exploration):
            for i in range(flat.shape[0]):
                self._begin(flat[i], i)
            action, frame, reward, stop = self._plan_batch(flat)
        out_device = tensordict.device if tensordict.device is not None else torch.device("cpu")
        self.last_imagined = frame.cpu().reshape(*bs, *frame.shape[1:])
        self.last_imagined_reward = reward.cpu().reshape(*bs, -1)
        tensordict.set(self.keys.action, action.to(out_device).reshape(*bs, -1))
        tensordict.set(self.keys.stop, stop.cpu().reshape(*bs, 1).to(out_device))
        return tensordict

    def _plan_batch(self, flat: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """``(action [B, 2], imagined frame [B, 3, S, S], reward [B, 1], stop [B])`` for the envs of ``flat``."""
        k, B, dev = self.keys, flat.shape[0], self.device
        action = torch.zeros(B, 2, device=dev)
        frame = to_float_pixels(resize_frames(flat.get(k.pixels), self.image_size)).float().to(dev)
        reward = torch.zeros(B, 1, device=dev)
        stop = torch.ones(B, dtype=torch.bool)
        if self.simulator is not None:  # env by env (lazily: the simulator holds one object at a time)
            groups = (([i], self._simulator_start(flat[i]).unsqueeze(0)) for i in range(B))
        else:
            masks = object_mask(flat.get(k.pixels), flat.get(k.pusher_mask, None))  # [B, 1, H, W]
            rows = [i for i, seen in enumerate(masks.flatten(1).any(-1).tolist()) if seen]
            self.out_of_view += B - len(rows)  # the object left the view: nothing to plan from
            groups = [(rows, self._model_start(flat[rows], rows, masks[rows]))] if rows else []
        for rows, start in groups:
            index = torch.tensor(rows)
            action[index], frame[index], reward[index], stop[index] = self._search(start, rows, flat[rows])
        return action, frame, reward, stop

    def _search(self, start: TensorDictBase, rows: Sequence[int], obs: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """One planner call for the envs ``rows`` (start states ``[b]``): their pushes, frames, rewards, stops."""
        states = [self._state[i] for i in rows]
        mean = torch.stack([self.planner.initial_mean(s.prev_mean, device=self.device) for s in states])
        result = self.planner.search(start, initial_mean=mean, generator=[s.generator for s in states])
        for state, plan in zip(states, result.mean):
            state.prev_mean = plan
        plans = torch.stack([result.mean, result.best_action], 1)  # [b, 2, T, 2]: the elite mean, the best sample
        returns, first = self.planner.evaluate(start, plans)  # [b, 2], the first push's "next" [b, 2]
        b = len(rows)
        choice = {"mean": torch.zeros(b, dtype=torch.long), "best": torch.ones(b, dtype=torch.long),
                  "better": returns.argmax(-1).cpu()}[self.execute]
        self.choices["best_sample"] += int(choice.sum())
        self.choices["elite_mean"] += b - int(choice.sum())
        pick = (torch.arange(b), choice)
        reward = first.get("reward")[pick].reshape(b, -1)
        stop = torch.zeros(b, dtype=torch.bool)
        if self.noop_check:
            stop = reward.sum(-1).cpu() < self._still_reward(obs).cpu()
        return plans[pick][:, 0], first.get("pixels")[pick].float(), reward, stop

    def _still_reward(self, obs: TensorDictBase) -> torch.Tensor:
        """The predicted reward ``[b]`` of not pushing for one push (the simulator: the observed frame's)."""
        k, b = self.keys, obs.shape[0]
        if self.still_env is None:  # the simulator: the scene stays as observed
            frame = to_float_pixels(resize_frames(obs.get(k.pixels), self.image_size))
            goal = to_float_pixels(resize_frames(obs.get(k.goal), self.image_size))
            mask = obs.get(k.pusher_mask)
            mask = downsample_mask(mask, mask.shape[-1] // self.image_size)
            return self.reward_fn(frame, goal, mask.bool()).reshape(b, -1).sum(-1)
        env = self.still_env
        cur = env.reset(self._last_reset)
        xy = obs.get(k.pusher_pos).float().reshape(b, 2).to(self.device) / (VIEW_SIZE / 2)
        still = torch.cat([xy.clamp(-1, 1), torch.zeros(b, 2, device=self.device)], -1)
        for _ in range(FRAMES_PER_PUSH):
            cur.set("action", still)
            cur = env.step(cur)
            reward = cur.get(("next", "reward")).reshape(b, -1).sum(-1)
            cur = step_mdp(cur, keep_other=True)
        return reward

    # ------------------------------------------------------------------ start states
    def _simulator_start(self, td: TensorDictBase) -> TensorDictBase:
        missing = [key for key in ("sim_state", "sim_pushed", "object_id") if key not in td.keys()]
        if missing:
            raise KeyError(f"VisualMPCPolicy.simulator_ceiling: needs the privileged observations {missing}")
        oid = int(td.get("object_id"))
        if oid != self._sim_object:
            self.simulator.set_object(get_catalogue(self.catalogue).objects[oid])
            self._sim_object = oid
        goal = resize_frames(td.get(self.keys.goal), self.image_size)
        return self.simulator.reset(TensorDict({"sim_state": td.get("sim_state"), "sim_pushed": td.get("sim_pushed"),
                                                "goal_pixels": goal}, []))

    def _context_window(self, obs: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The model's context frames ``[b, Tc, 3, S, S]`` and actions ``[b, Tc, A]``: the last frames of the
        observed push, padded with its first."""
        push, tc = obs.get(self.keys.push), self.wm.context_frames
        frames, actions = push.get(self.keys.pixels), push.get(self.keys.action)
        if frames.shape[1] < tc:  # pad with the first frame (a still start)
            pad = tc - frames.shape[1]
            frames = torch.cat([frames[:, :1].expand(-1, pad, *frames.shape[2:]), frames], 1)
            actions = torch.cat([actions[:, :1].expand(-1, pad, -1), actions], 1)
        return resize_frames(frames[:, -tc:], self.image_size), actions[:, -tc:].float()

    def _context(self, td: TensorDictBase, index: int, frames: torch.Tensor) -> torch.Tensor | None:
        """The c ``[Dc]`` env ``index`` plans with (its encoding reused while its support set is unchanged)."""
        return self._context_of(td, index, frames, cache=True)

    def _context_of(self, td: TensorDictBase, index: int, frames: torch.Tensor, *, cache: bool) -> torch.Tensor | None:
        state = self._state.get(index)
        return self.planning_context.context(
            self.wm, td, support=self.support.get(index), frames=frames, version=self.support.version(index),
            cache=state.context_cache if cache and state is not None else None, device=self.device)

    def _model_start(self, obs: TensorDictBase, rows: Sequence[int], masks: torch.Tensor, *,
                     cache: bool = True) -> TensorDictBase:
        """The model env's start states ``[b]`` for the envs ``rows``: one warm-up over their context frames."""
        frames, actions = self._context_window(obs)
        centre = self.start_fn.observe(masks)  # [b, 2]
        goal = resize_frames(obs.get(self.keys.goal), self.image_size)
        reset = TensorDict({"context_pixels": frames, "context_action": actions, "goal_pixels": goal,
                            "push_centre": centre.float()}, [len(rows)]).to(self.device)
        contexts = [self._context(obs[j], i, frames[j]) if cache else self._context_of(obs[j], i, frames[j], cache=False)
                    for j, i in enumerate(rows)]
        if contexts and contexts[0] is not None:
            reset["context"] = torch.stack(contexts)
        self._last_reset = reset
        return self.model_env.reset(reset)

    # ------------------------------------------------------------------ inspection
    def _one(self, tensordict: TensorDictBase, what: str) -> None:
        if tensordict.batch_dims:
            raise ValueError(f"{what}: one observation (batch []), got batch {list(tensordict.batch_size)}")
        _check_keys(tensordict, self.in_keys)

    @torch.no_grad()
    def imagine(self, tensordict: TensorDictBase, actions: torch.Tensor) -> TensorDict:
        """What the model imagines each of ``actions`` does from this observation: for inspecting a plan.

        The start is built as for planning (context window, c from env 0's current support set or the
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
        self._one(tensordict, "imagine")
        plans = actions[:, None] if actions.ndim == 2 else actions
        if plans.ndim != 3 or plans.shape[-1] != 2:
            raise ValueError(f"imagine: actions must be [N, 2] or [N, H, 2], got {list(actions.shape)}")
        saved = self._last_reset
        with set_exploration_type(self.latent_exploration):
            if self.simulator is not None:
                start = self._simulator_start(tensordict)
            else:
                mask = object_mask(tensordict.get(self.keys.pixels), tensordict.get(self.keys.pusher_mask, None))
                start = self._model_start(tensordict.unsqueeze(0), [0], mask[None], cache=False)[0]
            self._last_reset = saved
            n = plans.shape[0]
            roll = self.planner.imagine(start.exclude(self.planner.action_key).expand(n).clone(),
                                        plans.to(self.device).float())
        return TensorDict({"pixels": to_float_pixels(roll["next", "pixels"][:, -1]).float().cpu(),
                           "reward": roll["next", "reward"].reshape(n, -1).sum(-1).cpu()}, [n])

    @torch.no_grad()
    def context(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """The c ``[Dc]`` this policy plans with from one observation (batch ``[]``), for inspection.

        EVF's encoding of env 0's current support set (with the context window, for an encoder that
        reads the query's frames); zeros without a support set; the oracle's true properties; None for
        a model without c (SAVP) and the simulator. The episode state is left alone, as by :meth:`imagine`.
        """
        self._one(tensordict, "context")
        if self.wm is None:
            return None
        frames = self._context_window(tensordict.unsqueeze(0))[0][0]
        return self._context_of(tensordict, 0, frames, cache=False)


def _check_keys(td: TensorDictBase, keys: Sequence[NestedKey]) -> None:
    missing = [k for k in keys if k not in td.keys(True, True)]
    if missing:
        raise KeyError(f"VisualMPCPolicy: missing observation keys {missing} (an env with PushingEnv's "
                       f"observations is needed; got {sorted(map(str, td.keys(True, True)))})")
