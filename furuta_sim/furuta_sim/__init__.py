"""Simulator node: drop-in replacement for the hardware driver (realtime and lockstep modes)."""
