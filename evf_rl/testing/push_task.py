"""The dm_control ``Task`` of one push (:class:`PushTask`) and :func:`make_environment`: the
reference the library's own push loop (:class:`~evf_rl.envs.pushing_env.PushingEnv`, the generator)
is checked against, and what ``benchmarks/bench_generate.py`` compares with."""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.rl import control

from evf_rl.envs.objects import ObjectSpec
from evf_rl.envs.pushing import (
    FRAME_DT,
    PUSH_DURATION,
    PUSH_SPEED,
    PushingPhysics,
    recentre_if_drifted,
    sample_push,
)

__all__ = ["PushTask", "make_environment"]


class PushTask(control.Task):
    """One push per episode; episodes are stitched (the object keeps its pose between resets).

    ``initialize_episode`` restores the state left by the previous push, lets the scene settle for
    one frame interval, re-centres the object if it drifted too far and places the pusher at a
    freshly sampled push start. The agent's action is the pusher velocity (m/s); the observation
    ``push_velocity`` is the nominal velocity of the current push, so a scripted policy replays it.

    Args:
        random: seed or ``np.random.RandomState`` (dm_control convention).
        goal: goal position ``(x, y)`` for the reward ``-distance``.
    """

    def __init__(self, random=None, goal=(0.0, 0.0)) -> None:
        # control.Task, not dm_control.suite's base.Task: importing the suite package loads every
        # suite domain (and scipy), half a second in each generator worker
        self.random = random if isinstance(random, np.random.RandomState) else np.random.RandomState(random)
        self._goal = np.asarray(goal, dtype=float)
        self._state: np.ndarray | None = None
        self._velocity = np.zeros(2)
        self.recentred = False

    def initialize_episode(self, physics: PushingPhysics) -> None:
        if self._state is None:
            physics.set_object_pose((0.0, 0.0, self.random.uniform(-math.pi, math.pi)))
        else:
            physics.set_state(self._state)
            physics.forward()
            physics.advance((0.0, 0.0))
        self.recentred = recentre_if_drifted(physics)
        direction, start = sample_push(physics, np.random.default_rng(self.random.randint(2**31)))
        physics.set_pusher(start)
        self._velocity = PUSH_SPEED * np.array([math.cos(direction), math.sin(direction)])

    def action_spec(self, physics: PushingPhysics):
        return dm_mujoco.action_spec(physics)

    def before_step(self, action, physics: PushingPhysics) -> None:
        physics.set_pusher_velocity(action)

    def after_step(self, physics: PushingPhysics) -> None:
        self._state = physics.get_state().copy()

    def get_observation(self, physics: PushingPhysics) -> collections.OrderedDict:
        return collections.OrderedDict(
            object_pose=physics.object_pose(),
            pusher_pos=physics.pusher_pos(),
            push_velocity=self._velocity.copy(),
        )

    def get_reward(self, physics: PushingPhysics) -> float:
        return -float(np.linalg.norm(physics.object_pose()[:2] - self._goal))


def make_environment(spec: ObjectSpec, *, seed: int | None = None, image_size: int = 64,
                     **task_kwargs: Any) -> control.Environment:
    """A dm_control ``control.Environment`` of the task: one episode = one 12-frame push.

    Args:
        spec: the object.
        seed: seed of the task's ``RandomState``.
        image_size: largest render size needed.
        **task_kwargs: forwarded to :class:`PushTask`.

    Returns:
        the environment (control timestep ``FRAME_DT``, ``FRAMES_PER_PUSH - 1`` steps per episode).

    Examples:
        >>> from evf_rl.envs.objects import catalogue
        >>> env = make_environment(catalogue().objects[0], seed=0)
        >>> ts = env.reset()
        >>> sorted(ts.observation)
        ['object_pose', 'push_velocity', 'pusher_pos']
    """
    physics = PushingPhysics.from_spec(spec, image_size=image_size)
    return control.Environment(physics, PushTask(random=seed, **task_kwargs),
                               time_limit=PUSH_DURATION, control_timestep=FRAME_DT)
