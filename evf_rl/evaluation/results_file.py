"""Reading an ``evf-rl evaluate`` output back: its ``results.json`` and one method's per-clip values.

numpy only, so that scripts comparing evaluations start quickly (no torch import).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["load_evaluation", "single_psnr_per_clip"]


def load_evaluation(path: str | os.PathLike) -> dict[str, Any]:
    """The results of ``evf-rl evaluate --out DIR``: ``DIR/results.json`` (or that file itself).

    Raises:
        FileNotFoundError: there is no ``results.json``.
    """
    path = Path(path)
    file = path / "results.json" if path.is_dir() else path
    if not file.exists():
        raise FileNotFoundError(f"{file}: no results.json of evf-rl evaluate")
    return json.loads(file.read_text())


def single_psnr_per_clip(results: dict[str, Any], label: str, horizon: str, source: str = "results") -> np.ndarray:
    """``label``'s single-sample PSNR per clip (mean over the horizon's predicted frames), in clip order.

    Raises:
        KeyError: no such row or horizon, naming ``source`` and the methods it has.
    """
    try:
        return np.asarray(results["methods"][label]["horizons"][horizon]["per_clip"]["psnr"]["single"], float)
    except KeyError:
        raise KeyError(f"{source}: no single-sample PSNR of {label!r} at horizon {horizon} "
                       f"(its methods: {sorted(results.get('methods', {}))})") from None
