"""Package data: scene styles never used for training."""
