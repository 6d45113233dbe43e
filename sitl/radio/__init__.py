"""sitl/radio."""
