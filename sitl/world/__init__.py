"""sitl/world."""
