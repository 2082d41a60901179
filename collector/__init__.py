"""The fleet collector: Zenoh endpoint -> DuckDB -> profiles, matching, reports."""
