"""Simulators that stand in for the rover: drive worlds, wheel camera, wheel-leg impacts."""
