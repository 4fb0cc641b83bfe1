"""Planners for visual model-predictive control.

Reference: EVF paper §Real World Pushing (CEM, 200 candidates, refit to the 10 best).
"""

from __future__ import annotations

from evf_rl.modules.planners.cem import CEMResult, VisualCEMPlanner, cem_optimize, colored_noise

__all__ = ["CEMResult", "VisualCEMPlanner", "cem_optimize", "colored_noise"]
