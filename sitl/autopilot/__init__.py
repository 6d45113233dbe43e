"""sitl/autopilot."""
