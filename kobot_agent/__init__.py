"""kobot-agent: cue-based swarm aggregation (BEECLUST, LBA, RLA) for Kobot robots."""

__version__ = "0.1.0"
