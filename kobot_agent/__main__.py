"""``python -m kobot_agent``: the same as ``kobot-agent``."""

from kobot_agent.cli import main

raise SystemExit(main())
