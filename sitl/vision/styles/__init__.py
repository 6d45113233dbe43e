"""Package data: scene styles used for training (the held-out ones live in heldout/)."""
