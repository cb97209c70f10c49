"""The experiment station (``kobot-arena``) and its views: laptop side only, never on a robot."""
