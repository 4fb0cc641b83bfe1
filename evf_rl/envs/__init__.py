"""The simulated Omnipush-style pushing benchmark and the learned model as a TorchRL env.

Names are imported lazily (MuJoCo, GL and TorchRL start only when a name that needs them is used):

- :mod:`~evf_rl.envs.objects`: :class:`ObjectSpec`, shape families, :func:`catalogue`.
- :mod:`~evf_rl.envs.pushing`: MJCF, dm_control ``PushingPhysics``, the push primitive,
  constants and the per-frame action helpers.
- :mod:`~evf_rl.envs.rendering`: the rasteriser shared by the generator and the envs.
- :mod:`~evf_rl.envs.pushing_env`: :class:`PushingEnv` (TorchRL ``EnvBase``, one push per step).
- :mod:`~evf_rl.envs.suite`: the pushing tasks by name, as ``dm_control.suite``
  (``suite.load("push", "reposition")`` gives a ``dm_control.rl.control.Environment``).
- :mod:`~evf_rl.envs.push_tasks`: the suite's ``"push"`` domain (dm_control ``Task`` s
  :class:`Reposition`, :class:`Track`) and :class:`PushTask`, the generator's reference loop.
- :mod:`~evf_rl.envs.video_model_env`: ``VideoModelEnv`` (the world model as a TorchRL env).
- :mod:`~evf_rl.envs.rewards`: the planner's objectives (``masked_l2_reward``, the paper's;
  ``object_moments_reward``, which a faint drawing cannot lower).
- :mod:`~evf_rl.envs.simulator_model_env`: ``SimulatorModelEnv`` (the simulator as the planner's model).

The toy envs and the GL reference renderer live in :mod:`evf_rl.testing`.
"""

from __future__ import annotations

import importlib
from typing import Any

from evf_rl.utils.lazy import lazy_names

_EXPORTS = {
    "objects": ("FAMILIES", "Catalogue", "ObjectSpec", "catalogue", "catalogue_names", "footprint_parts"),
    "pushing": ("ACTION_DIM", "FRAMES_PER_PUSH", "FRAME_DT", "MAX_PUSH_OFFSET", "PUSHER_RADIUS", "PUSH_SPEED",
                "VIEW_SIZE", "PushingPhysics", "push_action_to_metres", "push_actions",
                "pusher_mask_from_xy", "pusher_mask_np", "ray_push_start", "sample_push"),
    "rendering": ("RasterRenderer", "shaded_rgb"),
    "pushing_env": ("PushingEnv",),
    "push_tasks": ("PushActionTask", "PushTask", "Reposition", "Track"),
    "video_model_env": ("VideoModelEnv", "circle_push_start", "physics_push_start_fn", "push_frame_actions"),
    "rewards": ("REWARDS", "masked_l2_reward", "object_moments_reward", "resolve_reward"),
    "simulator_model_env": ("SimulatorModelEnv",),
}
_SUBMODULES = ("suite",)  # exported as modules (``from evf_rl.envs import suite``), imported on first use
__all__ = sorted([*(name for names in _EXPORTS.values() for name in names), *_SUBMODULES])
lazy_names(globals(), {name: module for module, names in _EXPORTS.items() for name in names})
_lazy_getattr = __getattr__  # noqa: F821  (defined by lazy_names)


def __getattr__(name: str) -> Any:
    """Imports a lazily exported name or submodule on first use (PEP 562)."""
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    return _lazy_getattr(name)


def __dir__() -> list[str]:
    return __all__
