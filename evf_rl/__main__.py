"""``python -m evf_rl ...`` is ``evf-rl ...`` (and ``torchrun --nproc_per_node N -m evf_rl train ...``)."""

import sys

from evf_rl.cli import main

sys.exit(main())
