"""sitl/vision."""
