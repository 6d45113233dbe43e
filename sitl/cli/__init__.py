"""The simulator's ``albatross`` commands, one module per command (``fleet.py`` is
``albatross fleet``)."""
