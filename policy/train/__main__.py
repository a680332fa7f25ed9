"""``python -m policy.train …`` (and ``torchrun --nproc_per_node=K -m policy.train …``)."""

import sys

from policy.train.cli import main

sys.exit(main())
