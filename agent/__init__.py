"""The on-board loader agent: samples -> events -> cycles -> estimates -> summaries."""

from shared.version import VERSION as __version__

__all__ = ["__version__"]
