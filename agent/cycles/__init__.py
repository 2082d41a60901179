"""Cycle identification (section 4.2): events -> cycles, by patterns in a TOML file."""
