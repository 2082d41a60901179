"""What the collector publishes: the HTML report, the AEMP feed and the Parquet lake."""
