"""Jackal (pybullet) tasks; registers nothing yet."""
