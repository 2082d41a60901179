"""Low-level event detection, rules (1)-(6) of the paper: samples -> events a b d f l u."""
