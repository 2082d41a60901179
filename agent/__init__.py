"""The on-board loader agent: samples -> events -> cycles -> estimates -> summaries."""
