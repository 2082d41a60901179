"""Where samples come from: recorded logs (CSV, Parquet, CAN logs, MDF4) and live sources
(a log at its own pace, CSV on stdin, a CAN bus)."""
