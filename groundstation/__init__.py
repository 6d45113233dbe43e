"""Ground station: radar map, search patterns, min-max mTSP, relay repositioning, CLI."""
