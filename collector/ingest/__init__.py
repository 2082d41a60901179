"""The Zenoh endpoint (`fleet-collector serve`): receiving, validating, storing and acknowledging summaries; the SQL and admin faces."""
