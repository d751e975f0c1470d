"""``python -m pipeline``: the lowg command line."""

import sys

from .cli import main

sys.exit(main())
