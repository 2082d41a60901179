"""The machines as they work: what the office sees live (``fleet-collector watch``)."""
