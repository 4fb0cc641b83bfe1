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


@pytest.fixture(scope="session")
def paired_twins_dataset(tmp_path_factory):
    """``(root, pairs)``: the first two look-alike pairs of omnipush-sim pushed alike (generate
    --paired-twins 2), 4 pushes of 32x32 frames each."""
    from evf_rl.data.generate import generate_dataset
    from evf_rl.envs.objects import catalogue

    root = tmp_path_factory.mktemp("paired")
    pairs = catalogue().look_alike_pairs()[:2]
    generate_dataset(root, objects=[o for pair in pairs for o in pair], pushes_per_object=4, image_size=32,
                     seed=5, paired_twins=2, progress=False, workers=1)
    return root, pairs


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """One intra-op thread for the whole session (module fixtures included): tiny convolutions run
    10-40x slower with OpenMP threads spinning on a busy 2-core machine."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
