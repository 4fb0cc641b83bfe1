"""The hidden properties a dataset serves to the oracle: each object's, read from its shard's spec, and
their mean over its look-alike group (the ``oracle_properties="look-alike"`` control)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from evf_rl.data.twins import look_alike_groups
from evf_rl.envs.objects import FAMILIES, ObjectSpec

__all__ = ["spec_properties", "split_properties"]


def spec_properties(spec: dict) -> np.ndarray | None:
    """Hidden properties from a shard's spec dict: its ``"hidden_properties"`` or an ObjectSpec's, else None."""
    if "hidden_properties" in spec:
        return np.asarray(spec["hidden_properties"], dtype=np.float32).reshape(-1)
    if spec.get("family") in FAMILIES and "params" in spec:
        return ObjectSpec.from_dict(spec).hidden_properties()
    return None  # not an object of the pushing benchmark: no properties, no "object_properties" key


def split_properties(object_ids: Sequence[int], meta: Mapping[int, dict], *, where: str
                     ) -> tuple[int, dict[int, np.ndarray], dict[int, np.ndarray]]:
    """``(P, properties, look_alike)`` for a split's objects.

    ``properties[oid]`` is the object's float32 ``[P]`` (:func:`spec_properties`) and ``look_alike[oid]``
    their mean over the object's look-alike group in the split (:func:`~evf_rl.data.twins.look_alike_groups`:
    itself and its twins). P = 0 (both dicts empty) when the specs give none.

    Raises:
        ValueError: objects with different numbers of hidden properties, or some with and some without.
    """
    found = {oid: spec_properties(meta[oid].get("spec", {})) for oid in object_ids}
    dims = {oid: 0 if p is None else len(p) for oid, p in found.items()}
    if len(set(dims.values())) != 1:
        raise ValueError(f"{where}: objects have different numbers of hidden properties {dims}")
    dim = next(iter(dims.values()))
    if dim == 0:
        return 0, {}, {}
    groups = look_alike_groups(object_ids, meta)
    look_alike = {oid: np.mean([found[o] for o in group], axis=0).astype(np.float32) for oid, group in groups.items()}
    return dim, found, look_alike
