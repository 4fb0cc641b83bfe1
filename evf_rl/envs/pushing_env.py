"""``PushingEnv``: the simulated pushing task as a TorchRL env, one push per step.

Action (2-d, float32, in ``[-1, 1]``): the library's *push action*
``[direction / pi, lateral_offset / MAX_PUSH_OFFSET]`` (direction in the world frame, 0 is +x; the
offset in metres, + is to the left of the push direction), the unit that
:class:`~evf_rl.envs.video_model_env.VideoModelEnv`, :class:`~evf_rl.envs.simulator_model_env.SimulatorModelEnv`
and the planners take too. Entries beyond ``[-1, 1]`` are clipped; a non-finite action is refused
with a ``ValueError``. A step settles the scene for one frame interval (the pusher travelling to its
new start, as between the pushes of the dataset), places the pusher ``CONTACT_GAP`` before the
ray-cast contact (:func:`~evf_rl.envs.pushing.ray_push_start`: an offset whose centre ray misses the
object is shrunk toward 0 until it hits, so every action is a real push) and runs one straight ~5 cm
push of ``FRAMES_PER_PUSH`` frames.

Observations: ``"pixels"`` uint8 ``[3, S, S]`` (the last frame of the push), ``"pusher_pos"`` ``[2]``
and ``"pusher_mask"`` bool ``[1, S, S]`` (the robot's own end effector), ``"goal_pixels"`` uint8
``[3, S, S]`` (the goal image: the object at the goal pose, no pusher), ``"goal_distance"`` ``[1]``
(mm from the object to the goal position), and the whole push under ``"push"``:
``("push", "pixels")`` ``[12, 3, S, S]``, ``("push", "action")`` ``[12, 4]`` (the library's per-frame
actions, :func:`~evf_rl.envs.pushing.push_actions`, last row unused), ``("push", "object_pose")``
``[12, 3]``, ``("push", "pusher_pos")`` ``[12, 2]``, ``("push", "pusher_mask")`` ``[12, 1, S, S]``: what
a visual-MPC loop feeds to a video model, and what :func:`evf_rl.data.write_rollouts` stores. After a
reset the push entries repeat the current frame (a still clip with zero velocity).
Privileged entries, simulator state that a visual policy must not read (the oracle context and the
evaluation use them): ``"object_pose"`` ``[3]`` (x, y, yaw), ``("push", "object_pose")``,
``"object_properties"`` ``[P]`` (the spec's normalised hidden properties), ``"object_id"``, and the
physics state ``"sim_state"`` float64 ``[D]`` with ``"sim_pushed"`` bool ``[1]`` (what
:class:`~evf_rl.envs.simulator_model_env.SimulatorModelEnv` needs for the simulator-as-model ceiling).

Goal: the reset TensorDict's ``"goal_pose"`` ``(x, y, yaw)``, else the pose of :meth:`set_goal`,
else, with ``goal_radius``, a goal drawn that far from the start with a random yaw (without an
initial pose, start and goal then lie on opposite sides of the view centre, ``goal_radius / 2`` from
it, along a random direction; with one, a random direction that keeps the goal in view), else the
view centre at the start yaw. Reward: the paper's objective, the masked pixel L2 of the
last frame to the goal image (:func:`~evf_rl.envs.rewards.masked_l2_reward`, the pusher
masked, so 0 at best); the distance in mm is the ``"goal_distance"`` observation beside it. The env
never terminates on its own.

Every key is a constructor argument (the defaults are the names above). Frames come from the
generator's renderer (:class:`~evf_rl.envs.rendering.RasterRenderer`), so env frames look like
dataset frames.

Reference: paper §4.3 (visual MPC re-positioning: push an object to a goal image, pixel-wise L2).
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import NestedKey, TensorDict, TensorDictBase  # noqa: E402
from torchrl.data import Binary, Bounded, Composite, Unbounded  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

from evf_rl.envs.objects import PROPERTY_NAMES, ObjectSpec  # noqa: E402
from evf_rl.envs.objects import catalogue as get_catalogue
from evf_rl.envs.pushing import (  # noqa: E402
    FRAMES_PER_PUSH,
    VIEW_SIZE,
    PushingPhysics,
    push_action_to_metres,
    push_actions,
    pusher_mask_from_xy,
    ray_push_start,
    recentre_radius,
)
from evf_rl.envs.rendering import RasterRenderer  # noqa: E402
from evf_rl.envs.rewards import masked_l2_reward
from evf_rl.utils.pixels import to_float_pixels  # noqa: E402

__all__ = ["PushingEnv"]


class PushingEnv(EnvBase):
    """One object on the table, a pusher, and a top-down camera; one push per step.

    Args:
        catalogue: catalogue name for ``object_id``.
        object_id: catalogue index of the object; default the first ``seen`` object.
        spec: an explicit :class:`ObjectSpec` instead of ``object_id`` (``object_id`` then -1).
        image_size: S.
        seed: seed of the reset pose and goal draws.
        goal_radius: distance (m) of a random goal from the start at each reset that gives no
            ``goal_pose`` and follows no :meth:`set_goal` (None: the view centre).
        device: device of the returned tensors.
        pixels_key, object_pose_key, pusher_pos_key, pusher_mask_key, object_id_key: observation
            keys (``pixels_key``, ``object_pose_key`` and ``pusher_mask_key`` also name the
            entries under ``push_key``).
        push_key: key of the whole push (``[12, ...]`` entries, the actions under ``action_key``).
        init_pose_key: optional reset input, the object's start pose ``(x, y, yaw)``.
        goal_pose_key: optional reset input, the goal pose ``(x, y, yaw)``.
        goal_pixels_key, goal_distance_key, object_properties_key: observation keys (goal image,
            distance to the goal in mm, privileged hidden properties).
        action_key, reward_key: the action and reward keys.

    Examples:
        >>> env = PushingEnv(image_size=32)
        >>> td = env.reset()
        >>> td = env.rand_step(td)
        >>> td["next", "push", "pixels"].shape
        torch.Size([12, 3, 32, 32])
        >>> env.close()
    """

    def __init__(self, *, catalogue: str = "omnipush-sim", object_id: int | None = None,
                 spec: ObjectSpec | None = None, image_size: int = 64, seed: int | None = None,
                 goal_radius: float | None = None,
                 device: str | torch.device = "cpu", pixels_key: NestedKey = "pixels",
                 object_pose_key: NestedKey = "object_pose", pusher_pos_key: NestedKey = "pusher_pos",
                 pusher_mask_key: NestedKey = "pusher_mask", object_id_key: NestedKey = "object_id",
                 push_key: NestedKey = "push", init_pose_key: NestedKey = "init_object_pose",
                 goal_pose_key: NestedKey = "goal_pose", goal_pixels_key: NestedKey = "goal_pixels",
                 goal_distance_key: NestedKey = "goal_distance",
                 object_properties_key: NestedKey = "object_properties",
                 sim_state_key: NestedKey = "sim_state", sim_pushed_key: NestedKey = "sim_pushed",
                 action_key: NestedKey = "action", reward_key: NestedKey = "reward") -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        self.keys = {"pixels": pixels_key, "object_pose": object_pose_key, "pusher_pos": pusher_pos_key,
                     "pusher_mask": pusher_mask_key, "object_id": object_id_key, "push": push_key,
                     "init_pose": init_pose_key, "goal_pose": goal_pose_key, "goal_pixels": goal_pixels_key,
                     "goal_distance": goal_distance_key, "properties": object_properties_key,
                     "sim_state": sim_state_key, "sim_pushed": sim_pushed_key,
                     "action": action_key, "reward": reward_key}
        self._catalogue = get_catalogue(catalogue)
        self.image_size = image_size
        self._renderer = RasterRenderer(image_size=image_size)
        self._goal: np.ndarray | None = None  # (x, y, yaw) of set_goal, else per reset
        self._goal_pose = np.zeros(3)
        self._goal_frame: np.ndarray | None = None
        if goal_radius is not None and not (math.isfinite(goal_radius) and goal_radius >= 0):
            raise ValueError(f"PushingEnv: goal_radius must be a finite distance >= 0 (m), got {goal_radius}")
        self.goal_radius = goal_radius
        self._rng = np.random.default_rng(seed)
        self._pushed = False
        self.set_object(object_id if spec is None else spec)
        s, f = image_size, FRAMES_PER_PUSH
        k = self.keys
        observation = Composite({
            k["pixels"]: Bounded(0, 255, (3, s, s), dtype=torch.uint8),
            k["object_pose"]: Unbounded((3,), dtype=torch.float32),
            k["pusher_pos"]: Unbounded((2,), dtype=torch.float32),
            k["pusher_mask"]: Binary(shape=(1, s, s), dtype=torch.bool),
            k["object_id"]: Unbounded((), dtype=torch.int64),
            k["goal_pixels"]: Bounded(0, 255, (3, s, s), dtype=torch.uint8),
            k["goal_distance"]: Unbounded((1,), dtype=torch.float32),
            k["properties"]: Unbounded((len(PROPERTY_NAMES),), dtype=torch.float32),
            k["sim_state"]: Unbounded((int(self._physics.get_state().shape[0]),), dtype=torch.float64),
            k["sim_pushed"]: Binary(shape=(1,), dtype=torch.bool),
        })
        observation[k["push"]] = Composite({
            k["pixels"]: Bounded(0, 255, (f, 3, s, s), dtype=torch.uint8),
            k["action"]: Bounded(-1.0, 1.0, (f, 4), dtype=torch.float32),
            k["object_pose"]: Unbounded((f, 3), dtype=torch.float32),
            k["pusher_pos"]: Unbounded((f, 2), dtype=torch.float32),
            k["pusher_mask"]: Binary(shape=(f, 1, s, s), dtype=torch.bool),
        })
        self.observation_spec = observation
        self.full_action_spec = Composite({k["action"]: Bounded(-1.0, 1.0, (2,), dtype=torch.float32)})
        self.full_reward_spec = Composite({k["reward"]: Unbounded((1,), dtype=torch.float32)})
        # reset inputs (TorchRL's state spec, so transformed and batched envs pass them on to _reset):
        # the start pose and the goal pose; reset outputs them as the episode's values
        self.full_state_spec = Composite({k["init_pose"]: Unbounded((3,), dtype=torch.float32),
                                          k["goal_pose"]: Unbounded((3,), dtype=torch.float32)})

    # ----------------------------------------------------------------- object, pose, goal
    @property
    def object_spec(self) -> ObjectSpec:
        """The current object's spec."""
        return self._physics.spec

    @property
    def object_id(self) -> int:
        """Catalogue index of the current object (-1 for a spec given directly)."""
        return self._object_id

    @property
    def physics(self) -> PushingPhysics:
        """The live :class:`~evf_rl.envs.pushing.PushingPhysics` (e.g. to copy its state for planning)."""
        return self._physics

    def set_object(self, object_id: int | ObjectSpec | None) -> None:
        """Swaps the object (rebuilds the physics and the render model); pose at the centre."""
        if isinstance(object_id, ObjectSpec):
            spec, self._object_id = object_id, -1
        else:
            oid = self._catalogue.split("seen")[0] if object_id is None else int(object_id)
            if not 0 <= oid < len(self._catalogue):
                raise ValueError(f"PushingEnv: object_id must be in [0, {len(self._catalogue)}), got {oid}")
            spec, self._object_id = self._catalogue.objects[oid], oid
        self._physics = PushingPhysics.from_spec(spec, image_size=self.image_size)
        self._properties = torch.as_tensor(spec.hidden_properties(), dtype=torch.float32)  # once per object
        self._renderer.set_objects([spec])
        self._physics.set_object_pose((0.0, 0.0, 0.0))
        self._park_pusher()

    def object_pose(self) -> np.ndarray:
        """Current ``(x, y, yaw)`` of the object (float64 [3])."""
        return self._physics.object_pose()

    def pusher_pos(self) -> np.ndarray:
        return self._physics.pusher_pos()

    def set_object_pose(self, pose) -> None:
        """Places the object at rest at ``pose = (x, y, yaw)``; the pusher is moved out of its way.

        The contact solver's warm start is cleared too, so what follows depends on the pose alone, not
        on the pushes before it (e.g. another method's episode on the same object)."""
        self._physics.set_object_pose(np.asarray(pose, dtype=float))
        self._park_pusher()
        self._physics.data.qacc_warmstart[:] = 0.0
        self._pushed = False

    def set_goal(self, pose) -> None:
        """Sets the goal pose ``(x, y[, yaw])`` of the following resets (a reset's ``goal_pose`` wins).

        Without a yaw the goal image shows the object at its start yaw.
        """
        pose = np.asarray(pose, dtype=float).reshape(-1)
        if pose.shape not in ((2,), (3,)) or not np.isfinite(pose).all():
            raise ValueError(f"set_goal: expected a finite (x, y) or (x, y, yaw), got {pose}")
        self._goal = pose.copy()

    @property
    def goal_pose(self) -> np.ndarray:
        """The current episode's goal ``(x, y, yaw)``."""
        return self._goal_pose.copy()

    def render_goal(self, pose) -> torch.Tensor:
        """The image of the object at ``pose = (x, y, yaw)`` with the pusher hidden: uint8 ``[3, S, S]``."""
        frame = self._renderer.render(np.asarray(pose, dtype=float)[None], None)[0]
        return torch.from_numpy(frame).to(self.device)

    def push_start(self, direction: float, offset: float = 0.0) -> np.ndarray:
        """Ray-cast pusher start of a push from the current state (no state change).

        Args:
            direction: push direction (radians).
            offset: lateral offset in metres (+ left), shrunk toward 0 until the centre ray hits.

        Returns:
            the start ``(x, y)`` in metres.
        """
        start = ray_push_start(self._physics, direction, offset)
        if start is None:
            raise RuntimeError("PushingEnv.push_start: no ray hits the object (is it inside the view?)")
        return start

    def _park_pusher(self) -> None:
        """Puts the pusher 2 cm behind the contact of a push toward +x+y: visible, not touching."""
        start = self._physics.push_start(math.pi / 4, 0.0)
        self._physics.set_pusher(start - 0.02 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)]))

    # ----------------------------------------------------------------- TorchRL API
    def _observation(self, frames: list[np.ndarray] | np.ndarray, poses: list[np.ndarray], pusher: list[np.ndarray],
                     actions: np.ndarray) -> TensorDict:
        pusher_t = torch.as_tensor(np.stack(pusher), dtype=torch.float32)
        masks = pusher_mask_from_xy(pusher_t, self.image_size)
        pixels = torch.from_numpy(np.stack(frames))
        poses_t = torch.as_tensor(np.stack(poses), dtype=torch.float32)
        k = self.keys
        out = TensorDict({
            k["pixels"]: pixels[-1], k["object_pose"]: poses_t[-1], k["pusher_pos"]: pusher_t[-1],
            k["pusher_mask"]: masks[-1], k["object_id"]: torch.tensor(self._object_id, dtype=torch.int64),
            k["goal_pixels"]: torch.from_numpy(self._goal_frame),
            k["goal_distance"]: torch.tensor([self.goal_distance_mm()], dtype=torch.float32),
            k["properties"]: self._properties.clone(),
            k["sim_state"]: torch.from_numpy(self._physics.get_state().copy()),
            k["sim_pushed"]: torch.tensor([self._pushed]),
            k["reward"]: self._reward(pixels[-1], masks[-1]).reshape(1),
            "done": torch.zeros(1, dtype=torch.bool), "terminated": torch.zeros(1, dtype=torch.bool),
        }, batch_size=[], device=self.device)
        out[k["push"]] = TensorDict({k["pixels"]: pixels, k["action"]: torch.from_numpy(actions),
                                     k["object_pose"]: poses_t, k["pusher_pos"]: pusher_t, k["pusher_mask"]: masks},
                                    batch_size=[], device=self.device)
        return out

    def _draw_goal(self, pose: np.ndarray) -> np.ndarray:
        """A goal ``goal_radius`` from ``pose`` in a random direction inside the re-centre radius."""
        limit = recentre_radius(self._physics.spec)
        yaw = self._rng.uniform(-math.pi, math.pi)
        for _ in range(64):
            angle = self._rng.uniform(-math.pi, math.pi)
            xy = pose[:2] + self.goal_radius * np.array([math.cos(angle), math.sin(angle)])
            if np.linalg.norm(xy) <= limit:
                return np.array([xy[0], xy[1], yaw])
        # too far for any direction to stay in view: toward the centre, clipped to the view
        toward = -pose[:2] / max(np.linalg.norm(pose[:2]), 1e-9)
        xy = pose[:2] + self.goal_radius * toward
        xy = xy * min(1.0, limit / max(np.linalg.norm(xy), 1e-9))
        return np.array([xy[0], xy[1], yaw])

    def goal_distance_mm(self) -> float:
        """Distance (mm) from the object's position to the goal position."""
        return 1e3 * float(np.linalg.norm(self._physics.object_pose()[:2] - self._goal_pose[:2]))

    def _reward(self, frame: torch.Tensor, pusher_mask: torch.Tensor) -> torch.Tensor:

        goal = to_float_pixels(torch.from_numpy(self._goal_frame))
        return masked_l2_reward(to_float_pixels(frame), goal, pusher_mask).float()

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """Resets to ``tensordict[object_id_key]`` (optional) at ``tensordict[init_pose_key]``.

        Without an initial pose the object sits at the view centre with a random yaw. The goal is
        ``tensordict[goal_pose_key]`` if given, else :meth:`set_goal`'s, else the view centre at the
        start yaw.
        """
        k = self.keys
        oid = tensordict.get(k["object_id"], None) if tensordict is not None else None
        if oid is not None and int(oid) != self._object_id:
            self.set_object(int(oid))
        pose = tensordict.get(k["init_pose"], None) if tensordict is not None else None
        start_given = pose is not None
        if pose is not None:
            pose = pose.detach().cpu().double().numpy().reshape(3)
        else:
            pose = np.array([0.0, 0.0, self._rng.uniform(-math.pi, math.pi)])
        self.set_object_pose(pose)
        goal = tensordict.get(k["goal_pose"], None) if tensordict is not None else None
        if goal is not None:
            goal = goal.detach().cpu().double().numpy().reshape(-1)
        elif self._goal is not None:
            goal = self._goal
        elif self.goal_radius is not None:
            if not start_given:  # start and goal on opposite sides of the centre
                angle = self._rng.uniform(-math.pi, math.pi)
                half = 0.5 * self.goal_radius * np.array([math.cos(angle), math.sin(angle)])
                self.set_object_pose(np.array([-half[0], -half[1], pose[2]]))
            goal = self._draw_goal(self._physics.object_pose())
        else:
            goal = np.zeros(2)
        if goal.shape not in ((2,), (3,)) or not np.isfinite(goal).all():
            raise ValueError(f"PushingEnv.reset: {k['goal_pose']!r} must be a finite (x, y[, yaw]), got {goal}")
        self._goal_pose = np.array([goal[0], goal[1], goal[2] if goal.shape == (3,) else pose[2]])
        self._goal_frame = self._renderer.render(self._goal_pose[None], None)[0]
        pose, pusher = self._physics.object_pose(), self._physics.pusher_pos()
        frame = self._renderer.render(pose[None], pusher[None])[0]
        still = np.zeros((FRAMES_PER_PUSH, 4), np.float32)
        still[:, :2] = np.clip(pusher / (VIEW_SIZE / 2), -1, 1)
        out = self._observation([frame] * FRAMES_PER_PUSH, [pose] * FRAMES_PER_PUSH, [pusher] * FRAMES_PER_PUSH,
                                still)
        out.set(k["init_pose"], torch.as_tensor(pose, dtype=torch.float32))
        out.set(k["goal_pose"], torch.as_tensor(self._goal_pose, dtype=torch.float32))
        return out.exclude(k["reward"])

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.keys["action"]).detach().cpu().double().numpy()
        try:
            direction, offset = push_action_to_metres(action)
        except ValueError as err:
            raise ValueError(f"PushingEnv.step: {self.keys['action']!r}: {err}") from None
        if self._pushed:
            self._physics.advance((0.0, 0.0))
        start = self.push_start(direction, offset)
        actions = np.zeros((FRAMES_PER_PUSH, 4), np.float32)
        actions[:-1] = push_actions(start, direction)
        poses, pusher = self._physics.execute_push(start, direction)
        frames = self._renderer.render(poses, pusher)  # all frames of the push in one call
        actions[-1, :2] = np.clip(pusher[-1] / (VIEW_SIZE / 2), -1, 1)
        self._pushed = True
        return self._observation(frames, poses, pusher, actions)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        renderer = self.__dict__.get("_renderer")
        if renderer is not None:
            renderer.close()
        super().close(raise_if_closed=raise_if_closed)
