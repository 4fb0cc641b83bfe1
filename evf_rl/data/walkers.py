"""``walkers``: a procedural, action-free video dataset in the shape of KTH Action that needs adaptation.

KTH itself cannot be downloaded here, so this benchmark stands in for it (and is the tests' fixture):
25 "persons" perform 6 motions (walking, jogging, running, boxing, handclapping, handwaving) in 4
scenarios, rendered as articulated stick figures at ``image_size`` (64) pixels, gray.

* **Hidden style per person**, constant over all of that person's videos and motions: stride or
  gesture frequency, limb amplitude, walking speed and arm swing (each a factor around 1). A single
  frame does not show a frequency or a speed; a few frames of the person's other videos do. This is
  what an experience encoder can read from the support set and a context-free model cannot know.
* **Scenarios** with visible differences, as KTH's d1-d4: d1 a light plain background, d2 the figure
  at 0.75 scale (zoomed out), d3 darker clothes on a textured background, d4 a dark (indoor) scene.
* **Layout** as ``evf-rl prepare-kth`` writes KTH: one shard per (person, motion) group, its 4
  videos (one per scenario) one after another, each a segment, the video index in ``push_index``,
  ``action`` ``[N, 0]``; persons 1-16 ``"seen"`` (train) and 17-25 ``"unseen"`` (test). The spec
  records the style as ``"hidden_properties"`` (frequency, amplitude, speed, arm swing, normalised to
  about [0, 1]), so the oracle context exists for this benchmark too.

Everything is drawn with NumPy from ``(seed, person, motion, scenario)``: the same seed gives the
same bytes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evf_rl.utils.io import directory_lock
from evf_rl.data.shards import (
    existing_shard_entry,
    read_manifest,
    video_shard_arrays,
    write_manifest,
    write_shard,
)

__all__ = ["WALKER_MOTIONS", "WalkerStyle", "generate_walkers", "person_styles", "render_video"]

WALKER_MOTIONS = ("walking", "jogging", "running", "boxing", "handclapping", "handwaving")
NUM_PERSONS = 25
NUM_SCENARIOS = 4
TRAIN_PERSONS = range(1, 17)
_STYLE_RANGE = (0.6, 1.4)  # every style factor is drawn uniformly in this range
# per motion: (cycles per frame, leg swing rad, speed in frame widths per frame)
_GAIT = {"walking": (0.045, 0.45, 0.008), "jogging": (0.07, 0.65, 0.014), "running": (0.095, 0.85, 0.022)}
_GESTURE_FREQ = {"boxing": 0.06, "handclapping": 0.07, "handwaving": 0.05}
# per scenario: (background level, figure level, scale, texture)
_SCENES = {1: (0.80, 0.20, 1.0, 0.0), 2: (0.78, 0.22, 0.75, 0.0), 3: (0.62, 0.10, 1.0, 0.08), 4: (0.22, 0.70, 1.0, 0.0)}


@dataclass(frozen=True)
class WalkerStyle:
    """A person's hidden style: factors (around 1) on frequency, amplitude, speed and arm swing."""

    frequency: float
    amplitude: float
    speed: float
    arm_swing: float

    def properties(self) -> list[float]:
        """The normalised hidden properties ``(f - lo) / (hi - lo)`` (the oracle's context)."""
        lo, hi = _STYLE_RANGE
        return [round((v - lo) / (hi - lo), 6) for v in asdict(self).values()]


def person_styles(seed: int = 0, persons: int = NUM_PERSONS) -> list[WalkerStyle]:
    """The persons' styles (person ``p`` is ``styles[p - 1]``), drawn from ``seed``."""
    rng = np.random.default_rng([seed, 7])
    return [WalkerStyle(*(float(x) for x in rng.uniform(*_STYLE_RANGE, size=4))) for _ in range(persons)]


def _limb(root: np.ndarray, angles: list[float], lengths: list[float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Segments of a chain from ``root``; angles are from straight down, counter-clockwise, cumulative."""
    segments, point, total = [], root, 0.0
    for angle, length in zip(angles, lengths):
        total += angle
        nxt = point + length * np.array([math.sin(total), -math.cos(total)])
        segments.append((point, nxt))
        point = nxt
    return segments


def _pose(motion: str, style: WalkerStyle, t: int, phase: float) -> tuple[float, list, list]:
    """``(forward displacement, [left leg, right leg] angles, [left arm, right arm] angles)`` at frame t."""
    if motion in _GAIT:
        freq, swing, speed = _GAIT[motion]
        w = 2 * math.pi * freq * style.frequency * t + phase
        leg = swing * style.amplitude
        legs = [[leg * math.sin(w), max(0.0, -leg * math.sin(w + 0.6))],
                [leg * math.sin(w + math.pi), max(0.0, -leg * math.sin(w + math.pi + 0.6))]]
        arm = 0.7 * swing * style.arm_swing
        arms = [[-arm * math.sin(w), -0.4 - 0.3 * style.arm_swing], [-arm * math.sin(w + math.pi), -0.4]]
        return speed * style.speed * t, legs, arms
    w = 2 * math.pi * _GESTURE_FREQ[motion] * style.frequency * t + phase
    a = style.amplitude
    legs = [[0.12, 0.0], [-0.12, 0.0]]
    if motion == "boxing":  # alternate punches forward
        arms = [[1.2 + 0.35 * a * math.sin(w), -1.4 * (0.5 + 0.5 * math.cos(w)) * style.arm_swing],
                [1.2 - 0.35 * a * math.sin(w), -1.4 * (0.5 - 0.5 * math.cos(w)) * style.arm_swing]]
    elif motion == "handclapping":  # both forearms meet in front and part again
        open_ = 0.5 + 0.5 * math.sin(w)
        arms = [[1.1, -0.3 - 0.9 * a * open_], [1.1, -0.3 - 0.9 * a * open_ + 0.2 * style.arm_swing]]
    else:  # handwaving: both arms raised, waving to the sides
        arms = [[2.6 + 0.45 * a * math.sin(w), 0.3 * style.arm_swing], [-2.6 - 0.45 * a * math.sin(w), -0.3]]
    return 0.0, legs, arms


def _draw(segments: list, head: tuple[np.ndarray, float], px: np.ndarray, width: float) -> np.ndarray:
    """Coverage ``[S, S]`` in [0, 1] of thick segments and a disc at pixel centres ``px`` ``[S, S, 2]``
    (1-pixel anti-aliasing)."""
    size = px.shape[0]
    dist = np.full((size, size), np.inf)
    for a, b in segments:
        ab = b - a
        t = np.clip(((px - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        dist = np.minimum(dist, np.linalg.norm(px - (a + t[..., None] * ab), axis=-1) - width / 2)
    centre, radius = head
    dist = np.minimum(dist, np.linalg.norm(px - centre, axis=-1) - radius)
    return np.clip(0.5 - dist * size, 0.0, 1.0)


def render_video(style: WalkerStyle, motion: str, scenario: int, *, frames: int = 40, image_size: int = 64,
                 rng: np.random.Generator | None = None) -> np.ndarray:
    """One video, uint8 ``[frames, 3, S, S]`` (gray repeated to 3 channels).

    Raises:
        ValueError: an unknown motion or scenario.
    """
    if motion not in WALKER_MOTIONS or scenario not in _SCENES:
        raise ValueError(f"render_video: motion must be one of {WALKER_MOTIONS} and scenario 1-4, "
                         f"got {motion!r}, {scenario!r}")
    rng = np.random.default_rng(0) if rng is None else rng
    bg, fg, scale, texture = _SCENES[scenario]
    height = 0.55 * scale  # figure height in frame units
    thigh = shin = 0.24 * height
    upper = fore = 0.18 * height
    direction = 1.0 if rng.random() < 0.5 else -1.0
    phase = float(rng.uniform(0, 2 * math.pi))
    if motion in _GAIT:  # the walk is centred in the view; fast runs enter and leave it, as in KTH
        travel = _GAIT[motion][2] * style.speed * (frames - 1)
        start = 0.5 - direction * travel / 2
    else:
        start = 0.5 + float(rng.uniform(-0.1, 0.1))
    c = (np.arange(image_size) + 0.5) / image_size
    px = np.stack(np.meshgrid(c, 1.0 - c), -1)  # [S, S, 2] pixel centres, y up
    background = bg + texture * np.sin(2 * math.pi * (3 * c[None, :] + 2 * c[:, None]) + float(rng.uniform(0, 6)))
    ground = 0.5 - 0.45 * height
    out = np.empty((frames, image_size, image_size), np.float32)
    for t in range(frames):
        forward, legs, arms = _pose(motion, style, t, phase)
        x = start + direction * forward
        hip = np.array([x, ground + thigh + shin])
        neck = hip + np.array([0.0, 0.42 * height])
        segs = [(hip, neck)]
        for leg in legs:
            segs += _limb(hip, [direction * a for a in leg], [thigh, shin])
        for arm in arms:
            segs += _limb(neck, [direction * a for a in arm], [upper, fore])
        head = (neck + np.array([0.0, 0.09 * height]), 0.075 * height)
        cover = _draw(segs, head, px, width=0.045 * height)
        out[t] = background * (1 - cover) + fg * cover
    gray = np.clip(np.round(out * 255), 0, 255).astype(np.uint8)
    return np.repeat(gray[:, None], 3, axis=1)


def _group_arrays(style: WalkerStyle, motion: str, *, frames: int, image_size: int, seed: int, person: int
                  ) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    videos, records = [], []
    for k, scenario in enumerate(range(1, NUM_SCENARIOS + 1)):
        rng = np.random.default_rng([seed, person, WALKER_MOTIONS.index(motion), scenario])
        videos.append(render_video(style, motion, scenario, frames=frames, image_size=image_size, rng=rng))
        records.append({"scenario": scenario, "start": k * frames, "frames": frames})
    pix = np.concatenate(videos)
    starts = np.zeros(len(pix), bool)
    starts[::frames] = True
    return video_shard_arrays(pix, np.repeat(np.arange(NUM_SCENARIOS), frames), starts), records


def generate_walkers(out: str | Path, *, persons: int = NUM_PERSONS, frames: int = 40, image_size: int = 64,
                     seed: int = 0, progress: bool = True) -> dict:
    """Writes the ``walkers`` dataset (module docstring) to ``out``; resumes a partial one.

    Args:
        out: dataset directory.
        persons: the first N persons (25 in the full benchmark; persons 17+ are the test split).
        frames: frames per video (4 videos, one per scenario, per (person, motion) group).
        image_size: frame size S.
        seed: the styles' and the videos' seed.
        progress: show a tqdm bar over groups.

    Returns:
        The manifest (also ``out/manifest.json``).

    Raises:
        ValueError: ``persons`` not in 1-25, ``frames`` < 2, ``image_size`` < 8, or ``out`` holds a
            dataset made with other settings.
    """
    from tqdm.auto import tqdm  # lazy: the generator's only progress bar

    if not 1 <= persons <= NUM_PERSONS or frames < 2 or image_size < 8:
        raise ValueError(f"generate_walkers: need 1 <= persons <= {NUM_PERSONS}, frames >= 2, image_size >= 8; "
                         f"got {persons}, {frames}, {image_size}")
    out = Path(out)
    settings = {"dataset": "walkers", "catalogue": "walkers", "image_size": image_size, "seed": seed,
                "frames_per_video": frames}
    styles = person_styles(seed)
    with directory_lock(out, purpose="evf-rl generate --catalogue walkers"):
        manifest = read_manifest(out) if (out / "manifest.json").exists() else {**settings, "shards": {}, "groups": {}}
        clash = {k: (manifest.get(k), v) for k, v in settings.items() if manifest.get(k) != v}
        if clash:
            raise ValueError(f"generate_walkers: {out} holds a dataset made with other settings "
                             f"(key: (existing, requested)) {clash}; use another --out")
        groups = [(p, m) for p in range(1, persons + 1) for m in WALKER_MOTIONS]
        for person, motion in tqdm(groups, desc="walkers", unit="group", disable=None if progress else True):
            oid = (person - 1) * len(WALKER_MOTIONS) + WALKER_MOTIONS.index(motion)
            split = "seen" if person in TRAIN_PERSONS else "unseen"
            style = styles[person - 1]
            expect = {"image_size": image_size, "seed": seed, "split": split, "frames_per_video": frames}
            entry = existing_shard_entry(out, oid, expect)
            if entry is None:
                arrays, records = _group_arrays(style, motion, frames=frames, image_size=image_size, seed=seed,
                                                person=person)
                spec = {"family": "walker", "person": person, "action": motion, "style": asdict(style),
                        "hidden_properties": style.properties()}
                entry = write_shard(out, oid, arrays, {**expect, "spec": spec, "videos": records},
                                    overwrite=True).manifest_entry()
            manifest["shards"][f"{oid:04d}"] = entry
            manifest["groups"][str(oid)] = {"person": person, "action": motion, "split": split}
            write_manifest(out, manifest)  # after every group: an interrupted run resumes from here
    return manifest
