"""Delivery of cycle summaries to the collector: the durable spool, the Zenoh link, the
uplink thread, and the plumbing `replay` and `run` share."""
