"""Checked reads of a world model's TensorDict inputs: each key checked for presence, shape and dtype
(the error names the key and the expected layout), pixels turned to float once."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from evf_rl.utils.pixels import to_float_pixels

__all__ = ["as_key", "read_tensor"]


def as_key(key: Any) -> NestedKey:
    """A nested key as a tuple (JSON round trips of a saved configuration turn tuples into lists).

    Examples:
        >>> as_key(["query", "pixels"]), as_key("dataset_size")
        (('query', 'pixels'), 'dataset_size')
    """
    return tuple(key) if isinstance(key, list) else key


def read_tensor(td: TensorDictBase, key: NestedKey, shape: tuple, what: str, *, pixels: bool) -> torch.Tensor:
    """``td[key]``, checked against ``shape`` (``None`` = any size) and its dtype.

    Args:
        td: the input tensordict.
        key: the entry to read.
        shape: the expected shape, ``None`` for a free dimension.
        what: the dimension legend shown in the error (e.g. ``"B, T, C, H, W"``).
        pixels: whether the entry is pixels (uint8 or float in [0, 1], returned as float), else float.

    Raises:
        ValueError: naming the key, the expected shape and dtype, and what was received.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"a": torch.zeros(2, 3)}, batch_size=[2])
        >>> read_tensor(td, "a", (2, None), "B, D", pixels=False).shape
        torch.Size([2, 3])
    """
    legend = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
    expected = f"shape {legend} ({what}) and dtype {'uint8 or float' if pixels else 'float'}"
    x = td.get(key, None)
    if x is None:
        raise ValueError(f"{key!r}: missing from the input tensordict; expected {expected}")
    ok_dtype = (pixels and x.dtype == torch.uint8) or x.dtype.is_floating_point
    ok_shape = x.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, x.shape))
    if not (ok_dtype and ok_shape):
        raise ValueError(f"{key!r}: expected {expected}, got shape {list(x.shape)} dtype {x.dtype}")
    return to_float_pixels(x) if pixels else x
