"""The planar pushing task: dm_control ``Physics`` and the push primitive (the MJCF is built by
:mod:`evf_rl.envs.push_model`).

Scene: a flat table, one object (convex mesh prisms, hidden extra weights) and a cylindrical pusher
on two slide joints driven by ``intvelocity`` servos (the action is the pusher velocity, m/s), seen by
a fixed top-down orthographic camera ``"top"`` covering ``VIEW_SIZE`` metres. Physics follows the
measured settings (``docs/benchmark.md``, "Physics"): elliptic friction cones, Newton, ``implicitfast``,
dt = 5 ms, condim 3, contact bitmasks so that the pusher touches only the object.

The Omnipush push primitive (:func:`sample_push`, :meth:`PushingPhysics.push_start`): a random
direction, a contact point found by ray casting across the pusher width (the centre ray must hit:
no grazing), the pusher placed ``CONTACT_GAP`` before contact, then a straight push of
``PUSH_DISTANCE + CONTACT_GAP`` in ``PUSH_DURATION``: ``FRAMES_PER_PUSH`` frames, ``FRAME_SUBSTEPS``
physics steps apart. Pushes are stitched: the next one starts where the last left the object (after
one settling interval). Directions are biased so that the object stays in view: a direction is
accepted only if the nominal end position stays within the object's re-centre radius, which
excludes only outward directions once the object has drifted. Should the object still leave that
radius it is re-centred (teleported to the view centre, yaw kept) and a new segment starts.

Coordinates: world x right, y up, the view centre is (0, 0); image row 0 is +y, column 0 is -x.

Reference: paper §4.1 (Omnipush: random direction, 5 cm straight push in 1 s).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control picks a GL backend (headless machines)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from dm_control import mujoco as dm_mujoco  # noqa: E402

from evf_rl.envs.objects import ObjectSpec  # noqa: E402
from evf_rl.envs.scene import (  # noqa: E402  (re-exported: the constants predate their module)
    ACTION_DIM,
    CONTACT_GAP,
    EMISSION,
    FLOOR_RGBA,
    FRAMES_PER_PUSH,
    FRAME_DT,
    FRAME_SUBSTEPS,
    LIGHT_AMBIENT,
    LIGHT_DIFFUSE,
    MAX_PUSH_OFFSET,
    PHYSICS_DT,
    PUSHER_HALF_HEIGHT,
    PUSHER_RADIUS,
    PUSHER_RGBA,
    PUSH_DISTANCE,
    PUSH_DURATION,
    PUSH_SPEED,
    VIEW_SIZE,
)
from evf_rl.envs.push_model import make_model_xml  # noqa: E402
from evf_rl.envs.pusher_masks import pusher_mask_from_xy, pusher_mask_np  # noqa: E402

__all__ = [
    "ACTION_DIM",
    "CONTACT_GAP",
    "FRAMES_PER_PUSH",
    "FRAME_DT",
    "FRAME_SUBSTEPS",
    "MAX_PUSH_OFFSET",
    "PHYSICS_DT",
    "PUSHER_RADIUS",
    "PUSH_DISTANCE",
    "PUSH_DURATION",
    "PUSH_SPEED",
    "VIEW_SIZE",
    "PushingPhysics",
    "push_actions",
    "pusher_mask_from_xy",
    "pusher_mask_np",
    "push_action_to_metres",
    "ray_push_start",
    "recentre_if_drifted",
    "recentre_radius",
    "sample_push",
]

_RAYS = 9  # rays across the pusher width
_RAY_OFFSETS = np.linspace(-PUSHER_RADIUS, PUSHER_RADIUS, _RAYS)  # lateral offset of each ray
_RAY_GROUPS = np.array([1, 1, 1, 0, 1, 1], dtype=np.uint8)  # geom groups rays see: 3 holds the hidden weights
_CENTRE_RAY = _RAYS // 2  # its offset is exactly 0
_RAY_ORDER = (_CENTRE_RAY, *(k for k in range(_RAYS) if k != _CENTRE_RAY))
# how far behind its ray's hit the pusher disc's rim touches: sqrt(r^2 - u^2) per ray
_RAY_SETBACK = [math.sqrt(max(0.0, PUSHER_RADIUS**2 - u * u)) for u in _RAY_OFFSETS]
_TRAVEL = np.arange(1, FRAMES_PER_PUSH)[:, None] * (PUSH_SPEED * FRAME_DT)  # [11, 1] nominal travel per frame
_VIEW_MARGIN = 0.01  # keep the footprint this far inside the view when re-centring
_MAX_RECENTRE = 0.07

def push_action_to_metres(action) -> tuple[float, float]:
    """A push action ``[direction / pi, offset / MAX_PUSH_OFFSET]`` -> ``(direction rad, offset m)``.

    Raises:
        ValueError: the action is not 2 finite numbers (out-of-range entries are clipped to [-1, 1]).
    """
    a = np.asarray(action, dtype=float).reshape(-1)
    if a.shape != (2,) or not np.isfinite(a).all():
        raise ValueError(f"push action: expected 2 finite numbers [direction/pi, offset/{MAX_PUSH_OFFSET} m], got {a}")
    a = np.clip(a, -1.0, 1.0)
    return float(a[0] * math.pi), float(a[1] * MAX_PUSH_OFFSET)


def ray_push_start(physics: PushingPhysics, direction: float, offset: float, *, shrink_steps: int = 11
                   ) -> np.ndarray | None:
    """Ray-cast push start at lateral ``offset`` (metres), shrunk toward 0 until the centre ray hits.

    The offset is first clipped to the footprint radius; then ``shrink_steps`` offsets from it down
    to 0 are tried in turn (so every push action becomes a real push).

    Returns:
        the start ``(x, y)`` in metres, or None when no ray hits (the object left the view).
    """
    radius = physics.spec.footprint_radius
    offset = float(np.clip(offset, -radius, radius))
    for scale in np.linspace(1.0, 0.0, shrink_steps):
        start = physics.push_start(float(direction), offset * scale)
        if start is not None:
            return start
    return None


def recentre_radius(spec: ObjectSpec) -> float:
    """Distance from the view centre beyond which the object is re-centred (metres)."""
    return float(min(_MAX_RECENTRE, VIEW_SIZE / 2 - spec.footprint_radius - _VIEW_MARGIN))


def _yaw(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class PushingPhysics(dm_mujoco.Physics):
    """Physics of one object on the table, with readable accessors (dm_control suite style).

    Examples:
        >>> from evf_rl.envs.objects import catalogue
        >>> physics = PushingPhysics.from_spec(catalogue().objects[0])
        >>> physics.set_object_pose((0.01, 0.0, 0.5))
        >>> [round(float(v), 3) for v in physics.object_pose()]
        [0.01, 0.0, 0.5]
    """

    spec: ObjectSpec

    @classmethod
    def from_spec(cls, spec: ObjectSpec, *, image_size: int = 64) -> PushingPhysics:
        physics = cls.from_xml_string(make_model_xml(spec, image_size=image_size))
        physics.spec = spec
        return physics

    # ----------------------------------------------------------------- state accessors
    def _addr(self) -> dict[str, int]:
        """Cached qpos/qvel/act addresses (named indexing costs ~20 us per call)."""
        addr = self.__dict__.get("_addr_cache")
        if addr is None:
            m = self.model
            obj, px = m.name2id("object", "joint"), m.name2id("pusher_x", "joint")
            addr = {"obj_q": int(m.jnt_qposadr[obj]), "obj_v": int(m.jnt_dofadr[obj]),
                    "pus_q": int(m.jnt_qposadr[px]), "pus_v": int(m.jnt_dofadr[px]),
                    "act": int(m.actuator_actadr[m.name2id("pusher_x", "actuator")]),
                    "obj_body": m.name2id("object", "body"), "pusher_body": m.name2id("pusher", "body"),
                    "floor_geom": m.name2id("floor", "geom"), "pusher_geom": m.name2id("pusher", "geom")}
            self.__dict__["_addr_cache"] = addr
        return addr

    def object_pose(self) -> np.ndarray:
        """``(x, y, yaw)`` of the object frame (the footprint centroid), float64 [3]."""
        a = self._addr()["obj_q"]
        q = self.data.ptr.qpos[a:a + 7]  # .ptr: MuJoCo's own MjData (dm_control's wrapper costs ~1 us per field)
        return np.array([q[0], q[1], _yaw(q[3:7])])

    def object_velocity(self) -> np.ndarray:
        """Linear (3) and angular (3) velocity of the object."""
        a = self._addr()["obj_v"]
        return self.data.qvel[a:a + 6].copy()

    def pusher_pos(self) -> np.ndarray:
        """``(x, y)`` of the pusher axis, float64 [2]."""
        a = self._addr()["pus_q"]
        return self.data.ptr.qpos[a:a + 2].copy()

    def set_object_pose(self, pose, *, height: float | None = None) -> None:
        """Places the object at rest at ``(x, y, yaw)`` flat on the table."""
        x, y, yaw = (float(v) for v in pose)
        z = self.spec.half_height if height is None else height
        a, v, data = self._addr()["obj_q"], self._addr()["obj_v"], self.data.ptr
        data.qpos[a:a + 7] = [x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        data.qvel[v:v + 6] = 0.0
        self.forward()

    def set_pusher(self, xy) -> None:
        """Teleports the pusher to ``xy`` at rest; the servo set-points (``act``) follow."""
        xy = np.asarray(xy, dtype=float)
        addr, data = self._addr(), self.data.ptr
        data.qpos[addr["pus_q"]:addr["pus_q"] + 2] = xy
        data.qvel[addr["pus_v"]:addr["pus_v"] + 2] = 0.0
        data.act[addr["act"]:addr["act"] + 2] = xy
        data.ctrl[:] = 0.0
        self.forward()

    def set_pusher_velocity(self, velocity) -> None:
        """Commands the pusher velocity (m/s) until changed (the only two actuators)."""
        self.data.ctrl[:] = velocity

    def advance(self, velocity=(0.0, 0.0)) -> None:
        """Runs one frame interval (``FRAME_SUBSTEPS`` physics steps) at a commanded velocity."""
        self.set_pusher_velocity(velocity)
        self.step(FRAME_SUBSTEPS)

    def frame_stepper(self) -> Callable[[], None]:
        """One frame interval at the current controls, as a function for a tight loop.

        It makes exactly the MuJoCo calls of ``self.step(FRAME_SUBSTEPS)`` (dm_control's default,
        "legacy" step: ``mj_step2``, ``mj_step`` x 17, ``mj_step1``, so the state and the kinematics
        the ray casts read are bit for bit the same), without dm_control's per-call overhead and
        warning check: the caller wraps its loop in one ``check_invalid_state()``.

        Returns:
            a function of no arguments; ``self.step`` itself where dm_control would step otherwise
            (``legacy_step`` off, or the RK4 integrator).
        """
        if not self.legacy_step or self.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
            return functools.partial(self.step, FRAME_SUBSTEPS)  # the other cases: dm_control's own step
        m, d, rest = self.model.ptr, self.data.ptr, FRAME_SUBSTEPS - 1

        def step() -> None:
            mujoco.mj_step2(m, d)
            mujoco.mj_step(m, d, rest)
            mujoco.mj_step1(m, d)

        return step

    def execute_push(self, start, direction: float, *, frames: int = FRAMES_PER_PUSH
                     ) -> tuple[np.ndarray, np.ndarray]:
        """One push, the library's only push loop: the pusher teleported to ``start``, then driven
        along ``direction`` at ``PUSH_SPEED`` for ``frames - 1`` frame intervals.

        Returns:
            ``(object poses [frames, 3], pusher positions [frames, 2])`` at every frame, the first
            before the pusher moves.
        """
        self.set_pusher(start)
        velocity = PUSH_SPEED * np.array([math.cos(direction), math.sin(direction)])
        poses, pusher = np.empty((frames, 3)), np.empty((frames, 2))
        addr, step, data = self._addr(), self.frame_stepper(), self.data.ptr
        q, p, qpos, ctrl = addr["obj_q"], addr["pus_q"], data.qpos, data.ctrl  # views of MjData's buffers
        with self.check_invalid_state():
            for t in range(frames):
                if t:
                    ctrl[:] = velocity
                    step()
                x, y, _, w, qx, qy, qz = qpos[q:q + 7].tolist()
                poses[t] = x, y, _yaw((w, qx, qy, qz))
                pusher[t] = qpos[p:p + 2]
        return poses, pusher

    # ----------------------------------------------------------------- diagnostics
    def penetration(self) -> dict[str, float]:
        """Deepest current penetration (metres, >= 0) of object-floor and pusher-object contacts."""
        floor, pusher = self._addr()["floor_geom"], self._addr()["pusher_geom"]
        out = {"floor": 0.0, "pusher": 0.0}
        for c in self.data.contact[: self.data.ncon]:
            depth = max(0.0, -float(c.dist))
            if floor in (c.geom1, c.geom2):
                out["floor"] = max(out["floor"], depth)
            elif pusher in (c.geom1, c.geom2):
                out["pusher"] = max(out["pusher"], depth)
        return out

    def tilt(self) -> float:
        """Angle between the object's up axis and the world's (radians)."""
        return float(math.acos(min(1.0, self.data.xmat[self._addr()["obj_body"]][8])))

    # ----------------------------------------------------------------- the push primitive
    def push_start(self, direction: float, offset: float = 0.0) -> np.ndarray | None:
        """Pusher start for a straight push along ``direction`` with lateral ``offset`` (ray-cast).

        Nine rays parallel to the push, spread over the pusher's width and shifted ``offset``
        metres to the left of the line through the object's centre, find the first contact of the
        pusher disc; the pusher starts ``CONTACT_GAP`` before it.

        Args:
            direction: push direction (radians, world frame).
            offset: lateral offset of the push line from the object's centre (metres, + is left).

        Returns:
            the start ``(x, y)`` (metres), or None when the centre ray misses the object (grazing).
        """
        d = np.array([math.cos(direction), math.sin(direction), 0.0])
        n = np.array([-d[1], d[0], 0.0])
        pose = self.object_pose()
        reach = self.spec.footprint_radius + PUSHER_RADIUS + 0.02
        object_body, pusher_body = self._addr()["obj_body"], self._addr()["pusher_body"]
        base_pt = np.array([pose[0], pose[1], self.data.xpos[object_body][2]]) - reach * d + offset * n
        geomid = np.zeros(1, dtype=np.int32)
        m, data, bodies = self.model.ptr, self.data.ptr, self.model.ptr.geom_bodyid
        origins = base_pt + _RAY_OFFSETS[:, None] * n
        best = math.inf
        for k in _RAY_ORDER:  # the centre ray first: a push whose centre ray misses is rejected at once
            dist = mujoco.mj_ray(m, data, origins[k], d, _RAY_GROUPS, 0, pusher_body, geomid)
            if dist < 0 or bodies[geomid[0]] != object_body:
                if k == _CENTRE_RAY:
                    return None
                continue
            best = min(best, dist - _RAY_SETBACK[k])
        start = base_pt + (best - CONTACT_GAP) * d
        return start[:2].copy()


def push_actions(start_xy, direction: float, *, steps: int = FRAMES_PER_PUSH - 1) -> np.ndarray:
    """Per-frame actions of a straight push (the library's 4-d action format).

    ``action[t] = [px_{t+1}, py_{t+1}] / (VIEW_SIZE / 2)`` (nominal pusher position after the
    interval) ``+ [vx, vy] / PUSH_SPEED`` (the commanded velocity, a unit vector), clipped to [-1, 1].

    Args:
        start_xy: pusher position at frame 0 (metres).
        direction: push direction (radians).
        steps: number of intervals.

    Returns:
        float32 array ``[steps, 4]``.

    Examples:
        >>> a = push_actions((0.0, -0.06), math.pi / 2)
        >>> a.shape, [round(float(v), 3) for v in a[-1]]
        ((11, 4), [0.0, -0.033, 0.0, 1.0])
    """
    d = np.array([math.cos(direction), math.sin(direction)])
    travel = _TRAVEL if steps == FRAMES_PER_PUSH - 1 else np.arange(1, steps + 1)[:, None] * (PUSH_SPEED * FRAME_DT)
    out = np.empty((steps, 4))
    np.divide(np.asarray(start_xy, dtype=float)[None] + travel * d, VIEW_SIZE / 2, out=out[:, :2])
    out[:, 2:] = d
    return np.clip(out, -1.0, 1.0, out=out).astype(np.float32)


def sample_push(physics: PushingPhysics, rng: np.random.Generator, *, max_tries: int = 64) -> tuple[float, np.ndarray]:
    """Draws a random non-grazing push that keeps the object in view (see the module docstring).

    Args:
        physics: the scene, object at rest.
        rng: the random generator (every draw goes through it).
        max_tries: direction/offset draws before falling back to a centre-line push toward the
            view centre.

    Returns:
        ``(direction, start_xy)``.
    """
    pose = physics.object_pose()
    limit = recentre_radius(physics.spec)
    radius = physics.spec.footprint_radius
    for _ in range(max_tries):
        direction = float(rng.uniform(-math.pi, math.pi))
        offset = float(rng.uniform(-0.7, 0.7)) * radius
        end = pose[:2] + PUSH_DISTANCE * np.array([math.cos(direction), math.sin(direction)])
        if np.hypot(*end) > limit:
            continue
        start = physics.push_start(direction, offset)
        if start is not None:
            return direction, start
    direction = math.atan2(-pose[1], -pose[0])
    return direction, physics.push_start(direction, 0.0)  # the centroid line always hits


def recentre_if_drifted(physics: PushingPhysics) -> bool:
    """Teleports the object back to the view centre (keeping yaw) when it left its radius."""
    pose = physics.object_pose()
    if np.hypot(pose[0], pose[1]) <= recentre_radius(physics.spec):
        return False
    physics.set_object_pose((0.0, 0.0, pose[2]))
    return True
