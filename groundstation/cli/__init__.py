"""groundstation/cli."""
