"""Zenoh session configuration, shared by agent and collector.

Always: multicast scouting and gossip off, explicit endpoints only. Agents are
peers that connect to the collector's endpoint: their session opens at once
even when the collector is down and reconnects within about a second.
"""

from __future__ import annotations

import json

import zenoh

__all__ = ["agent_config", "collector_config", "client_config", "check_endpoint"]


def check_endpoint(ep: str) -> str:
    """Accept tcp/HOST:PORT, tls/HOST:PORT, quic/..., udp/...; refuse anything else."""
    proto, _, rest = ep.partition("/")
    if proto not in ("tcp", "tls", "udp", "quic") or ":" not in rest:
        raise ValueError(f"endpoint {ep!r} is not PROTO/HOST:PORT (for example "
                         "tcp/127.0.0.1:7447)")
    return ep


def _base(mode: str, file: str | None = None) -> zenoh.Config:
    """A deploy/ configuration file if given, else defaults; discovery is forced off."""
    c = zenoh.Config.from_file(file) if file else zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    return c


def tls_settings(c: zenoh.Config, ca: str, cert: str, key: str, listen: bool) -> None:
    """Mutual TLS: present ``cert``/``key`` and accept only peers signed by ``ca``."""
    role = "listen" if listen else "connect"
    c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    c.insert_json5(f"transport/link/tls/{role}_certificate", json.dumps(str(cert)))
    c.insert_json5(f"transport/link/tls/{role}_private_key", json.dumps(str(key)))
    c.insert_json5("transport/link/tls/enable_mtls", "true")


def collector_config(listen: list[str], file: str | None = None,
                     connect: list[str] | None = None,
                     tls: tuple[str, str, str] | None = None) -> zenoh.Config:
    """A router listening on ``listen``; ``connect``: other collectors' routers (a mesh,
    for collectors that each own a part of the key space); ``tls``: (ca, cert, key)."""
    c = _base("router", file)
    if tls:
        tls_settings(c, *tls, listen=True)
        tls_settings(c, *tls, listen=False)
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    c.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen]))
    return c


def agent_config(connect: list[str], file: str | None = None,
                 tls: tuple[str, str, str] | None = None) -> zenoh.Config:
    c = _base("peer", file)
    if tls:
        tls_settings(c, *tls, listen=False)
    c.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    # reconnect within a second of the collector coming back (ZENOH-NOTES)
    c.insert_json5("connect/retry", json.dumps({"period_init_ms": 250, "period_max_ms": 1000,
                                                "period_increase_factor": 2}))
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("transport/link/tx/lease", "3000")
    return c


def client_config(connect: list[str], tls: tuple[str, str, str] | None = None) -> zenoh.Config:
    """For short-lived tools (``fleet-collector sql``): fail at once if nobody is there."""
    c = _base("client")
    if tls:
        tls_settings(c, *tls, listen=False)
    c.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    return c
