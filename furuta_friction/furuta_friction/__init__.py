"""Friction-compensator node, method chosen by parameter."""
