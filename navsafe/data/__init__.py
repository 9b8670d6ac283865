"""Data sources of navsafe: NAVSIM / OpenScene logs, scenes, sensors and nuPlan maps."""
