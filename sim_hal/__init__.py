"""The simulated HAL backend: a kinematic world of disc robots (SPEC §2–3)."""
