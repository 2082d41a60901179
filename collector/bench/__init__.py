"""`fleet-collector bench`: benchmarks of the installed collector (ingest throughput, views, lake, flood)."""
