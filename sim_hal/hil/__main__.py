"""``python -m sim_hal.hil``: the same as ``kobot-hil``."""

from sim_hal.hil.cli import main

raise SystemExit(main())
