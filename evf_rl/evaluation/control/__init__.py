"""Visual-MPC control tasks (paper Table 1): re-positioning and trajectory tracking.

An episode puts one object of the split in :class:`~evf_rl.envs.pushing_env.PushingEnv` at a start
pose with a goal pose (its goal image, pusher hidden, is the env's ``"goal_pixels"`` observation).
Every method is a :class:`~evf_rl.modules.planners.VisualMPCPolicy` that sees the env's observation:
at every replan it finds the object in the frame, optimises push actions
``[direction / pi, lateral offset / 0.03 m]`` (the env's own action unit) with CEM against the
masked pixel L2 between the model's last predicted frame of each push and the goal, and the env
executes the first push of the plan; then it replans from the new frames (MPC).
Two protocol details the paper leaves open: the executed plan is the better (by the model's own
imagined reward) of CEM's elite mean and its best sample, because the mean of elites on both sides
of the direction's wrap at ±pi points the wrong way; and a re-positioning episode ends early when
the model predicts that its best push is worse than not pushing (every action is a ~5 cm push, so
a method that reached the goal would otherwise have to push the object away again).

* **Re-positioning**: the goal pose is ``goal_distance`` (5 cm) from the start in a random
  direction, same yaw; ``max_pushes`` replans; error = final distance (mm) between the object
  centre and the goal centre (yaw error reported too).
* **Trajectory tracking**: a reference video of ``track_pushes`` random pushes of the object from
  the start pose is recorded with the simulator first; the goal of replan ``k`` is the (pusher-free)
  image of the object after reference push ``k``; errors = mean over the ``k`` of the distance to the
  reference position, and the final offset (mm).

Methods (the model is the only thing that differs):

* ``"no-motion"``: no push; the error of doing nothing (the initial distance).
* ``"SAVP"`` / ``"EVF"``: a trained world model (from a run directory, by checkpoint kind) in
  :class:`~evf_rl.envs.video_model_env.VideoModelEnv`. Push starts come from the image: a ray cast
  on the object's pixel mask (:class:`~evf_rl.modules.planners.MaskPushStart`), not from simulator
  state. EVF first gets a support set of the object's earlier pushes: clips of that object
  from the dataset (``data``) when given (the same generator and push statistics as in training),
  otherwise ``support_size`` random pushes recorded by ``PushingEnv`` from the view centre before
  the start pose is set (not part of the task). An EVF model whose encoder reads the query's
  context frames (``context_query``) re-encodes its support set with the current context frames at
  every replan.
* ``"oracle"``: a model trained with the true hidden properties as its context; it reads them from
  the env's privileged ``"object_properties"`` observation (the upper bound of any context), turned
  into the image frame by the object's current yaw (``"object_pose"``) when it was trained so.
* ``"simulator"``: :meth:`VisualMPCPolicy.simulator_ceiling`, the physics itself as the planner's
  model (privileged: the env's ``"sim_state"``): the same CEM over the same push actions, each
  candidate simulated from an exact copy of the current physics state and scored with the same
  masked pixel L2 on its rendered final frame (the ceiling).

Outputs (``out/``): ``results.json`` (per task, split and method: the episodes, mean/median mm, the
seeds, the planner settings, ms per replan, wall time; runs into the same ``out`` with another split
or task are merged, and so are calls with other methods on the same episodes, in turn or in
parallel: :func:`merge_entries`; :func:`merge_control_results` joins output directories written
elsewhere; a table of other episodes is refused unless replaced, :func:`refuse_other_episodes`),
``results.md`` (Table 1 layout) and one GIF per method/task/split (rows ``executed``, ``imagined``,
``goal``: one column per push, the imagined frame being the model's prediction of the push it chose).

Dimension legend: ``N`` candidates, ``S`` image size, ``K`` pushes per episode, ``M`` support
clips, ``T_s`` frames per support clip, ``Tc`` context frames.

Reference: EVF paper §Real World Pushing and Table 1.
"""

from evf_rl.evaluation.control.cli import add_arguments, main
from evf_rl.evaluation.control.report import merge_control_results, merge_entries, refuse_other_episodes
from evf_rl.evaluation.control.runner import run_control
from evf_rl.evaluation.control.settings import (
    CONTROL_METHODS,
    CONTROL_TASKS,
    ControlSettings,
    PlanSettings,
)

__all__ = [
    "CONTROL_METHODS",
    "CONTROL_TASKS",
    "ControlSettings",
    "PlanSettings",
    "add_arguments",
    "main",
    "merge_control_results",
    "merge_entries",
    "refuse_other_episodes",
    "run_control",
]
