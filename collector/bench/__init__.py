"""`fleet-collector bench`: benchmarks of the installed collector (ingest, views, flood)."""
