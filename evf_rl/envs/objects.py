"""Pushable objects: shape families, hidden physical properties and named catalogues.

An :class:`ObjectSpec` fully describes one object of the pushing benchmark: its visible footprint
(a shape family and its parameters, a colour, a height) and the properties no single frame shows:
hidden weights that move the centre of mass, the pusher-object friction, the body mass and the
table friction. Specs are plain data that round-trip through JSON, so every dataset shard carries
the exact object it holds.

What moves a quasi-statically pushed object is where its centre of mass sits and how much the
pusher's contact resists sliding; uniform table friction and total mass change a push by about a
millimetre, no more than the integration error. The ``omnipush-sim`` catalogue therefore builds
every object as a light shell (0.08-0.15 kg) carrying one or two hidden weights that together weigh
1.5-4x the shell, placed at least 0.55 of the footprint radius from the area centroid, with a
pusher friction of 0.1-0.9. Every visible shape comes twice ("twins"): the twin's weights are
placed elsewhere (mirrored or opposite where the shape allows it, never at a placement that a
rotational symmetry of the shape makes equivalent) and its pusher friction is at least 0.4 away.
Appearance therefore never identifies dynamics.

A footprint is a union of convex polygons ("parts", metres, object frame, centred on the area
centroid); the simulator extrudes every part into a mesh prism, so round shapes are polygons too
(flat-lying primitive cylinders make MuJoCo's contacts jitter).

Families: ``box``, ``cylinder``, ``ellipse``, ``triangle``, ``polygon`` (random convex), ``L``, ``T``
and ``omni`` (an Omnipush-like central square whose four sides are each flat, a box tab or a round
bump).

Reference: paper §4.1 (Omnipush: 250 objects with systematic variation of shape and mass
distribution; first split = 70 objects, 50 seen for training and 20 novel for testing).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from typing import Any, Callable, Literal

import numpy as np

from evf_rl.envs.footprints import (
    FAMILIES,
    bounding_radius,
    centre_of_mass,
    footprint_parts,
    point_in_convex,
    polygon_area,
)

__all__ = [
    "FAMILIES",
    "Catalogue",
    "ObjectSpec",
    "catalogue",
    "catalogue_names",
    "PROPERTY_NAMES",
    "footprint_parts",
]

PROPERTY_NAMES = ("com_x / R", "com_y / R", "weight ratio / 4", "pusher friction")
"""Entries of :meth:`ObjectSpec.hidden_properties` (R: footprint radius; ratio: weights / body mass)."""
_MAX_WEIGHT_RATIO = 4.0


def _jsonable(value: Any) -> Any:
    """Normalises tuples/numpy scalars to the types JSON gives back (lists, floats, ints)."""
    return json.loads(json.dumps(value, default=lambda v: v.tolist()))


@dataclasses.dataclass
class ObjectSpec:
    """One pushable object: visible shape and colour plus hidden physical properties.

    Args:
        name: unique name within its catalogue.
        family: one of :data:`FAMILIES`.
        params: shape parameters of the family (metres), e.g. ``{"width": .., "length": ..}``
            for ``box``; see :func:`footprint_parts`.
        rgba: visible colour.
        half_height: half of the object's height (metres).
        mass: mass of the uniform body without the extra weights (kg).
        friction: object-table sliding friction coefficient.
        weights: hidden extra point masses ``(x, y, mass)`` in the object frame (metres, kg).
        pusher_friction: pusher-object sliding friction coefficient (the pusher's contacts use it).

    Examples:
        >>> spec = ObjectSpec(name="b", family="box", params={"width": 0.08, "length": 0.05},
        ...                   rgba=(0.8, 0.2, 0.2, 1.0), weights=[(0.02, 0.0, 0.1)])
        >>> ObjectSpec.from_json(spec.to_json()) == spec
        True
        >>> round(spec.total_mass, 3), [round(v, 4) for v in spec.com_offset]
        (0.4, [0.005, 0.0])
    """

    name: str
    family: str
    params: dict[str, Any]
    rgba: tuple[float, float, float, float] = (0.8, 0.3, 0.2, 1.0)
    half_height: float = 0.015
    mass: float = 0.3
    friction: float = 0.4
    weights: tuple[tuple[float, float, float], ...] = ()
    pusher_friction: float = 0.3

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"ObjectSpec.family must be one of {FAMILIES}, got {self.family!r}")
        self.params = _jsonable(dict(self.params))
        self.rgba = tuple(float(c) for c in self.rgba)
        if len(self.rgba) != 4:
            raise ValueError(f"ObjectSpec.rgba must have 4 entries, got {len(self.rgba)}")
        self.weights = tuple(tuple(float(v) for v in w) for w in self.weights)
        if any(len(w) != 3 for w in self.weights):
            raise ValueError(f"ObjectSpec.weights must be (x, y, mass) triples, got {self.weights}")
        self.half_height, self.mass, self.friction, self.pusher_friction = map(
            float, (self.half_height, self.mass, self.friction, self.pusher_friction)
        )
        if self.mass <= 0 or self.friction < 0 or self.pusher_friction < 0:
            raise ValueError(
                f"ObjectSpec: mass must be > 0 and frictions >= 0, got mass={self.mass}, "
                f"friction={self.friction}, pusher_friction={self.pusher_friction}"
            )

    # ---------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """Returns a JSON-compatible dict (lists instead of tuples)."""
        return _jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObjectSpec:
        """Inverse of :meth:`to_dict`; unknown keys raise ``TypeError``."""
        return cls(**data)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ObjectSpec:
        return cls.from_dict(json.loads(text))

    # ---------------------------------------------------------------- derived properties
    @functools.cached_property
    def parts(self) -> list[np.ndarray]:
        """Convex footprint polygons ``[K_i, 2]`` (counter-clockwise, centred on the area centroid)."""
        return footprint_parts(self.family, self.params)

    @functools.cached_property
    def footprint_radius(self) -> float:
        """Radius of the smallest origin-centred circle containing the footprint (metres)."""
        return bounding_radius(self.parts)

    @property
    def area(self) -> float:
        return float(sum(polygon_area(p) for p in self.parts))

    @property
    def total_mass(self) -> float:
        """Body mass plus the extra weights (kg)."""
        return self.mass + sum(w[2] for w in self.weights)

    @property
    def com_offset(self) -> tuple[float, float]:
        """Centre of mass in the object frame (metres); the body's own centroid is the origin."""
        if not self.weights:
            return (0.0, 0.0)
        com = centre_of_mass(self.weights, self.mass)
        return (float(com[0]), float(com[1]))

    def hidden_properties(self) -> np.ndarray:
        """The normalised hidden properties, float32 ``[4]`` (see :data:`PROPERTY_NAMES`).

        ``(com_x / R, com_y / R, sum(weights) / mass / 4, pusher_friction)``: the centre-of-mass
        offset in the object frame relative to the footprint radius, the weight-to-body mass ratio
        (4 is the catalogue's largest) and the pusher-object friction. This is the oracle context
        (``make_world_model("oracle", ...)``), the upper bound of what any learned context can give.

        Examples:
            >>> spec = ObjectSpec(name="b", family="box", params={"width": 0.08, "length": 0.06},
            ...                   mass=0.1, weights=[(0.03, 0.0, 0.2)], pusher_friction=0.5)
            >>> [round(float(v), 3) for v in spec.hidden_properties()]
            [0.4, 0.0, 0.5, 0.5]
        """
        cx, cy = self.com_offset
        r = self.footprint_radius
        ratio = sum(w[2] for w in self.weights) / self.mass
        return np.array([cx / r, cy / r, ratio / _MAX_WEIGHT_RATIO, self.pusher_friction], dtype=np.float32)

    def appearance(self) -> str:
        """A key equal for two specs exactly when they look the same in every frame."""
        return json.dumps([self.family, self.params, self.rgba, self.half_height], sort_keys=True)


# -------------------------------------------------------------------- geometry
# -------------------------------------------------------------------- catalogues
@dataclasses.dataclass(frozen=True)
class Catalogue:
    """A named, ordered list of objects (index == object id) with named splits.

    Examples:
        >>> cat = catalogue("omnipush-sim")
        >>> len(cat.objects), len(cat.split("seen")), len(cat.split("unseen"))
        (70, 50, 20)
    """

    name: str
    objects: tuple[ObjectSpec, ...]
    splits: dict[str, tuple[int, ...]]

    def __len__(self) -> int:
        return len(self.objects)

    def __getitem__(self, object_id: int) -> ObjectSpec:
        return self.objects[object_id]

    def split(self, name: Literal["seen", "unseen", "all"] = "all") -> list[int]:
        """Object ids of a split (``"all"``: every object)."""
        if name == "all":
            return list(range(len(self.objects)))
        if name not in self.splits:
            raise ValueError(f"catalogue {self.name!r} has splits {sorted(self.splits)} and 'all', got {name!r}")
        return list(self.splits[name])

    def look_alike_pairs(self) -> list[tuple[int, int]]:
        """Pairs of ids that look identical but differ in hidden properties."""
        by_look: dict[str, list[int]] = {}
        for i, spec in enumerate(self.objects):
            by_look.setdefault(spec.appearance(), []).append(i)
        return [(ids[0], j) for ids in by_look.values() for j in ids[1:]]


_PALETTE = [
    (0.85, 0.25, 0.20), (0.20, 0.45, 0.85), (0.95, 0.75, 0.15), (0.20, 0.70, 0.35),
    (0.65, 0.30, 0.75), (0.95, 0.50, 0.10), (0.10, 0.70, 0.75), (0.90, 0.40, 0.60),
    (0.55, 0.80, 0.20), (0.30, 0.25, 0.60), (0.80, 0.80, 0.75), (0.45, 0.25, 0.15),
]


def _shape_params(family: str, rng: np.random.RandomState) -> dict[str, Any]:
    u = lambda lo, hi: round(float(rng.uniform(lo, hi)), 4)  # noqa: E731
    if family == "box":
        return {"width": u(0.04, 0.11), "length": u(0.04, 0.11)}
    if family == "cylinder":
        return {"radius": u(0.026, 0.05)}
    if family == "ellipse":
        return {"a": u(0.04, 0.065), "b": u(0.022, 0.04)}
    if family == "triangle":
        return {"base": u(0.07, 0.12), "height": u(0.06, 0.10), "apex": u(-0.6, 0.6)}
    if family == "polygon":
        n = int(rng.randint(5, 8))
        ang = np.sort(rng.uniform(0, 2 * math.pi, n))
        rad = rng.uniform(0.035, 0.06, n)
        return {"vertices": np.round(np.stack([rad * np.cos(ang), rad * np.sin(ang)], 1), 4).tolist()}
    if family == "L":
        return {"long": u(0.08, 0.12), "short": u(0.05, 0.09), "thickness": u(0.024, 0.035)}
    if family == "T":
        return {"bar": u(0.08, 0.12), "bar_thickness": u(0.024, 0.035), "stem": u(0.04, 0.07),
                "stem_width": u(0.024, 0.035)}
    sides = [str(s) for s in rng.choice(["flat", "tab", "bump"], 4)]
    return {"side": u(0.05, 0.065), "sides": sides, "tab_width": u(0.024, 0.03),
            "tab_depth": u(0.012, 0.02), "bump_radius": u(0.012, 0.016)}


def _shape_key(family: str, params: dict[str, Any]) -> str:
    """Omni shapes are identified by their side pattern; the others by their parameters."""
    if family == "omni":
        return json.dumps([family, params["sides"]])
    return json.dumps([family, params], sort_keys=True)


def _inside(parts: list[np.ndarray], pt: np.ndarray, inset: float = 0.0) -> bool:
    """Whether ``pt`` and the four points ``inset`` away from it lie in the footprint."""
    probes = [pt] + ([pt + inset * np.array(d) for d in ((1, 0), (-1, 0), (0, 1), (0, -1))] if inset else [])
    return all(any(point_in_convex(q, x) for q in parts) for x in probes)


def _rotational_symmetries(family: str, parts: list[np.ndarray]) -> list[float] | None:
    """Angles (radians) of the rotations that map the footprint onto itself; ``None``: all of them."""
    if family == "cylinder":
        return None
    lo, hi = np.min([q.min(0) for q in parts], 0), np.max([q.max(0) for q in parts], 0)
    ticks = (np.arange(25) + 0.5) / 25  # cell centres: no probe lies exactly on an edge
    grid = np.stack(np.meshgrid(lo[0] + ticks * (hi[0] - lo[0]), lo[1] + ticks * (hi[1] - lo[1])), -1).reshape(-1, 2)
    inside = np.array([_inside(parts, g) for g in grid])
    angles = [0.0]
    for theta in (math.pi / 2, math.pi, 3 * math.pi / 2):
        c, s = math.cos(theta), math.sin(theta)
        rotated = grid @ np.array([[c, s], [-s, c]])
        if np.mean(np.array([_inside(parts, g) for g in rotated]) == inside) > 0.995:
            angles.append(theta)
    return angles


def _distinct(com_a: np.ndarray, com_b: np.ndarray, symmetries: list[float] | None) -> bool:
    """Whether no rotational symmetry of the shape turns one centre-of-mass offset into the other."""
    scale = max(np.linalg.norm(com_a), np.linalg.norm(com_b))
    if symmetries is None:  # a disc: only the offset's length is visible to the dynamics
        return abs(np.linalg.norm(com_a) - np.linalg.norm(com_b)) >= 0.25 * scale
    gaps = []
    for theta in symmetries:
        c, s = math.cos(theta), math.sin(theta)
        gaps.append(np.linalg.norm(com_b - np.array([[c, -s], [s, c]]) @ com_a))
    return min(gaps) >= max(0.5 * scale, 0.005)


def _weights(parts: list[np.ndarray], mass: float, rng: np.random.RandomState
             ) -> list[tuple[float, float, float]] | None:
    """One or two hidden weights of 1.5-4x the shell's mass at >= 0.55 R, moving the CoM >= 0.3 R
    (``None`` for a shape where no placement was found in ``_MAX_PLACEMENTS`` tries: the caller redraws it)."""
    radius = bounding_radius(parts)
    lo, hi = np.min([q.min(0) for q in parts], 0), np.max([q.max(0) for q in parts], 0)
    tries = 0
    while True:
        ratio = float(rng.uniform(1.5, _MAX_WEIGHT_RATIO))
        count = 1 if rng.uniform() < 0.7 else 2
        points = []
        while len(points) < count:  # rejection sampling: inside (4 mm from the edges) and far out
            tries += 1
            if tries > _MAX_PLACEMENTS:
                return None
            pt = rng.uniform(lo, hi)
            if np.linalg.norm(pt) >= 0.55 * radius and _inside(parts, pt, inset=0.004):
                points.append(pt)
        weights = [(round(float(x), 4), round(float(y), 4), round(ratio * mass / count, 4)) for x, y in points]
        if np.linalg.norm(centre_of_mass(weights, mass)) >= 0.3 * radius:
            return weights


def _twin_weights(parts: list[np.ndarray], weights: list[tuple[float, float, float]], mass: float,
                  symmetries: list[float] | None, rng: np.random.RandomState) -> list[tuple[float, float, float]] | None:
    """The twin's weights: opposite or mirrored where that stays inside and is a different object.

    ``None`` when 30 fresh placements were all equivalent to ``weights`` (the caller draws anew).
    """
    com_a = centre_of_mass(weights, mass)
    for sx, sy in ((-1, -1), (1, -1), (-1, 1)):  # opposite, mirrored in the x axis, mirrored in the y axis
        moved = [(round(sx * x, 4), round(sy * y, 4), m) for x, y, m in weights]
        if all(_inside(parts, np.array(w[:2]), inset=0.004) for w in moved) and _distinct(
                com_a, centre_of_mass(moved, mass), symmetries):
            return moved
    for _ in range(30):  # no mirror is both inside and distinct (e.g. a disc): place the weights anew
        moved = _weights(parts, mass, rng)
        if moved is None:
            return None
        if _distinct(com_a, centre_of_mass(moved, mass), symmetries):
            return moved
    return None


def _pusher_frictions(rng: np.random.RandomState) -> tuple[float, float]:
    """Two pusher frictions in [0.1, 0.9], at least 0.4 apart."""
    a = float(rng.uniform(0.1, 0.9))
    low, high = (0.1, a - 0.4), (a + 0.4, 0.9)
    spans = [(lo, hi) for lo, hi in (low, high) if hi > lo]
    widths = np.array([hi - lo for lo, hi in spans])
    lo, hi = spans[int(rng.choice(len(spans), p=widths / widths.sum()))]
    return round(a, 3), round(float(rng.uniform(lo, hi)), 3)


_MAX_PLACEMENTS = 100_000  # weight placements tried on a shape before it is redrawn (a thin one may have none)
_MAX_DRAWS = 2000  # shape draws before a family is given up (omni shapes have 81 side patterns)


def _omnipush_sim(size: int = 70) -> Catalogue:
    """``size`` objects: 5/7 of the shapes seen, 2/7 unseen (70: 50 seen, 20 unseen), each as two twins.

    Unseen shapes never share a shape key with a seen one. Twins share everything visible and differ
    in the placement of their hidden weights and in pusher friction (>= 0.4 apart); see the module
    docstring for the ranges. The first shapes of each split are drawn in the same order for every
    size, so ``omnipush-sim`` is ``omnipush-sim:70``.
    """
    shapes = size // 2
    seen_shapes = round(shapes * 5 / 7)
    rng = np.random.RandomState(20191030)
    # a larger catalogue's seen shapes never repeat the default catalogue's unseen ones, so that a model
    # trained on many objects is scored on the same 20 unseen objects as every other model
    base = None if size == 70 else catalogue("omnipush-sim")
    used = {_shape_key(base.objects[i].family, base.objects[i].params) for i in base.split("unseen")} if base else set()
    objects: list[ObjectSpec] = []
    splits: dict[str, list[int]] = {"seen": [], "unseen": []}
    for split, n_shapes in (("seen", seen_shapes), ("unseen", shapes - seen_shapes)):
        for k in range(n_shapes):
            family = FAMILIES[k % len(FAMILIES)]
            twin, draws = None, 0
            while twin is None:  # a shape whose far-out region is too small for two distinct twins is redrawn
                draws += 1
                if draws > _MAX_DRAWS:
                    raise ValueError(f"catalogue omnipush-sim:{size}: no new {family!r} shape after {_MAX_DRAWS} "
                                     f"draws ({len(used)} shapes used); choose fewer objects")
                params = _shape_params(family, rng)
                if _shape_key(family, params) in used:
                    continue
                parts = footprint_parts(family, params)
                mass = round(float(rng.uniform(0.08, 0.15)), 3)
                symmetries = _rotational_symmetries(family, parts)
                for _ in range(3):
                    weights = _weights(parts, mass, rng)
                    if weights is None:
                        break
                    twin = _twin_weights(parts, weights, mass, symmetries, rng)
                    if twin is not None:
                        break
            used.add(_shape_key(family, params))
            look = dict(family=family, params=params, rgba=(*_PALETTE[len(objects) % len(_PALETTE)], 1.0),
                        half_height=round(float(rng.uniform(0.012, 0.02)), 4))
            for v, (w, mu_p) in enumerate(zip((weights, twin), _pusher_frictions(rng))):
                splits[split].append(len(objects))
                objects.append(ObjectSpec(name=f"{split}-{family}-{k:02d}{'ab'[v]}", **look, mass=mass,
                                          friction=round(float(rng.uniform(0.2, 0.6)), 3), weights=w,
                                          pusher_friction=mu_p))
    name = "omnipush-sim" if size == 70 else f"omnipush-sim:{size}"
    return Catalogue(name, tuple(objects), {s: tuple(ids) for s, ids in splits.items()})


_CATALOGUES: dict[str, Callable[[], Catalogue]] = {"omnipush-sim": _omnipush_sim}
_CACHE: dict[str, Catalogue] = {}


def catalogue_names() -> list[str]:
    """Names accepted by :func:`catalogue`."""
    return sorted(_CATALOGUES)


def catalogue(name: str = "omnipush-sim") -> Catalogue:
    """Returns a named, deterministic catalogue of objects.

    Args:
        name: catalogue name; ``"omnipush-sim"`` (70 objects: ``seen`` 50, ``unseen`` 20), or
            ``"omnipush-sim:N"`` for ``N`` objects (even, >= 14) with the same split rule (5/7 of the
            shapes seen), e.g. ``"omnipush-sim:250"`` for the paper's 250 objects.

    Returns:
        the :class:`Catalogue` (built once per process, then cached).

    Examples:
        >>> cat = catalogue("omnipush-sim")
        >>> cat.objects[0].family, len(cat.look_alike_pairs()) > 0
        ('box', True)
    """
    base, _, size = name.partition(":")
    if base not in _CATALOGUES:
        raise ValueError(f"unknown catalogue {name!r}; available: {catalogue_names()} (optionally ':N' objects)")
    if size:
        if not size.isdigit() or int(size) < 14 or int(size) % 2:
            raise ValueError(f"catalogue {name!r}: the object count after ':' must be an even integer >= 14")
        if int(size) == 70:
            name = base
    if name not in _CACHE:
        _CACHE[name] = _CATALOGUES[base](int(size)) if size and name != base else _CATALOGUES[base]()
    return _CACHE[name]
