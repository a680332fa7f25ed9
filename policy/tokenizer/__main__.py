"""``python -m policy.tokenizer …``: fit an action tokenizer (:mod:`policy.tokenizer.cli`)."""

import sys

from policy.tokenizer.cli import main

sys.exit(main())
