"""Per-vehicle companion process: MAVLink link, control, path following, estimation.

Runs on real hardware: nothing here imports from ``sitl``.
"""
