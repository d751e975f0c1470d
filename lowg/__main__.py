"""``python -m lowg``: the lowg command line."""

import sys

from lowg.pipeline.cli import main

sys.exit(main())
