"""The settings of a control evaluation: tasks, methods, the budget and the protocol."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Literal

__all__ = ["CONTROL_METHODS", "CONTROL_TASKS", "ControlSettings", "PlanSettings", "protocol_text"]

CONTROL_TASKS = ("reposition", "track")
"""Task names of :func:`run_control`."""

CONTROL_METHODS = ("no-motion", "SAVP", "EVF", "oracle", "simulator")
"""Method names, in table order (SAVP/EVF come from run directories)."""



# ------------------------------------------------------------------------------------ settings


@dataclass
class ControlSettings:
    """The budget and protocol of a control evaluation (recorded in ``results.json``)."""

    num_candidates: int = 200
    """CEM candidates per iteration (paper: 200)."""
    top_k: int = 10
    """CEM elites (paper: 10)."""
    optim_steps: int = 3
    """CEM iterations per replan (not given in the paper; 3 is the visual-foresight default)."""
    planning_horizon: int = field(default=1, metadata={"flag": "--horizon"})
    """Pushes per candidate plan (each push is ``FRAMES_PER_PUSH`` model steps)."""
    max_pushes: int = 5
    """Replans (executed pushes) per re-positioning episode."""
    objects_per_seed: int = 4
    """Objects of the split drawn per seed."""
    goal_distance: float = 0.09
    """Re-positioning: metres between the start and the goal position (the paper's scale: its
    no-motion error is ~90 mm)."""
    goal_pushes: int = 0
    """Re-positioning: 0 puts start and goal ``goal_distance`` apart along a random direction; ``n > 0``
    puts the goal where ``n`` random pushes from the start take the object (reachable goals, the
    pose's yaw included)."""
    support_modes: tuple[Literal["dataset", "online", "none"], ...] = field(default=("dataset",),
                                                                          metadata={"flag": "--support"})
    """EVF's support set, one method row per mode: ``"dataset"`` (clips of the object from the data,
    or recorded env pushes), ``"online"`` (starts empty and grows with the episode's own executed
    pushes) and ``"none"`` (c = 0, the prior's mean)."""
    start_radius: float = 0.02
    """Re-positioning: the midpoint of start and goal (tracking: the start) is drawn uniformly within
    this radius (m) of the view centre."""
    track_pushes: int = 10
    """Tracking: pushes of the reference video (the paper's 10 s video at 1 push per second)."""
    stop_early: bool = True
    """Re-positioning: end the episode when the model predicts that its best push scores worse
    than not pushing (the same model imagining a still pusher for one push; the simulator: the
    observed frame). Every action is a ~5 cm push, so without this a method that reached the goal
    is forced to push it away again."""
    support_size: int | None = None
    """EVF support clips (default: the run's training value)."""
    support_length: int | None = None
    """Frames per support clip (default: the run's training value)."""
    cost: Literal["pixel", "moments"] = "pixel"
    """The planner's objective for the last predicted frame of each push: the paper's masked pixel L2
    to the goal image, or the distance between the object's and the goal's image moments (position
    and orientation, evf_rl.envs.rewards.object_moments_reward), which a model cannot lower
    by drawing the object faint (departs from the paper)."""
    z_mode: Literal["zero", "sample"] = "zero"
    """Latent z during planning: the prior mean (deterministic) or a sample per frame."""
    render_size: int | None = None
    """Simulator rendering size, a multiple of the models' size; frames are area-downsampled to it as
    ``EpisodicDataset`` does (default: the dataset's stored size with ``data``, else 64 px when
    the models are smaller and divide it, i.e. as the default 64 px dataset is served to them)."""
    quick: bool = False
    """A tiny budget for demos and tests: every budget setting left at its default becomes 16
    candidates, top 4, 1 iteration, 2 pushes, 1 object per seed, 2 reference pushes."""


@dataclass(kw_only=True)
class PlanSettings(ControlSettings):
    """Everything ``evf-rl plan`` / :func:`~evf_rl.evaluation.control.run_control` takes: the
    protocol (:class:`ControlSettings`, recorded in ``results.json``) and what to run it on.

    ``evf-rl plan``'s options are derived from these fields (:mod:`evf_rl.settings`)."""

    runs: tuple[Path, ...] = field(default=(), metadata={"nargs": "*"})
    """Run directories (evf-rl train --out); each gives EVF, SAVP or oracle by its checkpoint's model
    kind (labels get the run name when a kind repeats)."""
    task: Literal["reposition", "track"] = "reposition"
    """Control task: re-positioning to a goal image, or tracking a reference video."""
    split: Literal["seen", "unseen"] = "unseen"
    """Objects of the catalogue's split."""
    seeds: int = 5
    """Number of seeds (seed, seed + 1, ...; paper: 5); each draws objects_per_seed objects and their
    start/goal poses."""
    out: Path
    """Output directory. Calls into the same one merge there: another task or split adds a table,
    other methods on the same episodes (same seeds, objects and protocol) add rows to it, in turn or
    in parallel processes. A table there of other episodes or protocol is refused, before any
    planning, naming the first setting that differs (see overwrite)."""
    overwrite: bool = False
    """Replace a table in out whose episodes or protocol differ from this call's (its methods are
    lost); without it such a call is refused."""
    methods: tuple[str, ...] | None = None
    """Subset of no-motion, SAVP, EVF, oracle, simulator, or run labels (default: all available)."""
    data: Path | None = None
    """Dataset directory of the same catalogue: EVF support clips come from it and objects are
    restricted to those it holds (default: random pushes recorded by the env before the episode)."""
    seed: int = 0
    """Base seed (objects, poses, support, planner)."""
    image_size: int | None = None
    """Frame size without runs (default 64); must match the runs' models."""
    catalogue: str = "omnipush-sim"
    """Object catalogue."""
    device: str | None = None
    """cpu, cuda, ... (default: CUDA when available)."""
    threads: int | None = None
    """Torch CPU threads."""
    candidate_batch: int | None = None
    """Imagine the CEM candidates in chunks of this many (default: all at once): the same plans with a
    lower peak memory, so not part of the protocol."""
    progress: bool | None = None
    """tqdm bar over episodes (default: only on a terminal)."""

    def protocol(self) -> ControlSettings:
        """The protocol part (what ``results.json`` records under ``"settings"``); with ``quick`` every
        budget setting left at its default is shrunk to the quick budget."""
        protocol = ControlSettings(**{f.name: getattr(self, f.name) for f in fields(ControlSettings)})
        if self.quick:
            left = {k: v for k, v in _QUICK.items() if getattr(protocol, k) == getattr(_DEFAULTS, k)}
            protocol = replace(protocol, **left)
        return protocol


_QUICK = {"num_candidates": 16, "top_k": 4, "optim_steps": 1, "max_pushes": 2, "objects_per_seed": 1,
          "track_pushes": 2}
_DEFAULTS = ControlSettings()
_COSTS = {"pixel": "masked pixel L2", "moments": "squared distance of the object's image moments (centroid and "
                                                "orientation)"}


def protocol_text(cost: str) -> str:
    """What ``results.json`` records under ``"protocol"``: the MPC loop in words, with the planner's
    ``cost`` (``"pixel"`` or ``"moments"``) named.

    Raises:
        KeyError: an unknown cost.
    """
    return _PROTOCOL.format(cost=_COSTS[cost])


_PROTOCOL = ("VisualMPCPolicy: CEM over push actions [direction/pi, offset/0.03 m], push starts ray-cast on the "
             "object's pixel mask; cost = {cost} of the last predicted frame of each push to the pusher-free "
             "goal image; executed plan = the better of the elite mean and the best sample (by the model's imagined "
             "reward); first push executed, then replan")


