"""Experience in, shards out: :class:`~evf_rl.envs.PushingEnv` rollouts and collector batches stored in
the dataset format.

Each step of a ``PushingEnv`` rollout holds its executed push under ``("next", "push", ...)``: 12
frames, the per-frame actions, object poses, pusher positions and pusher masks. :func:`write_rollouts`
stitches the consecutive steps of one trajectory into one segment of pushes (as ``evf-rl generate``
stitches an object's pushes), groups them by the env's ``"object_id"``, and adds them to a dataset
with :func:`~evf_rl.data.shards.append_pushes`: a new object gets a new shard, an object that has one
gets its pushes appended, atomically, with the manifest committed last.

Dimensions: n steps, F frames per push, S = H = W the image size.

Reference: paper §4 (Omnipush: stitched pushes of one object, 12 frames per push), §4.3 (pushes gathered
online become experience of the object).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal, Mapping

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from evf_rl.data.shards import ARRAY_DTYPES, MANIFEST_NAME, NewPushes, append_pushes, dataset_versions, read_manifest
from evf_rl.envs.objects import ObjectSpec, catalogue_names
from evf_rl.envs.objects import catalogue as get_catalogue

__all__ = ["write_rollouts"]

DEFAULT_CATALOGUE = "omnipush-sim"
# shard array: (its per-frame shape in a push entry, "S" the image size; the dtype it must have, None: floating)
_PUSH_ENTRIES: dict[str, tuple[tuple[int | str, ...], torch.dtype | None]] = {
    "pixels": ((3, "S", "S"), torch.uint8),
    "action": ((4,), None),
    "object_pose": ((3,), None),
    "pusher_pos": ((2,), None),
    "pusher_mask": ((1, "S", "S"), torch.bool),
}


def _key(*parts: NestedKey) -> tuple[str, ...]:
    return tuple(p for part in parts for p in ((part,) if isinstance(part, str) else part))


def write_rollouts(
    rollouts: TensorDictBase,
    root: str | os.PathLike,
    *,
    catalogue: str | None = None,
    specs: Mapping[int, ObjectSpec | Mapping[str, Any]] | None = None,
    split: Literal["seen", "unseen"] | None = None,
    seed: int | None = None,
    wait_s: float = 60.0,
    push_key: NestedKey = "push",
    pixels_key: NestedKey = "pixels",
    action_key: NestedKey = "action",
    object_pose_key: NestedKey = "object_pose",
    pusher_pos_key: NestedKey = "pusher_pos",
    pusher_mask_key: NestedKey = "pusher_mask",
    object_id_key: NestedKey = "object_id",
    done_key: NestedKey = "done",
    traj_ids_key: NestedKey = ("collector", "traj_ids"),
    mask_key: NestedKey = ("collector", "mask"),
) -> dict:
    """Stores the pushes of ``PushingEnv`` rollouts as shards of the dataset in ``root``.

    ``rollouts`` is what ``env.rollout(...)`` returns (batch ``[T]``, or ``[B, T]`` from a batched
    env: time last, each row split into trajectories after a ``("next", done_key)`` step) or a
    ``torchrl.collectors.Collector`` batch (any shape, with ``traj_ids_key``; a ``mask_key`` drops
    padding). The steps of one trajectory and one object are stitched pushes, one segment of the
    object's shard (``segment_start`` at its first frame); the last frame interval of a push that
    another follows is the pusher's move to that push's start, ``[x, y] / (VIEW_SIZE / 2)`` with zero
    velocity, as :mod:`evf_rl.data.generate` records it (the env's own last row, the pusher at rest,
    stays on a trajectory's last push). A trajectory cut between two collector batches becomes two
    segments. Each shard's ``meta.json`` is the generator's: the object's spec, split, ``num_pushes``,
    ``frames_per_push``, ``image_size``, ``seed``, ``num_recentres``; the manifest records the
    catalogue and the simulator's versions, so ``EpisodicDataset(root)`` and ``evf-rl evaluate``
    read the result like generated data.

    Args:
        rollouts: the steps (see above).
        root: the dataset directory: created if missing; an existing dataset must share the
            catalogue, image size, frames per push and simulator releases.
        catalogue: the catalogue of the objects' ids (default: the dataset's, else ``"omnipush-sim"``);
            a new object's spec and split come from it.
        specs: ``{object_id: spec}`` overriding the catalogue (for ids outside it or a catalogue that
            is not registered); an object with a shard must keep its spec.
        split: the split of new shards (default: the catalogue's ``seen`` / ``unseen`` of each id).
        seed: recorded as the new shards' seed (the env's, if known).
        wait_s: how long to wait for another writer of ``root`` (:func:`evf_rl.utils.io.directory_lock`).
        push_key, pixels_key, action_key, object_pose_key, pusher_pos_key, pusher_mask_key,
            object_id_key, done_key: the env's keys (read under ``"next"``).
        traj_ids_key, mask_key: the collector's trajectory ids and padding mask (used when present).

    Returns:
        The dataset's manifest after the write.

    Raises:
        ValueError: a key is missing or of the wrong shape or dtype (the message names it), an object
            id is negative (a ``PushingEnv`` built from a spec has id -1: build it with a catalogue
            ``object_id``), a new object has no spec or split, or the data clash with the dataset's.
        FileExistsError: another writer holds the dataset's lock past ``wait_s``.

    Examples:
        >>> import tempfile
        >>> from evf_rl.data import EpisodicDataset
        >>> from evf_rl.envs import PushingEnv
        >>> env = PushingEnv(object_id=3, image_size=32, seed=0)
        >>> root = tempfile.mkdtemp()
        >>> manifest = write_rollouts(env.rollout(2), root, seed=0)
        >>> manifest["shards"]["0003"]["num_frames"], manifest["catalogue"]
        (24, 'omnipush-sim')
        >>> EpisodicDataset(root, split="all", clip_length=6, support_size=1).num_frames(3)
        24
        >>> env.close()
    """
    if not isinstance(rollouts, TensorDictBase):
        raise TypeError(f"write_rollouts: rollouts must be a TensorDict of env steps, got {type(rollouts).__name__}")
    push = _key("next", push_key)
    entries = {"pixels": _key(push, pixels_key), "action": _key(push, action_key),
               "object_pose": _key(push, object_pose_key), "pusher_pos": _key(push, pusher_pos_key),
               "pusher_mask": _key(push, pusher_mask_key)}
    oid_key, done = _key("next", object_id_key), _key("next", done_key)
    steps, runs = _steps_in_order(rollouts.select(*entries.values(), oid_key, done, _key(traj_ids_key),
                                                  _key(mask_key), strict=False),
                                  done_key=done, traj_ids_key=_key(traj_ids_key), mask_key=_key(mask_key))
    arrays = _push_arrays(steps, entries)
    oids = _object_ids(steps, oid_key)
    by_object = _stitch(arrays, oids, runs)
    root = Path(root)
    if catalogue is None and (root / MANIFEST_NAME).exists():
        catalogue = read_manifest(root).get("catalogue")
    catalogue = catalogue or DEFAULT_CATALOGUE
    pushes = {oid: NewPushes(a, *_spec_and_split(oid, catalogue, specs, split)) for oid, a in by_object.items()}
    return append_pushes(root, pushes, frames_per_push=arrays["pixels"].shape[1], seed=seed, wait_s=wait_s,
                         settings={"catalogue": catalogue, "versions": dataset_versions()},
                         purpose="evf_rl.data.write_rollouts")


def _steps_in_order(td: TensorDictBase, *, done_key: tuple[str, ...], traj_ids_key: tuple[str, ...],
                    mask_key: tuple[str, ...]) -> tuple[TensorDictBase, np.ndarray]:
    """The steps flat ``[n]``, each trajectory's in time order, and a run id per step (a run: the
    consecutive steps of one trajectory)."""
    td = td.contiguous()
    if td.batch_dims == 0:
        td = td.unsqueeze(0)
    if td.get(traj_ids_key, None) is not None:
        flat = td.reshape(-1)
        runs = flat.get(traj_ids_key).reshape(len(flat), -1)[:, 0].cpu().numpy()
    else:
        rows = td.reshape(-1, td.shape[-1])  # time is the last batch dimension
        r, t = rows.shape
        after_done = np.zeros((r, t), np.int64)
        done = rows.get(done_key, None)
        if done is not None:
            after_done[:, 1:] = np.cumsum(done.reshape(r, t, -1).any(-1).cpu().numpy()[:, :-1], axis=1)
        runs = (np.arange(r)[:, None] * (t + 1) + after_done).reshape(-1)
        flat = rows.reshape(-1)
    mask = flat.get(mask_key, None)
    if mask is not None:
        keep = mask.reshape(len(flat), -1).all(-1).cpu().numpy()
        flat, runs = flat[torch.from_numpy(keep)], runs[keep]
    if not len(flat):
        raise ValueError("write_rollouts: the rollouts hold no steps")
    return flat, runs


def _push_arrays(steps: TensorDictBase, entries: Mapping[str, tuple[str, ...]]) -> dict[str, np.ndarray]:
    """``{shard array: [n, F, ...]}`` of the steps' pushes, checked and in the shard's dtypes."""
    n = len(steps)
    pixels = steps.get(entries["pixels"], None)
    if pixels is None or pixels.ndim != 5:
        got = None if pixels is None else list(pixels.shape)
        raise ValueError(f"write_rollouts: {entries['pixels']!r} must hold each step's push frames [n, F, 3, S, S] "
                         f"(PushingEnv steps), got {got}")
    f, s = pixels.shape[1], pixels.shape[-1]
    out = {}
    for name, key in entries.items():
        tail, dtype = _PUSH_ENTRIES[name]
        want = [n, f, *(s if d == "S" else d for d in tail)]
        value = steps.get(key, None)
        ok = value is not None and list(value.shape) == want and (
            value.dtype == dtype if dtype is not None else value.dtype.is_floating_point)
        if not ok or f < 2:
            got = None if value is None else f"{list(value.shape)} {value.dtype}"
            raise ValueError(f"write_rollouts: {key!r} must be {want} {dtype or 'float'} with F >= 2, got {got}")
        out[name] = value.detach().cpu().numpy().astype(ARRAY_DTYPES[name], copy=False)
    return out


def _object_ids(steps: TensorDictBase, key: tuple[str, ...]) -> np.ndarray:
    oids = steps.get(key, None)
    if oids is None or oids.dtype.is_floating_point or oids.numel() != len(steps):
        got = None if oids is None else f"{list(oids.shape)} {oids.dtype}"
        raise ValueError(f"write_rollouts: {key!r} must be each step's integer object id [n], got {got}")
    oids = oids.reshape(-1).cpu().numpy().astype(np.int64)
    if (oids < 0).any():
        raise ValueError(f"write_rollouts: {key!r} holds {int(oids.min())}, the id of a PushingEnv built from a "
                         f"spec; build the env with a catalogue object_id (and pass specs= for objects outside it)")
    return oids


def _stitch(arrays: Mapping[str, np.ndarray], oids: np.ndarray, runs: np.ndarray) -> dict[int, dict[str, np.ndarray]]:
    """Each object's steps as shard arrays: pushes in order, a segment per run of consecutive steps."""
    # lazy: the simulator's constants load only when pushes are written
    from evf_rl.envs.pushing import VIEW_SIZE

    n, f = arrays["pixels"].shape[:2]
    starts = np.ones(n, bool)
    starts[1:] = (runs[1:] != runs[:-1]) | (oids[1:] != oids[:-1])
    action = arrays["action"].copy()
    followed = np.flatnonzero(~starts[1:])  # pushes that the next step continues
    action[followed, f - 1, :2] = np.clip(arrays["pusher_pos"][followed + 1, 0] / (VIEW_SIZE / 2), -1.0, 1.0)
    action[followed, f - 1, 2:] = 0.0
    stitched = dict(arrays, action=action)
    out = {}
    for oid in dict.fromkeys(oids.tolist()):  # objects in order of appearance
        sel = np.flatnonzero(oids == oid)
        segment_start = np.zeros((len(sel), f), bool)
        segment_start[:, 0] = starts[sel]
        segment_start[0, 0] = True
        out[int(oid)] = {name: a[sel].reshape(len(sel) * f, *a.shape[2:]) for name, a in stitched.items()}
        out[int(oid)].update(push_index=np.repeat(np.arange(len(sel), dtype=np.int32), f),
                             segment_start=segment_start.reshape(-1))
    return out


def _spec_and_split(object_id: int, catalogue: str, specs: Mapping[int, Any] | None,
                    split: str | None) -> tuple[dict | None, str | None]:
    """The spec and split of one object's new pushes: ``specs``' entry, else the catalogue's."""
    if split not in (None, "seen", "unseen"):
        raise ValueError(f"write_rollouts: split must be 'seen', 'unseen' or None, got {split!r}")
    if specs is not None and object_id in specs:
        spec = specs[object_id]
        return (spec.to_dict() if isinstance(spec, ObjectSpec) else dict(spec)), split
    if catalogue.split(":")[0] not in catalogue_names():
        return None, split  # an unregistered catalogue (e.g. synthetic data): only existing shards can grow
    cat = get_catalogue(catalogue)
    if object_id >= len(cat):
        raise ValueError(f"write_rollouts: object_id {object_id} is not in catalogue {catalogue!r} "
                         f"({len(cat)} objects); pass specs={{{object_id}: spec}}")
    member = next((name for name in ("seen", "unseen") if name in cat.splits and object_id in cat.split(name)), None)
    return cat.objects[object_id].to_dict(), split or member
