"""Shared fixtures: a small MuJoCo-free dataset (sliding squares with a hidden gain)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("RL_WARNINGS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """6 objects (4 seen, 2 unseen) x 4 pushes of 32x32 frames."""
    from evf_rl.data.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("tiny-data"), objects=6, unseen=2,
                                   pushes_per_object=4, image_size=32, seed=0)


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """One intra-op thread for the whole session (module fixtures included): tiny convolutions run
    10-40x slower with OpenMP threads spinning on a busy 2-core machine."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
