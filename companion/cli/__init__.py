"""The ``albatross companion`` command: the vehicle's process from its command line."""
