"""Example mission scripts (run with ``python -m mission.examples.<name>``)."""
