"""Shipped detector weights and the measured detection footprint."""
