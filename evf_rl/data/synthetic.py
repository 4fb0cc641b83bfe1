"""A MuJoCo-free synthetic pushing dataset: squares that slide under a pusher, with a hidden gain.

Each object is a coloured square; a hidden per-object ``gain`` (how far the square slides per unit of
pusher motion, the stand-in for mass/friction) is the property no single frame shows. Objects come in
look-alike pairs (same size and colour, different gain), so a model only predicts well if it infers
the gain from the support videos: the smallest honest test bed for EVF's context.

The files follow the shard format of :mod:`evf_rl.data.shards` exactly (12 frames per push, the
4-d per-frame action of :mod:`evf_rl.envs.pushing`), so everything downstream (``EpisodicDataset``,
training, evaluation) runs on it unchanged. Tests and the CLI smoke tests use it to stay fast.

Reference: ``docs/benchmark.md`` (hidden properties that no single frame shows).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evf_rl.data.shards import write_manifest, write_shard

__all__ = ["write_synthetic_dataset", "synthetic_object_arrays"]

_FRAMES_PER_PUSH = 12  # evf_rl.envs.pushing.FRAMES_PER_PUSH, kept local so this module needs no MuJoCo
_VIEW = 0.30  # metres across the view (evf_rl.envs.pushing.VIEW_SIZE)
_PUSH_STEP = 0.05 / (_FRAMES_PER_PUSH - 1)  # pusher travel per frame, metres


def _object_params(object_id: int, seed: int) -> dict:
    pair = object_id // 2  # objects 2k and 2k+1 look the same
    look = np.random.default_rng([seed, pair, 0])
    hidden = np.random.default_rng([seed, object_id, 1])
    return {
        "side": float(look.uniform(0.04, 0.08)),
        "rgb": look.uniform(0.3, 1.0, size=3).tolist(),
        "gain": float(hidden.uniform(0.3, 1.0)),
    }


def _draw(canvas: np.ndarray, xy: np.ndarray, half: float, rgb: np.ndarray) -> None:
    size = canvas.shape[-1]
    c0 = int(round((xy[0] - half) / _VIEW * size + size / 2))
    c1 = int(round((xy[0] + half) / _VIEW * size + size / 2))
    r0 = int(round(size / 2 - (xy[1] + half) / _VIEW * size))
    r1 = int(round(size / 2 - (xy[1] - half) / _VIEW * size))
    r0, r1, c0, c1 = max(r0, 0), min(r1, size), max(c0, 0), min(c1, size)
    if r1 > r0 and c1 > c0:
        canvas[:, r0:r1, c0:c1] = rgb[:, None, None]


def synthetic_object_arrays(
    object_id: int, *, num_pushes: int, image_size: int = 32, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict]:
    """Arrays of one object's shard and its spec dict (``family="square"``, hidden ``gain``)."""
    params = _object_params(object_id, seed)
    rng = np.random.default_rng([seed, object_id, 2])
    n = num_pushes * _FRAMES_PER_PUSH
    half, pusher_r = params["side"] / 2, 0.01
    rgb = (np.asarray(params["rgb"]) * 255).astype(np.uint8)
    pixels = np.full((n, 3, image_size, image_size), 140, np.uint8)
    pose = np.zeros((n, 3), np.float32)
    pusher = np.zeros((n, 2), np.float32)
    velocity = np.zeros((n, 2), np.float32)
    obj = np.zeros(2)
    for p in range(num_pushes):
        # push back toward the centre when the square has drifted
        towards = np.arctan2(-obj[1], -obj[0])
        angle = towards + rng.uniform(-1.0, 1.0) if np.linalg.norm(obj) > 0.04 else rng.uniform(-np.pi, np.pi)
        d = np.array([np.cos(angle), np.sin(angle)])
        # the pusher starts just behind the face it pushes on (a square's support distance along d)
        reach = half * (abs(d[0]) + abs(d[1])) + pusher_r + 0.002
        pos = obj - d * reach
        for k in range(_FRAMES_PER_PUSH):
            t = p * _FRAMES_PER_PUSH + k
            pose[t, :2], pusher[t] = obj, pos
            canvas = pixels[t]
            _draw(canvas, obj, half, rgb)
            _draw(canvas, pos, pusher_r, np.array([30, 30, 30], np.uint8))
            if k < _FRAMES_PER_PUSH - 1:
                velocity[t] = d
                pos = pos + d * _PUSH_STEP
                obj = obj + d * _PUSH_STEP * params["gain"]
    action = np.zeros((n, 4), np.float32)
    action[:-1, :2] = pusher[1:] / (_VIEW / 2)
    action[:, 2:] = velocity
    cols = (pusher[:, 0] / _VIEW + 0.5) * image_size
    rows = (0.5 - pusher[:, 1] / _VIEW) * image_size
    yy, xx = np.mgrid[0:image_size, 0:image_size] + 0.5
    radius_px = max(pusher_r / _VIEW * image_size, 0.75)
    mask = (yy[None] - rows[:, None, None]) ** 2 + (xx[None] - cols[:, None, None]) ** 2 <= radius_px**2
    segment_start = np.zeros(n, bool)
    segment_start[0] = True
    arrays = {
        "pixels": pixels,
        "action": action.clip(-1, 1),
        "object_pose": pose,
        "pusher_pos": pusher,
        "pusher_mask": mask[:, None],
        "push_index": np.repeat(np.arange(num_pushes, dtype=np.int32), _FRAMES_PER_PUSH),
        "segment_start": segment_start,
    }
    spec = {"name": f"square-{object_id:03d}", "family": "square", "params": {"side": params["side"]},
            "rgba": [*params["rgb"], 1.0], "gain": params["gain"], "weights": [], "mass": params["gain"],
            "friction": 0.0, "hidden_properties": [params["gain"]]}
    return arrays, spec


def write_synthetic_dataset(
    root: str | Path,
    *,
    objects: int = 6,
    unseen: int = 2,
    pushes_per_object: int = 8,
    image_size: int = 32,
    seed: int = 0,
) -> Path:
    """Write a synthetic dataset (shards + manifest) of sliding squares.

    Args:
        root: output directory.
        objects: total objects; the last ``unseen`` are the ``"unseen"`` split, the rest ``"seen"``.
        unseen: how many objects are held out.
        pushes_per_object: stitched pushes per object (12 frames each).
        image_size: frame side in pixels.
        seed: controls looks, hidden gains and push directions.

    Returns:
        ``root`` as a Path.

    Examples:
        >>> import tempfile
        >>> from evf_rl.data import EpisodicDataset
        >>> root = write_synthetic_dataset(tempfile.mkdtemp(), objects=4, unseen=1, pushes_per_object=3)
        >>> EpisodicDataset(root, split="seen", clip_length=4, support_size=2, support_length=4).num_objects
        3
    """
    if not 0 <= unseen < objects:
        raise ValueError(f"need 0 <= unseen < objects, got unseen={unseen}, objects={objects}")
    root = Path(root)
    entries = {}
    for oid in range(objects):
        arrays, spec = synthetic_object_arrays(oid, num_pushes=pushes_per_object, image_size=image_size, seed=seed)
        split = "unseen" if oid >= objects - unseen else "seen"
        meta = {"spec": spec, "split": split, "num_pushes": pushes_per_object,
                "frames_per_push": _FRAMES_PER_PUSH, "seed": seed, "source": "synthetic"}
        info = write_shard(root, oid, arrays, meta)
        entries[f"{oid:04d}"] = info.manifest_entry()
    write_manifest(root, {
        "catalogue": "synthetic-squares", "split": "all", "seed": seed, "image_size": image_size,
        "frames_per_push": _FRAMES_PER_PUSH, "pushes_per_object": pushes_per_object, "shards": entries,
    })
    return root
