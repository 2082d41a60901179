"""Code both halves use: the sensor-log contract and sample chunks, the machine profile,
the wire schema and key space, ids, errors, Zenoh configuration and CLI helpers."""
