"""The simulated Omnipush-style pushing benchmark and the learned model as a TorchRL env.

Names are imported lazily (MuJoCo, GL and TorchRL start only when a name that needs them is used):

- :mod:`~evf_rl.envs.objects`: :class:`ObjectSpec`, shape families, :func:`catalogue`.
- :mod:`~evf_rl.envs.pushing`: MJCF, dm_control ``PushingPhysics``, the push primitive,
  constants and the per-frame action helpers.
- :mod:`~evf_rl.envs.rendering`: the rasteriser shared by the generator and the envs.
- :mod:`~evf_rl.envs.pushing_env`: :class:`PushingEnv` (TorchRL ``EnvBase``, one push per step).
- :mod:`~evf_rl.envs.video_model_env`: ``VideoModelEnv`` (the world model as a TorchRL env).
- :mod:`~evf_rl.envs.rewards`: the planner's objectives (``masked_l2_reward``, the paper's;
  ``object_moments_reward``, which a faint drawing cannot lower).
- :mod:`~evf_rl.envs.simulator_model_env`: ``SimulatorModelEnv`` (the simulator as the planner's model).

The toy envs, the GL reference renderer and the dm_control ``PushTask`` live in :mod:`evf_rl.testing`.

"""

from __future__ import annotations

from evf_rl.utils.lazy import lazy_names

_EXPORTS = {
    "objects": ("FAMILIES", "Catalogue", "ObjectSpec", "catalogue", "catalogue_names", "footprint_parts"),
    "pushing": ("ACTION_DIM", "FRAMES_PER_PUSH", "FRAME_DT", "MAX_PUSH_OFFSET", "PUSHER_RADIUS", "PUSH_SPEED",
                "VIEW_SIZE", "PushingPhysics", "push_action_to_metres", "push_actions",
                "pusher_mask_from_xy", "pusher_mask_np", "ray_push_start", "sample_push"),
    "rendering": ("RasterRenderer", "shaded_rgb"),
    "pushing_env": ("PushingEnv",),
    "video_model_env": ("VideoModelEnv", "circle_push_start", "physics_push_start_fn", "push_frame_actions"),
    "rewards": ("REWARDS", "masked_l2_reward", "object_moments_reward", "resolve_reward"),
    "simulator_model_env": ("SimulatorModelEnv",),
}
lazy_names(globals(), {name: module for module, names in _EXPORTS.items() for name in names})
