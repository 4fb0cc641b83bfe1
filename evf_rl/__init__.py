"""evf-rl: Experience-Embedded Visual Foresight, TorchRL-native.

Few-shot adaptation of visual dynamics models and visual model-predictive control
(Lin Yen-Chen, Bauza, Isola, "Experience-Embedded Visual Foresight", CoRL 2019).

Subpackages mirror TorchRL's layout:

- :mod:`evf_rl.envs` — the simulated Omnipush-style pushing benchmark (dm_control/MuJoCo),
  its TorchRL env, and the learned model as a TorchRL env.
- :mod:`evf_rl.data` — dataset generation, shard format and the episodic (support/query) dataset.
- :mod:`evf_rl.modules` — ConvLSTM video predictor, experience/frame encoders, world model, planners.
- :mod:`evf_rl.objectives` — the set-level ELBO loss.
- :mod:`evf_rl.adaptation` — SAVP finetuning and MAML baselines.
- :mod:`evf_rl.evaluation` — metrics (PSNR/SSIM/LPIPS), best-of-N, control tasks, plots.

Subpackages are imported lazily so that ``import evf_rl`` stays cheap (no MuJoCo/GL start-up).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_SUBPACKAGES = ("envs", "data", "modules", "objectives", "adaptation", "evaluation")

__all__ = ["__version__", *_SUBPACKAGES]


def __getattr__(name: str):
    if name in _SUBPACKAGES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
