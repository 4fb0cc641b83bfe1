"""The lowest layer: what every other layer may use, importing neither the simulator nor the models.

- :mod:`evf_rl.utils.io`: atomic writes (a temporary file, then ``os.replace``) and run-directory locks;
- :mod:`evf_rl.utils.pixels`: uint8 ↔ float pixels, area downsampling, masks;
- :mod:`evf_rl.utils.lazy`: package names imported on first use.

The submodules are imported by name (``from evf_rl.utils.io import atomic_write``), so that importing
one does not import torch for the others.
"""

__all__: list[str] = []
