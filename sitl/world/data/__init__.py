"""Package data: vessel types."""
