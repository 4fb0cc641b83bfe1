"""``python -m evf_rl ...`` is ``evf-rl ...`` (and ``torchrun --nproc_per_node N -m evf_rl train ...``)."""

from __future__ import annotations

import sys

from evf_rl.cli import main

if __name__ == "__main__":
    sys.exit(main())
