"""Footprint geometry of the benchmark's objects: the convex parts of each shape family
(:func:`footprint_parts`), their areas, centroids and radius, and the centre of mass of a shell with
hidden weights. Round shapes are polygons (``_ROUND_SEGMENTS`` sides)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["FAMILIES", "bounding_radius", "centre_of_mass", "footprint_parts", "point_in_convex", "polygon_area"]

FAMILIES = ("box", "cylinder", "ellipse", "triangle", "polygon", "L", "T", "omni")
_ROUND_SEGMENTS = 24  # polygon resolution of circles, ellipses and bumps


def bounding_radius(parts: list[np.ndarray]) -> float:
    """Radius of the smallest origin-centred circle containing the parts."""
    return float(max(np.linalg.norm(q, axis=1).max() for q in parts))


def centre_of_mass(weights, mass: float) -> np.ndarray:
    """Centre of mass ``[2]`` of a body of ``mass`` centred at the origin carrying ``(x, y, m)`` weights."""
    w = np.asarray(weights, dtype=float)
    return (w[:, :2] * w[:, 2:]).sum(0) / (mass + w[:, 2].sum())


def polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _polygon_centroid(p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0], p[:, 1]
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    a = cross.sum() / 2.0
    return np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / (6 * a)


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Andrew's monotone chain; returns counter-clockwise vertices."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float)))

    def half(seq):
        out: list[tuple[float, float]] = []
        for q in seq:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (q[1] - ay) - (by - ay) * (q[0] - ax) > 1e-12:
                    break
                out.pop()
            out.append(q)
        return out[:-1]

    return np.array(half(pts) + half(pts[::-1]))


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _ellipse(a: float, b: float, n: int = _ROUND_SEGMENTS) -> np.ndarray:
    t = np.arange(n) * (2 * math.pi / n)
    return np.stack([a * np.cos(t), b * np.sin(t)], axis=1)


def _raw_parts(family: str, p: dict[str, Any]) -> list[np.ndarray]:
    if family == "box":
        return [_rect(-p["width"] / 2, -p["length"] / 2, p["width"] / 2, p["length"] / 2)]
    if family == "cylinder":
        return [_ellipse(p["radius"], p["radius"])]
    if family == "ellipse":
        return [_ellipse(p["a"], p["b"])]
    if family == "triangle":
        b, h, t = p["base"], p["height"], p["apex"]
        return [np.array([[-b / 2, 0.0], [b / 2, 0.0], [t * b / 2, h]])]
    if family == "polygon":
        return [_convex_hull(np.asarray(p["vertices"], dtype=float))]
    if family == "L":
        a, b, t = p["long"], p["short"], p["thickness"]
        return [_rect(0, 0, a, t), _rect(0, t, t, b)]
    if family == "T":
        a, t, s, w = p["bar"], p["bar_thickness"], p["stem"], p["stem_width"]
        return [_rect(-a / 2, 0, a / 2, t), _rect(-w / 2, -s, w / 2, 0)]
    if family == "omni":
        half = p["side"] / 2
        parts = [_rect(-half, -half, half, half)]
        for k, kind in enumerate(p["sides"]):  # sides at +x, +y, -x, -y
            rot = np.array([[math.cos(k * math.pi / 2), -math.sin(k * math.pi / 2)],
                            [math.sin(k * math.pi / 2), math.cos(k * math.pi / 2)]])
            if kind == "tab":
                w, d = p["tab_width"] / 2, p["tab_depth"]
                local = _rect(half, -w, half + d, w)
            elif kind == "bump":
                r = p["bump_radius"]
                t = np.linspace(-math.pi / 2, math.pi / 2, _ROUND_SEGMENTS // 2 + 1)
                local = np.stack([half + r * np.cos(t), r * np.sin(t)], axis=1)
            elif kind == "flat":
                continue
            else:
                raise ValueError(f"omni side must be 'flat', 'tab' or 'bump', got {kind!r}")
            parts.append(local @ rot.T)
        return parts
    raise ValueError(f"unknown shape family {family!r}; expected one of {FAMILIES}")


def footprint_parts(family: str, params: dict[str, Any]) -> list[np.ndarray]:
    """Convex parts of a family's footprint, centred on the area centroid of their union.

    Args:
        family: one of :data:`FAMILIES`.
        params: ``box``: width, length; ``cylinder``: radius; ``ellipse``: a, b (semi-axes);
            ``triangle``: base, height, apex (apex x as a fraction of the half base);
            ``polygon``: vertices (convex hull taken); ``L``: long, short, thickness;
            ``T``: bar, bar_thickness, stem, stem_width; ``omni``: side, sides (4 of flat/tab/bump,
            order +x, +y, -x, -y), tab_width, tab_depth, bump_radius.

    Returns:
        list of ``[K, 2]`` float arrays (metres), counter-clockwise.

    Examples:
        >>> [p.shape for p in footprint_parts("L", {"long": 0.1, "short": 0.06, "thickness": 0.03})]
        [(4, 2), (4, 2)]
    """
    parts = [_convex_hull(q) for q in _raw_parts(family, params)]
    areas = np.array([polygon_area(q) for q in parts])
    centre = sum(a * _polygon_centroid(q) for a, q in zip(areas, parts)) / areas.sum()
    return [q - centre for q in parts]


def point_in_convex(q: np.ndarray, pt: np.ndarray) -> bool:
    edges = np.roll(q, -1, axis=0) - q
    rel = pt - q
    return bool(np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= 0))
