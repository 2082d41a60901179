"""Access control: the fleet PKI (mutual TLS) and tenant-isolated queries."""
