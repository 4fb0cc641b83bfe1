"""The ``"push"`` domain of :mod:`evf_rl.envs.suite`: dm_control ``Task`` s of the pushing scene.

Like a dm_control suite domain module, this holds the task classes and their factories
(registered in :data:`SUITE`); the MJCF, ``Physics`` and the push primitive stay in
:mod:`evf_rl.envs.pushing`, which :class:`~evf_rl.envs.pushing_env.PushingEnv` (the fast TorchRL
path) uses too.

The suite's tasks take the library's *push action* (as ``PushingEnv`` and the planners do):
2-d in ``[-1, 1]``, ``[direction / pi, lateral_offset / MAX_PUSH_OFFSET]``. One agent step is one
push, executed exactly as ``PushingEnv`` executes it: the scene settles for one frame interval
(not before an episode's first push), the pusher is placed at the ray-cast contact
(:func:`~evf_rl.envs.pushing.ray_push_start`) and driven straight for ``FRAMES_PER_PUSH - 1`` frame
intervals. :meth:`PushingPhysics.execute_push` runs all but the last interval inside
``before_step`` and the ``control.Environment`` runs the last (``n_sub_steps = FRAME_SUBSTEPS``), so
the same start and actions give the same poses as ``PushingEnv``, bit for bit; hence
``env.control_timestep()`` reports ``FRAME_DT`` although a step simulates a whole push (~1 s).
Episodes last a fixed number of pushes and end as a time limit does (discount 1); nothing ends
them early (the pusher reaches +-0.2 m, the view +-0.15 m: an object pushed out of reach stays
where it is, the reward keeps counting its distance). Observations
(float64): ``object_pose`` ``(x, y, yaw)``, ``pusher_pos`` ``(x, y)`` and ``goal_pose``, the pose the
next push should reach. Rewards are ``-distance`` (metres) from the object's position to the
task's :meth:`~PushActionTask.target_pose` after the push, so 0 at best. Every random draw goes
through the task's ``RandomState`` (``random``, dm_control's convention; TorchRL's
``DMControlWrapper.set_seed`` replaces it).

- ``reposition`` (:class:`Reposition`): start and goal ``goal_distance`` (9 cm) apart on either side
  of a point drawn within ``start_radius`` (2 cm) of the view centre, same yaw; ``max_pushes`` (5)
  pushes. The protocol of ``evf-rl plan --task reposition``.
- ``track`` (:class:`Track`): at each reset a reference of ``num_pushes`` (10) random pushes of the
  dataset's distribution (:func:`~evf_rl.envs.pushing.sample_push`) is recorded from the start pose
  through the same push step and the scene is put back to the start. After push ``k`` the reward
  is ``-distance`` to the reference pose after reference push ``k``; ``goal_pose`` is the reference
  pose after push ``k + 1``. Replaying :attr:`Track.reference_actions` scores 0 at every step.

:class:`PushTask` is the generator's reference loop instead, not registered in the suite: the
action is the pusher velocity (m/s) at every frame interval and one episode is one random push.

Reference: paper §4.3 (visual MPC: re-positioning to a goal pose and trajectory tracking).
"""

from __future__ import annotations

import abc
import collections
import math
import numbers
import os
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control picks a GL backend (headless machines)

import numpy as np  # noqa: E402
from dm_control import mujoco as dm_mujoco  # noqa: E402
from dm_control.rl import control  # noqa: E402
from dm_control.utils import containers  # noqa: E402
from dm_env import specs  # noqa: E402

from evf_rl.envs.objects import ObjectSpec  # noqa: E402
from evf_rl.envs.pushing import (  # noqa: E402
    FRAME_DT,
    FRAME_SUBSTEPS,
    FRAMES_PER_PUSH,
    MAX_PUSH_OFFSET,
    PUSH_DURATION,
    PUSH_SPEED,
    PushingPhysics,
    push_action_to_metres,
    ray_push_start,
    recentre_if_drifted,
    sample_push,
)

__all__ = ["SUITE", "PushActionTask", "PushTask", "Reposition", "Track", "make_environment", "place_object",
           "reposition", "track"]

SUITE = containers.TaggedTasks()
"""The domain's task factories by name, with dm_control's tags (``"benchmarking"``)."""

_ENVIRONMENT_KWARGS = ("flat_observation", "legacy_step")  # the timing is the task's: one push per step


def _count(owner: str, name: str, value: Any) -> int:
    """``value`` as an int >= 1, else a ValueError naming ``owner`` and ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{owner}: {name} must be an int >= 1, got {value!r}")
    return int(value)


def _random_state(random: int | np.random.RandomState | None) -> np.random.RandomState:
    return random if isinstance(random, np.random.RandomState) else np.random.RandomState(random)


def place_object(physics: PushingPhysics, pose) -> None:
    """Puts the object at rest at ``pose = (x, y, yaw)`` and parks the pusher out of its way.

    The pusher waits 2 cm behind the contact of a push toward +x+y (visible, not touching) and the
    contact solver's warm start is cleared, as :meth:`PushingEnv.set_object_pose` does: what follows
    depends on the pose alone.
    """
    physics.set_object_pose(np.asarray(pose, dtype=float))
    park = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    physics.set_pusher(physics.push_start(math.pi / 4, 0.0) - 0.02 * park)
    physics.data.qacc_warmstart[:] = 0.0


def _begin_push(physics: PushingPhysics, action, *, settle: bool) -> np.ndarray:
    """All of a push action but its last frame interval; returns the velocity to hold for that one."""
    direction, offset = push_action_to_metres(action)
    if settle:
        physics.advance((0.0, 0.0))
    start = ray_push_start(physics, direction, offset)
    if start is None:
        raise RuntimeError("push: no ray hits the object (has it left the table?)")
    physics.execute_push(start, direction, frames=FRAMES_PER_PUSH - 1)
    velocity = PUSH_SPEED * np.array([math.cos(direction), math.sin(direction)])
    physics.set_pusher_velocity(velocity)
    return velocity


class PushActionTask(control.Task):
    """Base of the suite's tasks: one push action per step, ``-distance`` to a target pose.

    Subclasses draw the episode in ``initialize_episode`` (calling :meth:`begin_episode`) and
    define :meth:`goal_pose` and :meth:`target_pose`.

    Args:
        random: seed or ``np.random.RandomState`` (dm_control convention).
        start_radius: the start (or the midpoint of start and goal) is drawn uniformly within this
            distance (m) of the view centre.
        episode_pushes: pushes per episode.
    """

    def __init__(self, *, random: int | np.random.RandomState | None = None, start_radius: float,
                 episode_pushes: int) -> None:
        if not (math.isfinite(start_radius) and start_radius >= 0):
            raise ValueError(f"{type(self).__name__}: start_radius must be a finite distance >= 0 (m), "
                             f"got {start_radius}")
        self._random = _random_state(random)
        self.start_radius = float(start_radius)
        self.episode_pushes = _count(type(self).__name__, "episode_pushes", episode_pushes)
        self._pushes = 0
        self._start = np.zeros(3)

    @property
    def random(self) -> np.random.RandomState:
        """The task's ``RandomState``: every random draw of an episode goes through it."""
        return self._random

    @property
    def start_pose(self) -> np.ndarray:
        """The current episode's start pose ``(x, y, yaw)``, as drawn."""
        return self._start.copy()

    @property
    def pushes(self) -> int:
        """Pushes executed in the current episode."""
        return self._pushes

    def begin_episode(self, physics: PushingPhysics, pose) -> None:
        """Places the object at ``pose`` (:func:`place_object`) and zeroes the push count."""
        self._start = np.array(pose, dtype=float)
        place_object(physics, self._start)
        self._pushes = 0

    def draw_point(self, radius: float) -> np.ndarray:
        """A point ``(x, y)`` drawn uniformly in the disc of ``radius`` around the view centre."""
        r, phi = radius * math.sqrt(self.random.uniform()), self.random.uniform(-math.pi, math.pi)
        return np.array([r * math.cos(phi), r * math.sin(phi)])

    @abc.abstractmethod
    def goal_pose(self) -> np.ndarray:
        """The pose ``(x, y, yaw)`` the next push should reach (the ``goal_pose`` observation)."""

    @abc.abstractmethod
    def target_pose(self) -> np.ndarray:
        """The pose ``(x, y, yaw)`` the reward measures the object against now."""

    def action_spec(self, physics: PushingPhysics) -> specs.BoundedArray:
        return specs.BoundedArray((2,), np.float64, -1.0, 1.0, name="push")

    def before_step(self, action, physics: PushingPhysics) -> None:
        try:
            _begin_push(physics, action, settle=self._pushes > 0)
        except ValueError as err:
            raise ValueError(f"{type(self).__name__}.before_step: {err}") from None

    def after_step(self, physics: PushingPhysics) -> None:
        self._pushes += 1

    def get_observation(self, physics: PushingPhysics) -> collections.OrderedDict:
        return collections.OrderedDict(object_pose=physics.object_pose(), pusher_pos=physics.pusher_pos(),
                                       goal_pose=self.goal_pose())

    def get_reward(self, physics: PushingPhysics) -> float:
        return -float(np.linalg.norm(physics.object_pose()[:2] - self.target_pose()[:2]))

    def get_termination(self, physics: PushingPhysics) -> float | None:
        return 1.0 if self._pushes >= self.episode_pushes else None


class Reposition(PushActionTask):
    """Push the object to a goal pose ``goal_distance`` from its start (the re-positioning task).

    Args:
        random: seed or ``np.random.RandomState``.
        goal_distance: metres between start and goal (the paper's scale: 9 cm).
        start_radius: the midpoint of start and goal lies within this distance (m) of the view centre.
        max_pushes: pushes per episode.
    """

    def __init__(self, *, random: int | np.random.RandomState | None = None, goal_distance: float = 0.09,
                 start_radius: float = 0.02, max_pushes: int = 5) -> None:
        super().__init__(random=random, start_radius=start_radius,
                         episode_pushes=_count("Reposition", "max_pushes", max_pushes))
        if not (math.isfinite(goal_distance) and goal_distance >= 0):
            raise ValueError(f"Reposition: goal_distance must be a finite distance >= 0 (m), got {goal_distance}")
        self.goal_distance = float(goal_distance)
        self._goal = np.zeros(3)

    def initialize_episode(self, physics: PushingPhysics) -> None:
        mid = self.draw_point(self.start_radius)
        d, yaw = self.random.uniform(-math.pi, math.pi), self.random.uniform(-math.pi, math.pi)
        half = 0.5 * self.goal_distance * np.array([math.cos(d), math.sin(d)])
        self._goal = np.array([*(mid + half), yaw])
        self.begin_episode(physics, (*(mid - half), yaw))

    def goal_pose(self) -> np.ndarray:
        return self._goal.copy()

    def target_pose(self) -> np.ndarray:
        return self._goal.copy()


class Track(PushActionTask):
    """Follow a reference push sequence recorded from the start pose (the trajectory-tracking task).

    Args:
        random: seed or ``np.random.RandomState``.
        num_pushes: pushes of the reference (and of an episode; the paper's 10 s video).
        start_radius: the start lies within this distance (m) of the view centre.
    """

    def __init__(self, *, random: int | np.random.RandomState | None = None, num_pushes: int = 10,
                 start_radius: float = 0.02) -> None:
        super().__init__(random=random, start_radius=start_radius,
                         episode_pushes=_count("Track", "num_pushes", num_pushes))
        self._poses = np.zeros((self.episode_pushes + 1, 3))
        self._actions = np.zeros((self.episode_pushes, 2))

    @property
    def reference_poses(self) -> np.ndarray:
        """``[num_pushes + 1, 3]``: the start pose, then the pose after each reference push."""
        return self._poses.copy()

    @property
    def reference_actions(self) -> np.ndarray:
        """``[num_pushes, 2]``: the reference's push actions."""
        return self._actions.copy()

    def initialize_episode(self, physics: PushingPhysics) -> None:
        start = np.array([*self.draw_point(self.start_radius), self.random.uniform(-math.pi, math.pi)])
        place_object(physics, start)
        rng = np.random.default_rng(self.random.randint(2**31))
        self._poses[0] = physics.object_pose()
        for k in range(self.episode_pushes):
            pose = physics.object_pose()
            direction, contact = sample_push(physics, rng)
            normal = np.array([-math.sin(direction), math.cos(direction)])  # offsets are to the left
            offset = float(np.dot(contact - pose[:2], normal))
            self._actions[k] = np.clip([direction / math.pi, offset / MAX_PUSH_OFFSET], -1.0, 1.0)
            physics.advance(_begin_push(physics, self._actions[k], settle=k > 0))
            self._poses[k + 1] = physics.object_pose()
        self.begin_episode(physics, start)

    def goal_pose(self) -> np.ndarray:
        return self._poses[min(self._pushes + 1, self.episode_pushes)].copy()

    def target_pose(self) -> np.ndarray:
        return self._poses[self._pushes].copy()


def _environment(spec: ObjectSpec, task: control.Task, *, image_size: int,
                 environment_kwargs: dict[str, Any] | None) -> control.Environment:
    kwargs = dict(environment_kwargs or {})
    unknown = sorted(set(kwargs) - set(_ENVIRONMENT_KWARGS))
    if unknown:
        raise ValueError(f"environment_kwargs: unknown or fixed keys {unknown}; accepted: {list(_ENVIRONMENT_KWARGS)} "
                         "(a step is one push and an episode a number of pushes: the task sets the timing)")
    physics = PushingPhysics.from_spec(spec, image_size=image_size)
    return control.Environment(physics, task, n_sub_steps=FRAME_SUBSTEPS, **kwargs)


@SUITE.add("benchmarking")
def reposition(spec: ObjectSpec, *, random: int | np.random.RandomState | None = None, goal_distance: float = 0.09,
               start_radius: float = 0.02, max_pushes: int = 5, image_size: int = 320,
               environment_kwargs: dict[str, Any] | None = None) -> control.Environment:
    """The re-positioning task on one object (see :class:`Reposition` for the task's arguments).

    Args:
        spec: the object.
        random: seed or ``RandomState`` of the task.
        goal_distance: metres between start and goal.
        start_radius: the midpoint of start and goal lies within this distance (m) of the centre.
        max_pushes: pushes per episode.
        image_size: largest render size needed (the offscreen buffer; 320 admits dm_control's
            default 240 x 320 render).
        environment_kwargs: ``control.Environment`` keywords (``flat_observation``, ``legacy_step``).

    Returns:
        the ``control.Environment``.
    """
    task = Reposition(random=random, goal_distance=goal_distance, start_radius=start_radius, max_pushes=max_pushes)
    return _environment(spec, task, image_size=image_size, environment_kwargs=environment_kwargs)


@SUITE.add("benchmarking")
def track(spec: ObjectSpec, *, random: int | np.random.RandomState | None = None, num_pushes: int = 10,
          start_radius: float = 0.02, image_size: int = 320,
          environment_kwargs: dict[str, Any] | None = None) -> control.Environment:
    """The trajectory-tracking task on one object (see :class:`Track`).

    Args:
        spec: the object.
        random: seed or ``RandomState`` of the task.
        num_pushes: pushes of the reference and of an episode.
        start_radius: the start lies within this distance (m) of the view centre.
        image_size: largest render size needed (the offscreen buffer).
        environment_kwargs: ``control.Environment`` keywords (``flat_observation``, ``legacy_step``).

    Returns:
        the ``control.Environment``.
    """
    task = Track(random=random, num_pushes=num_pushes, start_radius=start_radius)
    return _environment(spec, task, image_size=image_size, environment_kwargs=environment_kwargs)


class PushTask(control.Task):
    """The generator's reference loop: one random push per episode, the pusher velocity per frame.

    Episodes are stitched (the object keeps its pose between resets): ``initialize_episode``
    restores the state left by the previous push, lets the scene settle for one frame interval,
    re-centres the object if it drifted too far and places the pusher at a freshly sampled push
    start. The agent's action is the pusher velocity (m/s); the observation ``push_velocity`` is the
    nominal velocity of the current push, so a scripted policy replays it. Not a suite task: it is
    what ``benchmarks/bench_generate.py`` steps frame by frame and what the push loop is checked
    against.

    Args:
        random: seed or ``np.random.RandomState`` (dm_control convention).
        goal: goal position ``(x, y)`` for the reward ``-distance``.
    """

    def __init__(self, random: int | np.random.RandomState | None = None, goal=(0.0, 0.0)) -> None:
        # control.Task, not dm_control.suite's base.Task: importing the suite package loads every
        # suite domain (and scipy), half a second in each generator worker
        self._random = _random_state(random)
        self._goal = np.asarray(goal, dtype=float)
        self._state: np.ndarray | None = None
        self._velocity = np.zeros(2)
        self.recentred = False

    @property
    def random(self) -> np.random.RandomState:
        """The task's ``RandomState``."""
        return self._random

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
        return collections.OrderedDict(object_pose=physics.object_pose(), pusher_pos=physics.pusher_pos(),
                                       push_velocity=self._velocity.copy())

    def get_reward(self, physics: PushingPhysics) -> float:
        return -float(np.linalg.norm(physics.object_pose()[:2] - self._goal))


def make_environment(spec: ObjectSpec, *, seed: int | None = None, image_size: int = 64,
                     **task_kwargs: Any) -> control.Environment:
    """A ``control.Environment`` of :class:`PushTask`: one episode = one 12-frame push.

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
