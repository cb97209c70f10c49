"""``python -m tools.arena``: the same as ``kobot-arena``."""

import sys

from tools.arena.cli import main

sys.exit(main())
