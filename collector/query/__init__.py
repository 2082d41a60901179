"""SQL execution: the read-only guard, chunked result rows, and running a query on the file or through a running collector."""
