"""Where samples come from: recorded logs (CSV, Parquet) and, later, live sources."""
