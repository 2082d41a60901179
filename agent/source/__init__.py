"""Where samples come from: recorded logs (CSV, Parquet, CAN logs, MDF4) and live sources
(a log at its own pace, CSV on stdin, a CAN bus).

The suffixes that choose a reader are here, so choosing one imports no other reader.
"""

__all__ = ["CAN_SUFFIXES", "MDF_SUFFIXES"]

#: CAN logs (agent/source/can.py)
CAN_SUFFIXES = (".log", ".asc", ".blf")
#: MDF4 measurement files (agent/source/mdf.py)
MDF_SUFFIXES = (".mf4", ".mdf")
