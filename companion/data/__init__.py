"""Package data: camera configuration."""
