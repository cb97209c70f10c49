"""``python -m sim_hal``: the same as ``kobot-sim``."""

from sim_hal.cli import main

raise SystemExit(main())
