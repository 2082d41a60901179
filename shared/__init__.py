"""Code both halves use: signal and profile models, errors (and, later, the wire schema)."""
