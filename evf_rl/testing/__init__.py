"""Test and reference helpers, as ``torchrl.testing``: nothing in the library imports them.

- :mod:`~evf_rl.testing.toy`: small mock envs and a toy world model for tests and docs
  (:class:`QuadraticToyEnv`, :class:`ToyVideoPredictor`, :class:`ToyVideoWorldModel`).
- :mod:`~evf_rl.testing.gl_renderer`: :class:`TiledRenderer`, MuJoCo's OpenGL renderer of the pushing
  scene, the reference the library's rasteriser is tested against.

The dm_control tasks of the pushing scene (the generator's reference loop ``PushTask`` among them)
live in :mod:`evf_rl.envs.push_tasks`, loaded by name through :mod:`evf_rl.envs.suite`.

Names are imported lazily (MuJoCo and GL start only when a name that needs them is used).
"""

from __future__ import annotations

from evf_rl.utils.lazy import lazy_names

_EXPORTS = {
    "toy": ("QuadraticToyEnv", "ToyVideoPredictor", "ToyVideoWorldModel"),
    "gl_renderer": ("TiledRenderer",),
}
__all__ = sorted(name for names in _EXPORTS.values() for name in names)
lazy_names(globals(), {name: module for module, names in _EXPORTS.items() for name in names})
