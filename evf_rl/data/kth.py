"""KTH Action in the library's shard format (``evf-rl prepare-kth``): action-free video for the paper's
second experiment.

The KTH dataset (Schuldt, Laptev and Caputo, ICPR 2004) has 25 persons performing 6 actions
(boxing, handclapping, handwaving, jogging, running, walking) in 4 scenarios (d1 outdoors, d2
outdoors with scale variation, d3 outdoors in different clothes, d4 indoors), one AVI per
(person, action, scenario): ``<action>/personNN_<action>_dK_uncomp.avi`` (or all AVIs in one
folder). The optional ``00sequences.txt`` lists each video's sub-sequences as 1-based inclusive frame
ranges (``person01_boxing_d1  frames  1-95, 96-185, ...``).

The conversion, as the paper's small datasets:

* **one shard per (person, action) group**: the group's videos one after another, each video (or,
  with ``00sequences.txt``, each listed sub-sequence) a segment (``segment_start``), its video index
  in ``push_index``; ``meta.json`` records per video its file, scenario, first frame and frame
  ranges. Object id = ``(person - 1) * 6 + action index`` (the order above), so ids are stable.
* **frames**: decoded with OpenCV, converted to grayscale, centre-cropped to a square and resized to
  ``image_size`` (area interpolation), the gray level **repeated to 3 channels** (the library's
  frames are RGB; a colour model then sees a gray video).
* **no actions**: ``action`` is ``[N, 0]``; the pose, pusher and mask arrays of the format are zeros.
* **split by person** as SVG (Denton and Fergus, ICML 2018) and SAVP (Lee et al., 2018): persons 1-16
  are ``"seen"`` (training), 17-25 ``"unseen"`` (test).

It resumes (a group whose shard is valid and made with the same settings is kept) and writes every
shard atomically; a missing, unreadable or empty video raises :class:`KTHError` naming the file.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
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

__all__ = ["KTH_ACTIONS", "KTHError", "KTHVideo", "PrepareKTHSettings", "find_kth_videos", "prepare_kth",
           "read_sequences"]

log = logging.getLogger(__name__)

KTH_ACTIONS = ("boxing", "handclapping", "handwaving", "jogging", "running", "walking")
TRAIN_PERSONS = range(1, 17)
"""Persons 1-16 train, 17-25 test (the SVG / SAVP split of KTH)."""
_NAME = re.compile(r"^person(\d\d)_([a-z]+)_d(\d)(?:_uncomp)?\.avi$")


class KTHError(ValueError):
    """A KTH source file is missing, unreadable or not in the dataset's naming scheme."""


@dataclass(frozen=True)
class KTHVideo:
    """One KTH AVI: ``personNN_<action>_dK_uncomp.avi``."""

    path: Path
    person: int
    action: str
    scenario: int
    ranges: tuple[tuple[int, int], ...] = field(default=())
    """1-based inclusive frame ranges from ``00sequences.txt`` (empty: the whole video)."""

    @property
    def key(self) -> str:
        return f"person{self.person:02d}_{self.action}_d{self.scenario}"

    @property
    def group_id(self) -> int:
        return (self.person - 1) * len(KTH_ACTIONS) + KTH_ACTIONS.index(self.action)


def read_sequences(path: str | Path) -> dict[str, tuple[tuple[int, int], ...]]:
    """``{"person01_boxing_d1": ((1, 95), (96, 185), ...)}`` from a KTH ``00sequences.txt``.

    Raises:
        KTHError: a line names frames that do not parse as ``a-b`` ranges.
    """
    out: dict[str, tuple[tuple[int, int], ...]] = {}
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        parts = line.split()
        if len(parts) < 3 or parts[1] != "frames" or not parts[0].startswith("person"):
            continue  # headers, blank lines
        try:
            ranges = tuple(tuple(int(x) for x in r.split("-")) for r in "".join(parts[2:]).split(",") if r)
        except ValueError:
            raise KTHError(f"{path}:{number}: cannot read the frame ranges {' '.join(parts[2:])!r}") from None
        if any(len(r) != 2 or r[0] < 1 or r[1] < r[0] for r in ranges):
            raise KTHError(f"{path}:{number}: frame ranges must be 'a-b' with 1 <= a <= b, got {parts[2:]}")
        out[parts[0]] = ranges  # type: ignore[assignment]
    return out


def find_kth_videos(src: str | Path) -> list[KTHVideo]:
    """Every KTH AVI under ``src`` (``<action>/`` folders or flat), with ``00sequences.txt`` ranges.

    Raises:
        KTHError: ``src`` does not exist or holds no AVI in the KTH naming scheme.
    """
    src = Path(src)
    if not src.is_dir():
        raise KTHError(f"{src}: not a directory (expected the KTH folder with <action>/personNN_... .avi files)")
    seq_files = sorted(src.rglob("00sequences.txt"))
    sequences = read_sequences(seq_files[0]) if seq_files else {}
    videos = []
    for path in sorted(src.rglob("*.avi")):
        m = _NAME.match(path.name)
        if m is None or m.group(2) not in KTH_ACTIONS:
            log.warning("skipping %s: not in the KTH naming scheme personNN_<action>_dK_uncomp.avi", path)
            continue
        person, action, scenario = int(m.group(1)), m.group(2), int(m.group(3))
        video = KTHVideo(path, person, action, scenario)
        videos.append(KTHVideo(path, person, action, scenario, sequences.get(video.key, ())))
    if not videos:
        raise KTHError(f"{src}: no AVI named personNN_<action>_dK_uncomp.avi (actions {', '.join(KTH_ACTIONS)})")
    return videos


def _decode(video: KTHVideo, image_size: int) -> np.ndarray:
    """uint8 ``[n, 3, S, S]``: gray, centre-cropped square, area-resized, repeated to 3 channels."""
    import cv2  # lazy: only the converter decodes video

    cap = cv2.VideoCapture(str(video.path))
    if not cap.isOpened():
        raise KTHError(f"{video.path}: OpenCV cannot open it (missing codec or a corrupt file)")
    frames = []
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
            h, w = gray.shape
            side = min(h, w)
            top, left = (h - side) // 2, (w - side) // 2
            square = gray[top:top + side, left:left + side]
            frames.append(cv2.resize(square, (image_size, image_size), interpolation=cv2.INTER_AREA))
    finally:
        cap.release()
    if not frames:
        raise KTHError(f"{video.path}: no frame could be decoded")
    gray = np.stack(frames)
    return np.repeat(gray[:, None], 3, axis=1)


def _segments(video: KTHVideo, n: int) -> list[tuple[int, int]]:
    """0-based ``[start, stop)`` frame windows of the video: its listed ranges (clipped to ``n``), or all."""
    if not video.ranges:
        return [(0, n)]
    out = [(a - 1, min(b, n)) for a, b in video.ranges if a - 1 < n]
    if not out:
        raise KTHError(f"{video.path}: 00sequences.txt lists frames {video.ranges} but the video has {n}")
    return out


def _group_arrays(videos: list[KTHVideo], image_size: int) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    pixels, segment_start, video_index, records = [], [], [], []
    start = 0
    for i, video in enumerate(videos):
        frames = _decode(video, image_size)
        windows = _segments(video, len(frames))
        first = start
        for a, b in windows:
            pixels.append(frames[a:b])
            starts = np.zeros(b - a, bool)
            starts[0] = True
            segment_start.append(starts)
            video_index.append(np.full(b - a, i, np.int32))
            start += b - a
        records.append({"file": video.path.name, "scenario": video.scenario, "start": first,
                        "frames": start - first, "ranges": [[a + 1, b] for a, b in windows]})
    arrays = video_shard_arrays(np.concatenate(pixels), np.concatenate(video_index), np.concatenate(segment_start))
    return arrays, records


@dataclass(kw_only=True)
class PrepareKTHSettings:
    """What ``evf-rl prepare-kth`` takes: :func:`prepare_kth`'s arguments, with its defaults (the
    command's options are derived from these fields, :mod:`evf_rl.settings`)."""

    src: Path
    """The KTH folder: ``<action>/personNN_<action>_dK_uncomp.avi`` (or all AVIs in one folder), with an
    optional 00sequences.txt."""
    out: Path
    """Dataset directory (created; rerun to resume)."""
    image_size: int = 64
    """Frame size (centre-cropped square, area-resized)."""
    progress: bool = True
    """Show a tqdm bar (groups done)."""


def prepare_kth(src: str | Path, out: str | Path, *, image_size: int = 64, progress: bool = True) -> dict:
    """Converts a local copy of KTH in ``src`` into a shard dataset in ``out`` (module docstring).

    Returns:
        The manifest (also ``out/manifest.json``): ``"dataset": "kth"``, ``"groups"`` (object id ->
        person, action, videos) and the shards.

    Raises:
        KTHError: ``src`` holds no KTH video, or a video cannot be read (the error names it).
        ValueError: ``image_size`` < 8, or ``out`` holds a dataset made with another size.
    """
    from tqdm.auto import tqdm  # lazy: the command's only progress bar

    if image_size < 8:
        raise ValueError(f"prepare_kth: image_size must be >= 8, got {image_size}")
    videos = find_kth_videos(src)
    groups: dict[int, list[KTHVideo]] = {}
    for video in videos:
        groups.setdefault(video.group_id, []).append(video)
    out = Path(out)
    with directory_lock(out, purpose="evf-rl prepare-kth"):
        manifest = read_manifest(out) if (out / "manifest.json").exists() else {
            "dataset": "kth", "image_size": image_size, "shards": {}, "groups": {}}
        if manifest.get("dataset") != "kth" or manifest.get("image_size") != image_size:
            raise ValueError(f"prepare_kth: {out} holds another dataset ({manifest.get('dataset')!r}, "
                             f"{manifest.get('image_size')} px); use another --out")
        for oid in tqdm(sorted(groups), desc="prepare-kth", unit="group", disable=None if progress else True):
            vids = sorted(groups[oid], key=lambda v: v.scenario)
            person, action = vids[0].person, vids[0].action
            split = "seen" if person in TRAIN_PERSONS else "unseen"
            expect = {"image_size": image_size, "split": split, "files": [v.path.name for v in vids]}
            entry = existing_shard_entry(out, oid, expect)
            if entry is None:
                arrays, records = _group_arrays(vids, image_size)
                spec = {"family": "kth", "person": person, "action": action}
                info = write_shard(out, oid, arrays, {**expect, "spec": spec, "videos": records}, overwrite=True)
                entry = info.manifest_entry()
            manifest["shards"][f"{oid:04d}"] = entry
            manifest["groups"][str(oid)] = {"person": person, "action": action, "split": split,
                                            "videos": [v.path.name for v in vids]}
            write_manifest(out, manifest)  # after every group: an interrupted run resumes from here
    return manifest
