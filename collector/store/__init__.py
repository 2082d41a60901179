"""The fleet database (DuckDB file): schema, migrations and the ingest writes."""
