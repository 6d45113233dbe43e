"""sitl/missions."""
