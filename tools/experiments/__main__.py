"""``python -m tools.experiments``: the same as ``kobot-experiments``."""

from tools.experiments.cli import main

raise SystemExit(main())
