"""Evaluation: frame metrics (PSNR, SSIM, LPIPS), best-of-N, retrieval, plots and videos.

Names are imported lazily (PEP 562) so that ``import evf_rl.evaluation`` stays cheap: matplotlib,
scikit-learn and the LPIPS weights are only touched when the corresponding function is used.

- :mod:`~evf_rl.evaluation.metrics`: :func:`psnr`, :func:`ssim` (SAVP/SVG conventions).
- :mod:`~evf_rl.evaluation.lpips`: :class:`LPIPS` (AlexNet, v0.1, plain torch), :func:`lpips_distance`.
- :mod:`~evf_rl.evaluation.video`: :func:`best_of_n` (SAVP best-of-N protocol), :func:`summarize`.
- :mod:`~evf_rl.evaluation.retrieval`: :func:`retrieval_scores`.
- :mod:`~evf_rl.evaluation.statistics`: :func:`paired_bootstrap_ci`, :func:`share_of_gain` (paired over clips).
- :mod:`~evf_rl.evaluation.plots`: per-step curves, paired differences per step, GIF grids, contact sheets, t-SNE, learning curves.

Reference: paper §4 (evaluation protocol).
"""

from __future__ import annotations

from evf_rl.utils.lazy import lazy_names

_EXPORTS: dict[str, str] = {
    # metrics
    "DEFAULT_PSNR_MAX_DB": "metrics",
    "psnr": "metrics",
    "ssim": "metrics",
    "to_float_image": "metrics",
    # lpips
    "LPIPS": "lpips",
    "LPIPS_ENV_VAR": "lpips",
    "LPIPS_INSTALL_HINT": "lpips",
    "RestrictedUnpickler": "lpips",
    "load_lpips": "lpips",
    "lpips_distance": "lpips",
    "read_numpy_pickle": "lpips",
    "resolve_lpips_weights": "lpips",
    # video (best-of-N)
    "METRIC_MODES": "video",
    "BestOfNResult": "video",
    "Summary": "video",
    "best_of_n": "video",
    "summarize": "video",
    # retrieval
    "retrieval_scores": "retrieval",
    # statistics (paired comparisons over clips)
    "GainShare": "statistics",
    "PairedDifference": "statistics",
    "paired_bootstrap_ci": "statistics",
    "share_of_gain": "statistics",
    # prediction (the `evf-rl evaluate` protocol)
    "EvaluateSettings": "prediction_settings",
    "evaluate_prediction": "prediction",
    "select_clips": "prediction",
    # control (the `evf-rl plan` tasks, Table 1)
    "CONTROL_METHODS": "control",
    "CONTROL_TASKS": "control",
    "ControlSettings": "control",
    "PlanSettings": "control",
    "run_control": "control",
    # plots
    "contact_sheet_png": "plots",
    "difference_curves": "plots",
    "learning_curves": "plots",
    "per_step_curves": "plots",
    "tsne_plot": "plots",
    "video_grid_gif": "plots",
}

lazy_names(globals(), _EXPORTS)
