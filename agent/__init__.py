"""The on-board loader agent: samples -> events -> cycles -> estimates -> summaries."""

__version__ = "0.1.0"
