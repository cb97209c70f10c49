"""The simulated HAL backend: a kinematic world of disc robots (docs/model.md §2–3)."""
