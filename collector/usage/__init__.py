"""Usage analytics over the stored cycles: the SQL views, configuration matching, representative cycles and weighbridge reconciliation."""
