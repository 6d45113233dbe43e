"""Albatross: companion software for GNSS-denied maritime search with fixed-wing UAVs."""

__version__ = "0.1.0"
