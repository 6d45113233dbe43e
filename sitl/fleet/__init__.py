"""sitl/fleet."""
