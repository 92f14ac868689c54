"""Simulation: plant ODEs and measurement-noise models."""
