"""Control episodes: start and goal poses, goal images, reference videos and support sets."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from evf_rl.evaluation.control.settings import ControlSettings
from evf_rl.utils.pixels import downsample_pixels

__all__ = ["Episode", "choose_objects", "episode_seed", "make_episode", "record_support"]

# ------------------------------------------------------------------------------------ helpers


def episode_seed(*ints: int) -> int:
    """A 32-bit seed derived from ``ints`` (each taken modulo 2**32; ``numpy.random.SeedSequence``): a control
    seed, an object and a purpose (1 poses, 2 objects, 4 support set, 5 planner) give independent streams."""
    return int(np.random.SeedSequence([int(i) & 0xFFFFFFFF for i in ints]).generate_state(1, np.uint32)[0])


# ------------------------------------------------------------------------------------ episodes


@dataclass
class Episode:
    """One control episode of one object: where it starts, the goals of its pushes and their images, and
    (set per method) EVF's support set."""

    seed: int
    object_id: int
    start_pose: np.ndarray
    goal_poses: np.ndarray  # [K, 3] (re-positioning: the same goal K = max_pushes times)
    goal_images: torch.Tensor  # uint8 [K, 3, R, R] at the env's (render) size
    support: tuple[torch.Tensor, torch.Tensor] | None = None  # uint8 [M, T_s, 3, S, S], float [M, T_s, 4]


def record_support(env: Any, *, size: int, length: int, rng: np.random.Generator, k: int = 1
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """``size`` clips of ``length`` frames from random pushes of the env's object from the centre.

    Args:
        env: a :class:`~evf_rl.envs.pushing_env.PushingEnv` set to the object (it is reset here).
        size, length: ``M`` clips of ``T_s`` frames.
        rng: draws the start yaw and the push directions.
        k: frames are area-downsampled by this factor (render size / the models' size).

    Returns:
        ``(pixels, actions)``: uint8 ``[M, T_s, 3, S, S]`` and float ``[M, T_s, A]``, the env's pushes
        cut into consecutive clips.
    """
    # lazy: MuJoCo and dm_control load only when a simulation runs
    from evf_rl.envs.pushing import FRAMES_PER_PUSH

    num_pushes = max(1, math.ceil(size * length / FRAMES_PER_PUSH))
    td = env.reset(TensorDict({"object_id": torch.tensor(env.object_id),
                               "init_object_pose": torch.tensor([0.0, 0.0, rng.uniform(-math.pi, math.pi)])}, []))
    pixels, actions = [], []
    for _ in range(num_pushes):
        pose = env.object_pose()
        direction = _inward_direction(pose, rng)
        td["action"] = torch.tensor([direction / math.pi, 0.0])
        td = env.step(td)
        pixels.append(downsample_pixels(td["next", "push", "pixels"], k)), actions.append(td["next", "push", "action"])
        td = td["next"]
    pixels_t, actions_t = torch.cat(pixels), torch.cat(actions)
    n = size * length
    return pixels_t[:n].reshape(size, length, *pixels_t.shape[1:]), actions_t[:n].reshape(size, length, -1)


def _inward_direction(pose: np.ndarray, rng: np.random.Generator, *, radius: float = 0.07,
                      distance: float = 0.05) -> float:
    """A random push direction whose nominal end stays within ``radius`` of the view centre."""
    for _ in range(64):
        d = rng.uniform(-math.pi, math.pi)
        end = pose[:2] + distance * np.array([math.cos(d), math.sin(d)])
        if np.linalg.norm(end) <= radius:
            return float(d)
    return float(math.atan2(-pose[1], -pose[0]))  # toward the centre


def make_episode(env: Any, *, task: str, seed: int, oid: int, settings: ControlSettings) -> Episode:
    """The episode of object ``oid`` under ``seed`` (the same for every method): a start pose near the view
    centre and, for re-positioning, a goal ``settings.goal_distance`` away (or where ``settings.goal_pushes``
    random pushes take the object), repeated ``max_pushes`` times; for tracking, the poses after each
    push of a reference video recorded with the simulator. The goal images are rendered by ``env``.

    Args:
        env: a :class:`~evf_rl.envs.pushing_env.PushingEnv` (reset and stepped here).
        task: ``"reposition"`` or ``"track"``.
        seed, oid: the control seed and the object.
        settings: the protocol (goal distance or pushes, start radius, pushes).

    Returns:
        The :class:`Episode`, goal images uint8 ``[K, 3, R, R]`` at the env's render size, no support set.
    """
    rng = np.random.default_rng(episode_seed(seed, oid, 1))
    r = settings.start_radius * math.sqrt(rng.uniform())
    phi = rng.uniform(-math.pi, math.pi)
    start = np.array([r * math.cos(phi), r * math.sin(phi), rng.uniform(-math.pi, math.pi)])
    if task == "reposition" and settings.goal_pushes == 0:
        # start and goal goal_distance apart, on either side of a point near the view centre (so a
        # 9 cm goal, the paper's scale, keeps both in view), same yaw
        d = rng.uniform(-math.pi, math.pi)
        half = 0.5 * settings.goal_distance * np.array([math.cos(d), math.sin(d)])
        centre = start[:2].copy()
        start[:2] = centre - half
    if task == "reposition":
        goal = start.copy()
        if settings.goal_pushes > 0:  # a reachable goal: where random pushes take the object
            td = env.reset(TensorDict({"object_id": torch.tensor(oid), "init_object_pose": torch.as_tensor(start)}, []))
            for _ in range(settings.goal_pushes):
                td["action"] = torch.tensor([_inward_direction(env.object_pose(), rng) / math.pi, 0.0])
                td = env.step(td)["next"]
            goal = env.object_pose().copy()
        else:
            goal[:2] = centre + half
        goals = np.repeat(goal[None], settings.max_pushes, axis=0)
        img = env.render_goal(goal).cpu()
        images = img[None].expand(settings.max_pushes, *img.shape).clone()
    else:  # record the reference video with the simulator
        td = env.reset(TensorDict({"object_id": torch.tensor(oid), "init_object_pose": torch.as_tensor(start)}, []))
        poses = []
        for _ in range(settings.track_pushes):
            td["action"] = torch.tensor([_inward_direction(env.object_pose(), rng) / math.pi, 0.0])
            td = env.step(td)["next"]
            poses.append(env.object_pose())
        goals = np.stack(poses)
        images = torch.stack([env.render_goal(p).cpu() for p in goals])
    return Episode(seed=seed, object_id=oid, start_pose=start, goal_poses=goals, goal_images=images)


def choose_objects(ids: Sequence[int], *, seed: int, split: str, count: int) -> list[int]:
    """``min(count, len(ids))`` distinct objects of ``ids``, drawn by ``seed`` and the split (in draw order)."""
    rng = np.random.default_rng(episode_seed(seed, 0 if split == "seen" else 1, 2))
    ids = list(ids)
    return [int(i) for i in rng.choice(ids, size=min(count, len(ids)), replace=False)]
