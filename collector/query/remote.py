"""Queries and admin requests through the running collector that holds a database.

The collector announces itself in a sidecar file beside the database
(collector/ingest/sidecar.py): its endpoints, its SQL and admin keys, its TLS
directory. A result streams in parts (collector/ingest/sqlface.py), checked here to be
contiguous and complete.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import zenoh

from collector.access.pki import office_customer
from collector.ingest.sidecar import sidecar_path
from collector.query.guard import QueryError
from shared import wire
from shared.errors import UsageError
from shared.zconfig import client_config, open_session

__all__ = ["CollectorRows", "ask_admin", "collector_info", "running_collector",
           "query_endpoints", "tls_of", "cert_customer", "ALL_ROWS", "STREAM_CHUNK",
           "TABLE_ROWS"]

#: one part of a streamed result: the result and its attachment (None from an older
#: collector, which sends one capped reply)
Part = tuple[wire.SqlResult, dict[str, Any] | None]

#: SqlQuery.max_rows for "no cap" (a collector of an earlier release caps it at a million)
ALL_ROWS = 2**62
#: rows per reply when a result streams from a running collector
STREAM_CHUNK = 5000
#: the table format's default cap (it aligns columns, so it holds what it shows)
TABLE_ROWS = 10000


def collector_info(db: str) -> dict[str, Any]:
    side = sidecar_path(db)
    try:
        return json.loads(side.read_text())
    except (OSError, ValueError):
        raise UsageError(f"{db}: the database is in use by another process and no running "
                         f"collector announced itself in {side}") from None


def running_collector(db: str) -> tuple[dict[str, Any], list[str]]:
    """What the collector holding ``db`` announced in its sidecar file, and its
    endpoints as seen from this host."""
    info = collector_info(db)
    return info, query_endpoints(info)


def query_endpoints(info: dict[str, Any]) -> list[str]:
    """Where the collector's SQL and admin faces are (a loopback-only endpoint of their
    own when it listens in plain TCP beyond loopback: collector/ingest/serve.py)."""
    eps = info.get("query_endpoints") or info.get("listen", [])
    return [e.replace("0.0.0.0", "127.0.0.1") for e in eps]


class CollectorRows:
    """A query's rows through the running collector, part by part (the ``?stream``
    protocol of collector/ingest/sqlface.py), in memory bounded by a few parts. The same
    face as collector.query.rows.Rows: ``columns``, ``types``, ``chunks()``, then
    ``left_out`` and ``exact``. A part missing, or the end marker not arriving, is an
    error (UsageError), never a shorter result."""

    def __init__(self, db: str, sql: str, max_rows: int | None, timeout: float,
                 customer: str | None = None, cert: str | None = None) -> None:
        info = collector_info(db)
        self.eps = query_endpoints(info)
        self.timeout = timeout
        self.shown, self.left_out, self.exact = 0, 0, True
        tls, key = tls_of(info), info["sql_key"]
        if cert is not None:                  # a customer's office certificate
            if customer is None:              # (open_rows has checked it against --customer)
                customer = cert_customer(cert, None)
            key = f"{key}/{customer}"
            if tls is not None:
                tls = (tls[0], str(cert), str(Path(cert).with_suffix(".key")))
        self._session = open_session(client_config(self.eps, tls),
                                     f"cannot reach the collector at {', '.join(self.eps)}")
        try:
            q = wire.SqlQuery(wire.SCHEMA_VERSION, sql, ALL_ROWS if max_rows is None
                              else max_rows, customer, timeout)
            # a liveliness token for as long as this reads: gone (| head), the collector
            # stops the query
            reader = uuid.uuid4().hex
            self._token = self._session.liveliness().declare_token(f"{key}/reader/{reader}")
            self._replies = iter(self._session.get(
                f"{key}?stream={STREAM_CHUNK};reader={reader}",
                payload=wire.encode(q),
                timeout=timeout + 5, consolidation=zenoh.ConsolidationMode.NONE,
                handler=zenoh.handlers.FifoChannel(8)))
            self._part = 0
            first = self._next()
            if first is None:
                raise UsageError(f"the collector at {', '.join(self.eps)} did not answer "
                                 f"within {timeout:g} s")
            self._first: Part = first
        except BaseException:
            self.close()
            raise
        res = self._first[0]
        if res.error:
            self.close()
            raise QueryError(res.error)
        self.columns, self.types = res.columns, res.types

    def _next(self) -> Part | None:
        """The next part: (result, its attachment or None from an older collector)."""
        for r in self._replies:
            if r.ok is None:
                continue
            msg = wire.decode(r.ok.payload.to_bytes())
            if not isinstance(msg, wire.SqlResult):
                continue
            meta = None
            if r.ok.attachment is not None:
                meta = json.loads(r.ok.attachment.to_bytes())
                if meta.get("part") != self._part:
                    raise UsageError(f"the collector at {', '.join(self.eps)} sent part "
                                     f"{meta.get('part')} of the result where part "
                                     f"{self._part} was due; the output is incomplete")
                self._part += 1
            return msg, meta
        return None

    def chunks(self) -> Iterator[list[list[Any]]]:
        part: Part | None = self._first
        while part is not None:
            res, meta = part
            if res.error:
                raise QueryError(res.error)
            if res.rows:
                self.shown += len(res.rows)
                yield res.rows
            if meta is None:                   # an older collector: one capped reply
                self.left_out, self.exact = int(res.truncated), not res.truncated
                return
            if meta.get("last"):
                self.left_out, self.exact = int(meta["left_out"]), bool(meta["exact"])
                if meta.get("rows") != self.shown:
                    raise UsageError(f"the collector sent {meta.get('rows')} rows, "
                                     f"{self.shown} arrived; the output is incomplete")
                return
            part = self._next()
        raise UsageError(f"the answer of the collector at {', '.join(self.eps)} "
                         f"broke off after {self.shown} rows (within --timeout "
                         f"{self.timeout:g} s?); the output is incomplete")

    def result(self) -> wire.SqlResult:
        rows = [r for part in self.chunks() for r in part]
        return wire.SqlResult(wire.SCHEMA_VERSION, self.columns, self.types, rows,
                              truncated=self.left_out > 0)

    def close(self) -> None:
        self._session.close()

    def __enter__(self) -> CollectorRows:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def ask_admin(db: str, request: dict[str, Any], timeout: float) -> str | dict[str, Any]:
    """An admin request to the running collector that holds ``db``
    (collector/ingest/admin.py);
    what it did, or UsageError with its refusal."""
    info, eps = running_collector(db)
    if not info.get("admin_key"):
        raise UsageError(f"{db}: in use by a collector that takes no admin requests (an "
                         "older release): stop it, run this again, then start it")
    with open_session(client_config(eps, tls_of(info)),
                      f"cannot reach the collector at {', '.join(eps)}") as s:
        for r in s.get(info["admin_key"], payload=json.dumps(request).encode(),
                       timeout=timeout):
            if r.ok is not None:
                reply = json.loads(r.ok.payload.to_bytes())
                if "error" in reply:
                    raise UsageError(reply["error"])
                ok = reply["ok"]
                return ok if isinstance(ok, dict) else str(ok)
    raise UsageError(f"the collector at {', '.join(eps)} did not answer within {timeout:g} s")


def tls_of(info: dict[str, Any]) -> tuple[str, str, str] | None:
    """The office tools speak TLS with the collector's own certificate."""
    d = info.get("tls_dir")
    if not d:
        return None
    return (str(Path(d) / "ca.pem"), str(Path(d) / "collector.pem"),
            str(Path(d) / "collector.key"))


def cert_customer(cert: str, customer: str | None) -> str:
    """The customer of an office certificate; --customer may only repeat it."""
    mine = office_customer(cert)
    if customer is not None and customer != mine:
        raise UsageError(f"--cert {cert} is customer {mine}'s: it cannot query customer "
                         f"{customer}")
    return mine
