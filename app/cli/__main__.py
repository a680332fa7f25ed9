"""``python -m app.cli ...``: the same as ``wall-studio ...`` (the browser's background evaluations run it)."""

import sys

from app.cli import main

sys.exit(main())
