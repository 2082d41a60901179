"""Parameter estimation per cycle (section 4.3): loaded distance r, bucket load, fuel."""
