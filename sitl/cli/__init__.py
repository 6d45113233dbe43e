"""sitl/cli."""
