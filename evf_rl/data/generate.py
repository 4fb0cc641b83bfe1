"""Parallel, resumable generation of the simulated Omnipush-style pushing dataset.

One shard per object (:mod:`evf_rl.data.shards`) holds ``pushes_per_object`` stitched random
pushes of ``FRAMES_PER_PUSH`` frames each; each object is one job for the spawned workers, the most
expensive first. Every object has its own physics model and its own seed
(``np.random.SeedSequence([seed, object_id])``); its frames are drawn after its simulation by
:class:`~evf_rl.envs.rendering.RasterRenderer`, each frame depending only on the object, its pose
and the pusher position. The data are therefore identical for any ``workers`` and after any resume.

Reliability: shards and ``manifest.json`` are written atomically after every shard. Rerunning the
command completes the missing shards, re-validates the others and regenerates those that fail.

Speed (``benchmarks/bench_generate.py``, against TorchRL's ``DMControlWrapper(from_pixels=True)``
stepping the same task frame by frame): frames are filled as 2-D polygons without GL (the
top-down orthographic view of flat-lit prisms: the GL renderer's frames up to edge pixels), many
per call, so the run is physics-bound: ``mj_step`` takes about 80 % of the CPU.

Reference: paper §4.1 (Omnipush: random 5 cm pushes, stitched per object).
"""

from __future__ import annotations

import argparse
import atexit
import concurrent.futures
import dataclasses
import logging
import math
import multiprocessing
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evf_rl.utils.io import directory_lock, locked_output
from evf_rl.data.generate_settings import GenerateSettings
from evf_rl.data.shards import (
    COMPAT_KEYS,
    ShardError,
    clean_stale_tmp,
    dataset_versions,
    existing_shard_entry,
    manifest_clashes,
    open_shard,
    read_manifest,
    shard_dir,
    write_manifest,
    write_shard,
)
from evf_rl.data.twins import start_pose, twin_stream
from evf_rl.data.walkers import NUM_PERSONS, generate_walkers
from evf_rl.envs.objects import ObjectSpec
from evf_rl.envs.objects import catalogue as get_catalogue
from evf_rl.envs.scene import FRAMES_PER_PUSH
from evf_rl.settings import add_arguments_from, settings_from_arguments

__all__ = ["GenerateSettings", "add_arguments", "generate_dataset", "main", "merge_datasets", "simulate_object",
           "simulate_objects"]

logger = logging.getLogger(__name__)

def simulate_objects(items: Sequence[tuple[int, ObjectSpec]], *, num_pushes: int, seed: int,
                     image_size: int, renderer=None, paired_twins: int = 0) -> dict[int, dict[str, np.ndarray]]:
    """Simulates and renders ``num_pushes`` stitched random pushes of each object.

    Each object is simulated on its own physics model from its own seed, its poses and pusher
    positions recorded, and its frames drawn afterwards in large vectorised batches (a frame
    depends only on the object, its pose and the pusher position).

    Args:
        items: ``(object_id, spec)`` pairs.
        num_pushes: P pushes per object.
        seed: dataset seed; object ``i`` draws from ``np.random.SeedSequence([seed, i])``.
        image_size: S.
        renderer: a :class:`~evf_rl.envs.rendering.RasterRenderer` of ``image_size`` to reuse (its
            objects are replaced); one is created if None.
        paired_twins: N > 0 pushes look-alike objects alike: every N pushes the object is placed
            at rest (a new segment) at a pose drawn, with those N pushes, from the stream its twins
            share (:func:`evf_rl.data.twins.twin_stream`), so twins start each segment at the same pose
            with the same first push. 0: the object's own stitched pushes, re-centred when it drifts.

    Returns:
        ``{object_id: arrays}`` with the shard arrays of :data:`evf_rl.data.shards.ARRAY_DTYPES`,
        N = P * 12 frames.
    """
    # lazy: MuJoCo and dm_control load only when a simulation runs
    from evf_rl.envs.pushing import pusher_mask_np
    from evf_rl.envs.rendering import RasterRenderer

    if renderer is None:
        renderer = RasterRenderer(image_size=image_size)
    if renderer.image_size != image_size:
        raise ValueError(f"simulate_objects: renderer must have image_size={image_size}, got {renderer.image_size}")
    result = {}
    for oid, spec in items:
        rng = np.random.default_rng(np.random.SeedSequence([seed, oid]))
        arrays, poses, pusher = simulate_object(spec, rng=rng, num_pushes=num_pushes, image_size=image_size,
                                                paired_twins=paired_twins, seed=seed)
        renderer.set_objects([spec])
        arrays["pixels"] = renderer.render(poses, pusher)
        arrays["pusher_mask"] = pusher_mask_np(arrays["pusher_pos"], image_size)
        result[oid] = arrays
    return result


def simulate_object(spec: ObjectSpec, *, rng: np.random.Generator, num_pushes: int, image_size: int = 64,
                    paired_twins: int = 0, seed: int = 0) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """One object's stitched pushes, simulated but not drawn (the physics stage of :func:`simulate_objects`).

    Args:
        spec: the object.
        rng: its random generator (:func:`simulate_objects` seeds it ``SeedSequence([seed, object_id])``).
        num_pushes: P pushes.
        image_size: S (the size of the model's offscreen buffer).
        paired_twins: see :func:`simulate_objects`.
        seed: the dataset seed (``paired_twins`` draws its segments' starts from it).

    Returns:
        ``(arrays, poses, pusher)``: the shard arrays but ``pixels`` and ``pusher_mask``
        (N = P * 12 frames), and the poses ``[N, 3]`` and pusher positions ``[N, 2]`` in float64
        for rendering (the arrays hold them as float32).
    """
    # lazy: MuJoCo and dm_control load only when a simulation runs
    from evf_rl.envs.pushing import (
        VIEW_SIZE,
        PushingPhysics,
        push_actions,
        recentre_if_drifted,
        recentre_radius,
        sample_push,
    )

    f = FRAMES_PER_PUSH
    n = num_pushes * f
    physics = PushingPhysics.from_spec(spec, image_size=image_size)
    poses, pusher = np.empty((n, 3)), np.empty((n, 2))
    action = np.zeros((n, 4), np.float32)
    segment_start = np.zeros(n, bool)
    physics.set_object_pose((0.0, 0.0, rng.uniform(-math.pi, math.pi)))
    for push in range(num_pushes):
        first = push * f
        physics.advance((0.0, 0.0))  # the object settles while the pusher moves to the next start
        if paired_twins:
            recentred = push % paired_twins == 0  # a new segment: placed where its twins are placed
            if recentred:
                rng = twin_stream(seed, spec, push // paired_twins)
                physics.set_object_pose(start_pose(rng, 0.5 * recentre_radius(spec)))
        else:
            recentred = recentre_if_drifted(physics)
        direction, start = sample_push(physics, rng)
        segment_start[first] = push == 0 or recentred
        action[first:first + f - 1] = push_actions(start, direction, steps=f - 1)
        if push > 0:  # the interval before this push teleports the pusher to its start
            action[first - 1, :2] = np.clip(start / (VIEW_SIZE / 2), -1, 1)  # velocity 0: the zeros it holds
        poses[first:first + f], pusher[first:first + f] = physics.execute_push(start, direction, frames=f)
    pusher32 = pusher.astype(np.float32)
    action[-1] = np.r_[np.clip(pusher32[-1] / (VIEW_SIZE / 2), -1, 1), 0.0, 0.0]
    arrays = {"action": action, "object_pose": poses.astype(np.float32), "pusher_pos": pusher32,
              "push_index": np.repeat(np.arange(num_pushes, dtype=np.int32), f), "segment_start": segment_start}
    return arrays, poses, pusher


# ----------------------------------------------------------------------------- workers
@dataclasses.dataclass(frozen=True)
class _Job:
    """One object's shard: simulated, rendered and written by a worker."""

    out: str
    object_id: int
    spec: dict
    split: str
    num_pushes: int
    seed: int
    image_size: int
    paired_twins: int = 0


def _run_job(job: _Job) -> tuple[int, dict]:
    arrays = simulate_objects([(job.object_id, ObjectSpec.from_dict(job.spec))], num_pushes=job.num_pushes,
                              seed=job.seed, image_size=job.image_size, paired_twins=job.paired_twins)[job.object_id]
    meta = {"spec": job.spec, "split": job.split, "num_pushes": job.num_pushes, "frames_per_push": FRAMES_PER_PUSH,
            "image_size": job.image_size, "seed": job.seed, "num_recentres": int(arrays["segment_start"].sum()) - 1}
    if job.paired_twins:  # recorded only when set: shards written before the setting stay valid
        meta["paired_twins"] = job.paired_twins
    return job.object_id, write_shard(job.out, job.object_id, arrays, meta).manifest_entry()


def _worker_init() -> None:
    """Runs in each spawned worker: it skips the interpreter's teardown (0.1-0.2 s of CPU per worker,
    which the pool's shutdown waits for) when the worker exits. Nothing needs finalising by then: every
    shard was written, fsynced and renamed, and ``multiprocessing`` has flushed its queues and streams."""
    atexit.register(os._exit, 0)


def _physics_cost(spec: ObjectSpec) -> float:
    """Relative simulation cost of an object: each extra convex part adds floor contacts.

    Measured per physics step while pushing (``mj_step``, this machine): one part 23-38 us,
    L/T (two parts) 32-43 us, omni (up to five parts) 56-77 us.
    """
    return 1.0 + 0.25 * (len(spec.parts) - 1)


def _schedule(object_ids: Sequence[int], costs: Sequence[float]) -> list[int]:
    """Objects in the order jobs are handed out: most expensive first (ties by id).

    With one job per object and idle workers taking the next one, this longest-first order leaves
    only cheap objects for the end, so no worker waits long on a straggler. The order never changes
    the data, only the schedule.
    """
    return [oid for _, oid in sorted(zip(costs, object_ids), key=lambda c: (-c[0], c[1]))]


def generate_dataset(out: str | os.PathLike | GenerateSettings, /, **overrides: Any) -> dict:
    """Generates (or completes) a pushing dataset.

    Args:
        out: the dataset directory (created if missing), or a whole :class:`GenerateSettings`.
        **overrides: fields of :class:`GenerateSettings` (they document every option), e.g.
            ``objects`` (the first N objects of the split, or explicit ids), ``pushes_per_object``,
            ``workers``, ``seed``, ``image_size``, ``num_shards`` / ``shard_index`` (one part of a job
            array; :func:`merge_datasets` of the parts equals a single run, checksums included).

    Returns:
        the manifest (also written to ``out/manifest.json``).

    Raises:
        ValueError: bad settings, or ``out`` holds a dataset made with other settings.

    Examples:
        >>> import tempfile
        >>> m = generate_dataset(tempfile.mkdtemp(), objects=1, pushes_per_object=2, image_size=16,
        ...                      progress=False)
        >>> m["shards"]["0000"]["num_frames"]
        24
    """
    s = (dataclasses.replace(out, **overrides) if isinstance(out, GenerateSettings)
         else GenerateSettings(out=Path(out), **overrides))
    if s.merge:
        raise ValueError("generate_dataset: merge is the command line's; call merge_datasets(out, sources)")
    if s.catalogue == "walkers":
        return _walkers(s)
    cat = get_catalogue(s.catalogue)
    ids = _selected_ids(cat, s)
    with directory_lock(s.out, purpose="evf-rl generate"):
        return _generate(s, cat, ids)


def _walkers(s: GenerateSettings) -> dict:
    if (s.split != "all" or s.num_shards != 1 or s.paired_twins or s.object_ids is not None
            or not isinstance(s.objects, (int, type(None)))):
        raise ValueError("generate_dataset: the walkers catalogue takes objects=N persons only (not split, "
                         "object ids, num_shards or paired_twins)")
    return generate_walkers(s.out, persons=s.objects or NUM_PERSONS, frames=s.frames_per_video,
                            image_size=s.image_size, seed=s.seed, progress=s.progress)


def _selected_ids(cat: Any, s: GenerateSettings) -> list[int]:
    """The objects of ``s.split`` that ``s.objects`` and the part ``s.shard_index`` select (checked)."""
    ids = cat.split(s.split)
    wanted = s.objects
    if s.object_ids is not None:
        if s.objects is not None:
            raise ValueError(f"generate_dataset: give objects ({s.objects}) or object_ids ({list(s.object_ids)}), "
                             f"not both")
        wanted = tuple(s.object_ids)
    if isinstance(wanted, int):
        if wanted < 1:
            raise ValueError(f"generate_dataset: objects must be >= 1, got {wanted}")
        ids = ids[:wanted]
    elif wanted is not None:
        unknown = sorted(set(wanted) - set(ids))
        if unknown:
            raise ValueError(f"generate_dataset: object ids {unknown} are not in split {s.split!r} of "
                             f"{s.catalogue!r}")
        ids = sorted(set(int(o) for o in wanted))
    if s.num_shards < 1 or not 0 <= s.shard_index < s.num_shards:
        raise ValueError(f"generate_dataset: need num_shards >= 1 and 0 <= shard_index < num_shards, got "
                         f"num_shards={s.num_shards}, shard_index={s.shard_index}")
    if s.paired_twins < 0:
        raise ValueError(f"generate_dataset: paired_twins must be >= 0 (0: stitched pushes), got {s.paired_twins}")
    if s.pushes_per_object < 1 or s.workers < 1 or s.image_size < 8:
        raise ValueError(f"generate_dataset: need pushes_per_object >= 1, workers >= 1, image_size >= 8; got "
                         f"{s.pushes_per_object}, {s.workers}, {s.image_size}")
    return list(ids)[s.shard_index::s.num_shards]


def _generate(s: GenerateSettings, cat: Any, ids: list[int]) -> dict:
    """:func:`generate_dataset` once the settings are checked and ``out`` is locked (this process never
    loads MuJoCo: the workers do)."""
    out, split, seed, image_size, pushes_per_object = Path(s.out), s.split, s.seed, s.image_size, s.pushes_per_object
    settings = {"catalogue": s.catalogue, "split": split, "seed": seed, "image_size": image_size,
                "frames_per_push": FRAMES_PER_PUSH, "pushes_per_object": pushes_per_object}
    if s.paired_twins:
        settings["paired_twins"] = s.paired_twins
    versions = dataset_versions()
    if (out / "manifest.json").exists():
        manifest = read_manifest(out)
        clash = manifest_clashes(manifest, {**settings, "versions": versions})
        if clash:
            raise ValueError(f"generate_dataset: {out} holds a dataset made with other settings or another "
                             f"simulator (key: (existing, requested)) {clash}; use another --out (or install the "
                             f"simulator it was made with)")
    else:
        manifest = {"format": "evf-rl-shards", "format_version": 1, **settings, "shards": {}}
    manifest["versions"] = versions
    clean_stale_tmp(out)
    split_of = {i: name for name in ("seen", "unseen") if name in cat.splits for i in cat.split(name)}
    expect = {"seed": seed, "num_pushes": pushes_per_object, "image_size": image_size,
              "frames_per_push": FRAMES_PER_PUSH, **({"paired_twins": s.paired_twins} if s.paired_twins else {})}
    todo = []
    for oid in ids:
        entry = existing_shard_entry(out, oid, expect, spec=cat.objects[oid].to_dict())
        if entry is None:
            todo.append(oid)
            manifest["shards"].pop(f"{oid:04d}", None)
        else:
            manifest["shards"][f"{oid:04d}"] = entry
    manifest["object_ids"] = sorted(set(manifest.get("object_ids", [])) | set(ids))
    write_manifest(out, manifest)
    logger.info("generate_dataset: %d of %d shards valid, generating %d", len(ids) - len(todo), len(ids), len(todo))
    jobs = [_Job(str(out), o, cat.objects[o].to_dict(), split_of.get(o, split), pushes_per_object, seed, image_size,
                 s.paired_twins)
            for o in _schedule(todo, [_physics_cost(cat.objects[o]) for o in todo])]
    from tqdm.auto import (
        tqdm,  # here, not at import: the spawned workers do not need it (0.1 s each)
    )

    bar = tqdm(total=len(ids), initial=len(ids) - len(todo), unit="object", desc="generate",
               disable=None if s.progress else True)
    try:
        if s.workers == 1 or len(jobs) <= 1:
            for oid, entry in map(_run_job, jobs):
                _record(out, manifest, oid, entry, bar)
        else:
            # ProcessPoolExecutor, not Pool: a worker that dies raises BrokenProcessPool instead of hanging
            with concurrent.futures.ProcessPoolExecutor(min(s.workers, len(jobs)), initializer=_worker_init,
                                                        mp_context=multiprocessing.get_context("spawn")) as pool:
                for future in concurrent.futures.as_completed([pool.submit(_run_job, job) for job in jobs]):
                    _record(out, manifest, *future.result(), bar)
    finally:
        bar.close()
    return manifest


@locked_output("evf-rl generate --merge")
def merge_datasets(out: str | os.PathLike, sources: Sequence[str | os.PathLike], *, verify: bool = True) -> dict:
    """Merges datasets generated in parts (``num_shards`` / ``shard_index``) into one in ``out``.

    Every source must have been generated with the same settings (catalogue, split, seed, image
    size, pushes); an object present in several sources must have identical checksums. Shards are
    copied into a temporary directory inside ``out`` and renamed into place (atomic per shard);
    the manifest is written last. Rerunning after a kill completes the merge.

    Args:
        out: the merged dataset directory (may be one of the sources' parent, not a source).
        sources: dataset directories (``evf-rl generate --out``).
        verify: check every copied shard's checksums.

    Returns:
        the merged manifest.

    Raises:
        ValueError: no sources, ``out`` among them, settings that differ, or an object whose
            shards differ between sources.
    """
    import shutil

    out = Path(out)
    sources = [Path(src) for src in sources]
    if not sources:
        raise ValueError("merge_datasets: give at least one source dataset")
    if any(src.resolve() == out.resolve() for src in sources):
        raise ValueError(f"merge_datasets: the output {out} must not be one of the sources")
    manifests = [read_manifest(src) for src in sources]
    first = manifests[0]
    for src, m in zip(sources[1:], manifests[1:]):
        clash = manifest_clashes(first, m)
        if clash:
            raise ValueError(f"merge_datasets: {src} was generated with other settings than {sources[0]} "
                             f"(key: (first, this)) {clash}")
    if (out / "manifest.json").exists():
        existing = read_manifest(out)
        clash = manifest_clashes(existing, first)
        if clash:
            raise ValueError(f"merge_datasets: {out} holds a dataset made with other settings {clash}")
    merged = {k: first[k] for k in (*COMPAT_KEYS, "format", "format_version") if k in first}
    merged.update(versions=first.get("versions", {}), shards={}, object_ids=[])
    origin: dict[str, Path] = {}
    for src, m in zip(sources, manifests):
        for key, entry in m["shards"].items():
            if key in merged["shards"] and merged["shards"][key]["sha256"] != entry["sha256"]:
                raise ValueError(f"merge_datasets: object {key} differs between {origin[key]} and {src}")
            merged["shards"][key], origin[key] = entry, src
        merged["object_ids"] = sorted(set(merged["object_ids"]) | set(m.get("object_ids", [])))
    clean_stale_tmp(out)
    for key, src in sorted(origin.items()):
        oid = int(key)
        dst = shard_dir(out, oid)
        if dst.exists():  # a resumed merge: keep a shard that is already complete and identical
            try:
                if dict(open_shard(out, oid, verify=True).meta["sha256"]) == merged["shards"][key]["sha256"]:
                    continue
            except ShardError:
                pass
        tmp = dst.with_name(f".tmp-{oid}-{os.getpid()}")  # the shard writer's temp name: cleaned if we die
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(shard_dir(src, oid), tmp)
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)
        if verify:
            open_shard(out, oid, verify=True)
    write_manifest(out, merged)
    return merged


def _record(out: Path, manifest: dict, object_id: int, entry: dict, bar) -> None:
    manifest["shards"][f"{object_id:04d}"] = entry
    write_manifest(out, manifest)
    bar.update(1)


# ----------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the ``generate`` options to ``parser`` (used by ``evf-rl generate``): one per
    :class:`GenerateSettings` field."""
    return add_arguments_from(parser, GenerateSettings)


def main(args: argparse.Namespace) -> dict:
    """Runs :func:`generate_dataset` (or :func:`merge_datasets`) from parsed :func:`add_arguments` options."""
    s = settings_from_arguments(GenerateSettings, args)
    if s.merge:
        manifest = merge_datasets(s.out, s.merge)
        logger.info("merged %d shards from %d datasets into %s", len(manifest["shards"]), len(s.merge), s.out)
        return manifest
    manifest = generate_dataset(s)
    total = sum(e["bytes"] for e in manifest["shards"].values())
    logger.info("wrote %d shards (%.1f MB) to %s", len(manifest["shards"]), total / 1e6, args.out)
    return manifest


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    main(add_arguments(argparse.ArgumentParser(prog="python -m evf_rl.data.generate",
                                               description=__doc__.splitlines()[0])).parse_args(sys.argv[1:]))
