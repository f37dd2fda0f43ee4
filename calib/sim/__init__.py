"""Simulation: declarative scenes, their presets, and the simulator that turns a scene into a capture."""
