"""Planners for visual model-predictive control, and visual MPC as a TensorDict policy.

:class:`VisualMPCPolicy` composes a planner (:class:`CEMSettings`, which builds the
:class:`VisualCEMPlanner`), a support set (:class:`SupportSet`) and a context source
(:class:`PlanningContext`).

Reference: EVF paper §Real World Pushing (CEM, 200 candidates, refit to the 10 best).
"""

from __future__ import annotations

from evf_rl.modules.planners.cem import (
           CEMResult,
           VisualCEMPlanner,
           cem_optimize,
           colored_noise,
)
from evf_rl.modules.planners.experience import SupportSet
from evf_rl.modules.planners.mpc import (
           MaskPushStart,
           VisualMPCPolicy,
           mask_centroid,
           object_mask,
)
from evf_rl.modules.planners.perception import table_deviation
from evf_rl.modules.planners.planning_context import PlanningContext
from evf_rl.modules.planners.settings import CEMSettings, MPCKeys

__all__ = ["CEMResult", "CEMSettings", "MPCKeys", "MaskPushStart", "PlanningContext", "SupportSet",
           "VisualCEMPlanner", "VisualMPCPolicy", "cem_optimize", "colored_noise", "mask_centroid", "object_mask",
           "table_deviation"]
