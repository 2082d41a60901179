"""Registry changes while ``serve`` runs: the office's admin requests, written by the
collector's single writer.

DuckDB admits one writing process, so ``fleet-collector machines --tz`` cannot open a
file a collector holds. It asks the collector instead, on its own key
``fleet/collector/<name>/admin`` (announced in the sidecar file, reachable only by the
office's certificate under TLS); the request is queued to the ingest thread and applied
on its connection between batches, so it never races an ingest transaction.

Request and reply are small JSON objects: ``{"op": "set_tz", "machine": M, "tz": Z}``
or ``{"op": "set_field", "machine": M, "field": F, "value": V}`` (F one of the AEMP
header fields in collector.store.fields.MACHINE_FIELDS, V null or "" to clear it), answered by
``{"ok": TEXT}`` or ``{"error": TEXT}``; ``{"op": "import_tickets", ...}``
(``fleet-collector tickets import``) is answered by ``{"ok": {"stored": n, ...}}``.
"""

from __future__ import annotations

import json
import logging
import queue
import time
from typing import Any

import duckdb

from collector.ingest.handler import Ingestor, Item
from collector.store.db import Store
from collector.usage.tickets import check_row, import_rows
from shared import wire

__all__ = ["AdminIngestor", "admin_key", "apply", "MAX_TICKETS"]

log = logging.getLogger("collector.admin")


def admin_key(name: str) -> str:
    return f"{wire.keys.ROOT}/collector/{name}/admin"


def apply(store: Store, req: Any) -> str | dict[str, Any]:
    """Apply one admin request to ``store``; what was done, or ValueError."""
    if isinstance(req, dict) and req.get("op") == "set_field":
        return _set_field(store, req)
    if isinstance(req, dict) and req.get("op") == "import_tickets":
        return _import_tickets(store, req)
    if not isinstance(req, dict) or req.get("op") != "set_tz":
        raise ValueError("unknown admin request (expected op set_tz, set_field or "
                         "import_tickets)")
    machine, tz = req.get("machine"), req.get("tz")
    if not isinstance(machine, str) or not isinstance(tz, str):
        raise ValueError("set_tz needs a machine and a tz (strings)")
    store.set_machine_tz(machine, tz)
    return f"machine {machine}: time zone {tz}"


def field_done(machine: str, field: str, value: str | None) -> str:
    """What setting ``field`` of ``machine`` did, in words (the reply and the CLI's line)."""
    what = {"oem_name": "OEM name", "pin": "PIN"}.get(field, field.replace("_", " "))
    return f"machine {machine}: {what} {value}" if value else f"machine {machine}: {what} cleared"


def _set_field(store: Store, req: dict[str, Any]) -> str:
    machine, field, value = req.get("machine"), req.get("field"), req.get("value")
    if not isinstance(machine, str) or not isinstance(field, str) \
            or not (value is None or isinstance(value, str)):
        raise ValueError("set_field needs a machine and a field (strings) and a value "
                         "(a string, or null to clear it)")
    store.set_machine_field(machine, field, value)
    return field_done(machine, field, value or None)


#: tickets one admin request may carry (about 5 MB: under the collector's 8 MiB message
#: limit, shared/zconfig.py)
MAX_TICKETS = 50_000


def _import_tickets(store: Store, req: dict[str, Any]) -> dict[str, Any]:
    """``{"op": "import_tickets", "atomic": bool, "rows": [[...ROW_FIELDS], ...]}``:
    every row checked, then stored in one transaction (collector/usage/tickets.py)."""
    rows = req.get("rows")
    if not isinstance(rows, list) or len(rows) > MAX_TICKETS:
        raise ValueError(f"import_tickets takes a list of at most {MAX_TICKETS} ticket rows "
                         "at once through a running collector: split the file")
    tickets = []
    for i, r in enumerate(rows):
        try:
            tickets.append(check_row(r))
        except ValueError as e:
            raise ValueError(f"ticket row {i}: {e}") from None
    res = import_rows(store.con, tickets, time.time(), bool(req.get("atomic", True)))
    log.info("admin: %d tickets stored, %d already held, %d conflicts", res["stored"],
             res["duplicates"], len(res["conflicts"]))
    return res


class AdminIngestor(Ingestor):
    """The ingest thread, also taking admin requests (each applied on the ingest
    connection, before the batch it arrived with)."""

    def on_admin(self, query: Any) -> None:
        if not wire.keys.concrete(str(query.key_expr)):
            try:    # a key expression reaches every collector's face at once
                query.reply_err(json.dumps(
                    {"error": "the admin face answers on its own key only"}).encode())
            finally:
                query.drop()
            return
        try:
            self.q.put_nowait(("admin", query))
        except queue.Full:
            query.drop()

    def _process(self, items: list[Item]) -> None:
        rest: list[Item] = []
        for kind, item in items:
            if kind == "admin":
                self._admin(item)
            else:
                rest.append((kind, item))
        if rest:
            super()._process(rest)

    def _admin(self, query: Any) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                reply: dict[str, Any] = {"ok": apply(self.store, json.loads(payload))}
                log.info("admin: %s", reply["ok"])
            except (ValueError, duckdb.Error) as e:   # JSONDecodeError is a ValueError
                reply = {"error": str(e)}
            query.reply(query.key_expr, json.dumps(reply).encode())
        except Exception:
            log.exception("admin request failed")
        finally:
            query.drop()
