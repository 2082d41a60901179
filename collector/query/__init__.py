"""SQL execution: the read-only guard, result rows, queries on the file or a collector."""
