"""Zenoh session configuration, shared by agent and collector.

Always: multicast scouting and gossip off, explicit endpoints only. Agents are
peers that connect to the collector's endpoint: their session opens at once
even when the collector is down and reconnects within about a second.
"""

from __future__ import annotations

import json
import re

import zenoh

from shared.errors import UsageError

__all__ = ["agent_config", "collector_config", "client_config", "check_endpoint",
           "open_session", "zenoh_reason", "COLLECTOR_LIMITS", "TLS_HANDSHAKE_TIMEOUT_MS"]


def check_endpoint(ep: str) -> str:
    """Accept tcp/HOST:PORT, tls/HOST:PORT, quic/..., udp/... with a port in 1-65535;
    refuse anything else (UsageError naming the endpoint)."""
    proto, _, rest = ep.partition("/")
    host, sep, port = re.split(r"[?#]", rest, maxsplit=1)[0].rpartition(":")
    if proto not in ("tcp", "tls", "udp", "quic") or not sep or not host:
        raise UsageError(f"endpoint {ep!r} is not PROTO/HOST:PORT (for example "
                         "tcp/127.0.0.1:7447)")
    if not (port.isascii() and port.isdigit()) or not 1 <= int(port) <= 65535:
        raise UsageError(f"endpoint {ep!r}: the port must be a number in 1-65535, not "
                         f"{port!r}")
    return ep


def zenoh_reason(e: BaseException) -> str:
    """A Zenoh error in one line, without the source locations of its Rust code."""
    text = re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", str(e))
    return " ".join(text.split())


def open_session(conf: zenoh.Config, what: str) -> zenoh.Session:
    """zenoh.open; a failure is a UsageError "WHAT: reason" (one line, no traceback)."""
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise UsageError(f"{what}: {zenoh_reason(e)}") from None


def _base(mode: str, file: str | None = None) -> zenoh.Config:
    """A deploy/ configuration file if given, else defaults; discovery is forced off."""
    try:
        c = zenoh.Config.from_file(file) if file else zenoh.Config()
    except zenoh.ZError as e:
        raise UsageError(f"{file}: not a usable Zenoh configuration: {zenoh_reason(e)}") \
            from None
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


#: The collector's transport limits (deploy/zenoh-collector*.json5 carry the same):
#: a connection must finish Zenoh's open handshake within accept_timeout ms of its link
#: being up, at most accept_pending handshakes are under way at once, at most
#: max_sessions sessions (machines and office tools) are open, and no message above
#: max_message_size bytes is taken (the ingest refuses payloads above 4 MiB, with a
#: reply, below that).
COLLECTOR_LIMITS = {
    "transport/unicast/accept_timeout": 5000,
    "transport/unicast/accept_pending": 1024,
    "transport/unicast/max_sessions": 10000,
    "transport/link/rx/max_message_size": 8 << 20,
}

#: ms a TLS listener gives a connection to finish its TLS handshake (Zenoh's default
#: 10 000). Zenoh 1.10 takes it from the listen endpoint only (``tls/H:P#tls_handshake_
#: timeout_ms=N``), not from transport/link/tls. It bounds how long a silent socket
#: lives; it does not bound what failed handshakes cost (docs/fleet.md, Security).
TLS_HANDSHAKE_TIMEOUT_MS = 5000


def _listen_endpoint(ep: str) -> str:
    """``ep`` checked; a TLS endpoint gets TLS_HANDSHAKE_TIMEOUT_MS unless it names its
    own (Zenoh's endpoint syntax: ``#key=value;key=value``)."""
    check_endpoint(ep)
    if not ep.startswith("tls/") or "tls_handshake_timeout_ms=" in ep:
        return ep
    sep = ";" if "#" in ep else "#"
    return f"{ep}{sep}tls_handshake_timeout_ms={TLS_HANDSHAKE_TIMEOUT_MS}"


def _limits(c: zenoh.Config) -> None:
    """COLLECTOR_LIMITS where the configuration leaves Zenoh's defaults (a deploy file
    that sets its own value keeps it)."""
    default = zenoh.Config()
    for key, value in COLLECTOR_LIMITS.items():
        if c.get_json(key) == default.get_json(key):
            c.insert_json5(key, json.dumps(value))


def collector_config(listen: list[str], file: str | None = None,
                     connect: list[str] | None = None,
                     tls: tuple[str, str, str] | None = None) -> zenoh.Config:
    """A router listening on ``listen``; ``connect``: other collectors' routers (a mesh,
    for collectors that each own a part of the key space); ``tls``: (ca, cert, key)."""
    c = _base("router", file)
    _limits(c)
    if tls:
        tls_settings(c, *tls, listen=True)
        tls_settings(c, *tls, listen=False)
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    c.insert_json5("listen/endpoints", json.dumps([_listen_endpoint(e) for e in listen]))
    return c


def agent_config(connect: list[str], file: str | None = None,
                 tls: tuple[str, str, str] | None = None) -> zenoh.Config:
    c = _base("peer", file)
    if tls:
        tls_settings(c, *tls, listen=False)
    c.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    # reconnect within a second of the collector coming back (docs/fleet.md)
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
