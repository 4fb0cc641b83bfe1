"""The pushing tasks by name, as ``dm_control.suite`` loads its tasks.

:func:`load` returns a ``dm_control.rl.control.Environment`` (so TorchRL's ``DMControlWrapper``
takes it) of one task of one domain on one catalogue object. The only domain is ``"push"``
(:mod:`evf_rl.envs.push_tasks`), with ``"reposition"`` (push the object to a goal pose) and
``"track"`` (follow a reference push sequence); both take the library's push action, one push per
step, and score ``-distance`` in metres. :data:`ALL_TASKS`, :data:`BENCHMARKING`, :data:`EXTRA`
and :data:`TASKS_BY_DOMAIN` are dm_control's names. ``task_kwargs={"random": seed}`` seeds every
random draw of the task (starts, goals, references), as in dm_control; without it the seed is
drawn from the OS. ``PushingEnv`` stays the fast path (rasterised frames, whole pushes as
TensorDicts); a suite environment renders with MuJoCo's OpenGL renderer (``MUJOCO_GL`` defaults
to ``egl``) when a wrapper asks for pixels.

Examples:
    >>> from evf_rl.envs import suite
    >>> env = suite.load("push", "reposition", object_id=3, task_kwargs={"random": 0})
    >>> ts = env.reset()
    >>> sorted(ts.observation)
    ['goal_pose', 'object_pose', 'pusher_pos']
    >>> ts = env.step([0.5, 0.0])  # push along +y through the object's centre
    >>> ts.reward < 0
    True
"""

from __future__ import annotations

import inspect
import numbers
import os
import types
from collections.abc import Mapping
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control picks a GL backend (headless machines)

from dm_control.rl import control  # noqa: E402

from evf_rl.envs import push_tasks  # noqa: E402
from evf_rl.envs.objects import catalogue as get_catalogue  # noqa: E402

__all__ = ["ALL_TASKS", "BENCHMARKING", "DOMAINS", "EXTRA", "TASKS_BY_DOMAIN", "load"]

DOMAINS: Mapping[str, types.ModuleType] = types.MappingProxyType({"push": push_tasks})
"""Domain name -> its module (which holds ``SUITE``, the task factories by name)."""

_LOAD_KEYWORDS = ("image_size", "environment_kwargs")  # factory keywords that load sets itself


def _get_tasks(tag: str | None) -> tuple[tuple[str, str], ...]:
    """``(domain, task)`` pairs, all of them or those tagged ``tag``."""
    return tuple((domain, task) for domain in sorted(DOMAINS)
                 for task in (DOMAINS[domain].SUITE if tag is None else DOMAINS[domain].SUITE.tagged(tag)))


ALL_TASKS = _get_tasks(None)
"""Every ``(domain, task)`` pair."""
BENCHMARKING = _get_tasks("benchmarking")
"""The pairs tagged ``"benchmarking"`` (the tasks results are reported on)."""
EXTRA = tuple(sorted(set(ALL_TASKS) - set(BENCHMARKING)))
"""The other pairs."""
TASKS_BY_DOMAIN = {domain: tuple(task for d, task in ALL_TASKS if d == domain) for domain in DOMAINS}
"""Domain name -> its task names."""


def _task_keywords(factory: Any) -> list[str]:
    """The task's own keywords of a factory (all but the object and what :func:`load` sets)."""
    params = list(inspect.signature(factory).parameters.values())[1:]
    return [p.name for p in params if p.name not in _LOAD_KEYWORDS]


def load(domain_name: str, task_name: str, *, object_id: int | None = None, catalogue: str = "omnipush-sim",
         task_kwargs: Mapping[str, Any] | None = None, environment_kwargs: Mapping[str, Any] | None = None,
         image_size: int = 320) -> control.Environment:
    """An environment of a suite task on one catalogue object.

    Args:
        domain_name: a key of :data:`DOMAINS` (``"push"``).
        task_name: a task of the domain (:data:`TASKS_BY_DOMAIN`: ``"reposition"``, ``"track"``).
        object_id: catalogue index of the object; default the catalogue's first ``seen`` object
            (object 0 of ``omnipush-sim``), as ``PushingEnv``.
        catalogue: catalogue name (:func:`~evf_rl.envs.objects.catalogue`).
        task_kwargs: keywords of the task factory, e.g. ``{"random": seed}`` (an int or a
            ``np.random.RandomState``), ``max_pushes`` (reposition), ``num_pushes`` (track).
        environment_kwargs: ``control.Environment`` keywords (``flat_observation``,
            ``legacy_step``; the timing belongs to the task).
        image_size: largest render size needed (the offscreen buffer; 320 admits dm_control's
            default 240 x 320 render).

    Returns:
        the ``dm_control.rl.control.Environment``.

    Raises:
        ValueError: an unknown domain, task, catalogue, object id or task keyword (the message
            names the valid choices).
    """
    if domain_name not in DOMAINS:
        raise ValueError(f"suite.load: unknown domain {domain_name!r}; available: {sorted(DOMAINS)}")
    domain = DOMAINS[domain_name].SUITE
    if task_name not in domain:
        raise ValueError(f"suite.load: domain {domain_name!r} has no task {task_name!r}; "
                         f"available: {list(TASKS_BY_DOMAIN[domain_name])}")
    cat = get_catalogue(catalogue)
    oid = cat.split("seen")[0] if object_id is None else object_id
    if isinstance(oid, bool) or not isinstance(oid, numbers.Integral) or not 0 <= oid < len(cat):
        raise ValueError(f"suite.load: object_id must be an int in [0, {len(cat)}) for catalogue "
                         f"{cat.name!r}, got {object_id!r}")
    factory = domain[task_name]
    kwargs = dict(task_kwargs or {})
    accepted = _task_keywords(factory)
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ValueError(f"suite.load: task {domain_name}/{task_name} has no keywords {unknown}; accepted: {accepted}")
    return factory(cat.objects[int(oid)], image_size=image_size, environment_kwargs=environment_kwargs, **kwargs)
