"""``fleet-collector serve``: the office endpoint. Zenoh router on --listen, DuckDB behind.

Queryables:  fleet/**/ingest (batches of summaries), fleet/**/hello (registration),
             fleet/collector/<name>/sql (read-only SQL for ``fleet-collector sql``),
             fleet/collector/<name>/sql/<customer> (the same, one customer's rows only),
             fleet/collector/<name>/admin (``fleet-collector machines --tz``, applied by
             the ingest thread: collector/admin.py).
SQL results: one reply (SqlResult) with at most SqlQuery.max_rows rows (capped at a
million), or, when the query's selector carries ``?stream=CHUNK``, the whole result in
replies of CHUNK rows, each with the attachment {"part": i, "last": bool, "rows": rows
sent so far, "left_out": rows after max_rows (counted), "exact": bool}; the last part
carries the error if the query failed on the way. Bounded memory on both sides; the
requester checks the parts are contiguous and end with "last" (see collector/cli.py).
Liveliness:  fleet/*/*/alive tokens of the agents -> the presence table.
SIGTERM / SIGINT: stop taking queries, commit and acknowledge what is queued, close.
With --tls-dir: access control from the PKI, reloaded (the session reopened) when a
machine is issued or revoked; certificate expiry warned at start and daily.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import queue
import re
import signal
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import zenoh

from collector.admin import AdminIngestor, admin_key
from collector.export import export_parquet
from collector.pki import access_control, expiry_warnings
from collector.store import Store
from shared import wire
from shared.errors import UsageError
from shared.ids import id_problem
from shared.zconfig import collector_config, zenoh_reason

__all__ = ["serve", "sidecar_path"]

log = logging.getLogger("collector.serve")


def _open(zconf, stop: threading.Event, listen: list[str], patience: float = 0.0):
    """zenoh.open; retried for up to ``patience`` seconds when the listen port is still
    held (by the session just closed, when reopening after a PKI change). A failure is
    one UsageError naming the endpoints (exit 2)."""
    end = time.monotonic() + patience
    while True:
        try:
            return zenoh.open(zconf)
        except zenoh.ZError as e:
            held = "bind" in str(e).lower() or "in use" in str(e).lower()
            if time.monotonic() >= end or stop.is_set() or not held:
                raise UsageError(f"cannot listen on {', '.join(listen)}: "
                                 f"{zenoh_reason(e)}") from None
            log.info("listen port still held; retrying (%s)", zenoh_reason(e))
            time.sleep(0.2)


def collector_name(db: str | Path) -> str:
    """This collector's own key chunk: its database file name and process id, so that
    collectors in a mesh answer only for their own database."""
    stem = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in Path(db).stem)
    return f"{stem}-{os.getpid()}"


def sidecar_path(db: str | Path) -> Path:
    """Where a running collector says how to reach it (for ``fleet-collector sql``)."""
    return Path(str(db) + ".collector.json")


#: seconds a query may run at most, whatever the requester asks (serve --sql-timeout)
SQL_TIMEOUT = 600.0
#: ... and a tenant's (a customer's certificate, or --customer)
TENANT_TIMEOUT = 300.0
#: queries waiting for a worker; past that a query is answered "busy" at once
SQL_QUEUE = 16


class _SqlFace:
    """Read-only SQL for ``fleet-collector sql`` (and the periodic Parquet export):
    ``workers`` threads, each on a connection of its own, so one long query does not
    hold the others; at most SQL_QUEUE queries wait, and a tenant has at most one query
    waiting or running. Each query runs in a read-only transaction, within the time cap
    and (tenants) the memory cap.

    The tenant comes from the key a query arrives on: ``<sql_key>/<customer>`` is the
    face of one customer (with TLS, the access control lets a customer's office
    certificate reach only its own), where ``SqlQuery.customer`` can only repeat it;
    on ``<sql_key>`` itself (the office, with the collector's certificate) it may name
    any customer or none."""

    def __init__(self, store: Store, sql_key: str, workers: int = 2,
                 timeout: float = SQL_TIMEOUT, tenant_memory: int | None = None) -> None:
        from collector.tenant import TENANT_MEMORY
        self.store, self.sql_key = store, sql_key
        self.timeout = timeout
        self.tenant_memory = TENANT_MEMORY if tenant_memory is None else tenant_memory
        self.session = None          # the open Zenoh session (to see a requester leave)
        self.q: queue.Queue = queue.Queue(maxsize=SQL_QUEUE)
        self._lock = threading.Lock()
        self._tenants: set[str] = set()     # customers with a query waiting or running
        self.threads = [threading.Thread(target=self._work, args=(store.reader_cursor(),),
                                         name=f"sql-{i}", daemon=True)
                        for i in range(max(1, workers))]

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def stop(self, timeout: float = 5.0) -> None:
        for _ in self.threads:
            self.q.put(None)
        for t in self.threads:
            t.join(timeout)

    def export(self, directory: str) -> None:
        self.q.put(("export", directory))

    def _refuse(self, query, why: str) -> None:
        try:
            query.reply(query.key_expr, wire.encode(
                wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=why)))
        finally:
            query.drop()

    def on_query(self, query) -> None:
        key = str(query.key_expr)
        tenant = None
        if key != self.sql_key:
            tenant = key[len(self.sql_key) + 1:]
            if id_problem(tenant, "customer") is not None:
                self._refuse(query, f"{tenant!r} is not a customer id")
                return
            with self._lock:
                if tenant in self._tenants:
                    self._refuse(query, f"busy: a query of customer {tenant} is still "
                                        "running; one at a time")
                    return
                self._tenants.add(tenant)
        try:
            self.q.put_nowait((query, tenant))
        except queue.Full:
            self._done(tenant)
            log.warning("sql: %d queries waiting; one more refused", SQL_QUEUE)
            self._refuse(query, f"busy: {SQL_QUEUE} queries are waiting; try again later")

    def _done(self, tenant: str | None) -> None:
        if tenant is not None:
            with self._lock:
                self._tenants.discard(tenant)

    def _work(self, con) -> None:
        try:
            while True:
                item = self.q.get()
                if item is None:
                    return
                if item[0] == "export":
                    try:
                        n = export_parquet(con, item[1])
                        log.info("exported %d cycles to %s", n, item[1])
                    except Exception:
                        log.exception("export to %s failed", item[1])
                    continue
                query, tenant = item
                try:
                    self._answer(con, query, tenant)
                except Exception:
                    log.exception("sql query failed")
                finally:
                    self._done(tenant)
                    query.drop()
        finally:
            con.close()

    def _answer(self, con, query, tenant: str | None) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            msg = wire.decode(payload)
            if not isinstance(msg, wire.SqlQuery):
                raise wire.WireError("expected an sql message")
            customer = msg.customer
            if tenant is not None:
                if customer not in (None, tenant):
                    raise wire.WireError(f"this face is customer {tenant}'s; it cannot "
                                         f"query customer {customer}")
                customer = tenant
            cap = min(self.timeout, TENANT_TIMEOUT) if customer is not None else self.timeout
            timeout = min(max(msg.timeout, 0.1), cap)
            chunk = query.parameters.get("stream")
            if chunk is not None:
                self._stream(con, query, msg, chunk, customer, timeout)
                return
            rows = max(1, min(msg.max_rows, 1_000_000))
            if customer is not None:
                from collector.tenant import tenant_query
                res = tenant_query(con, customer, msg.sql, rows, timeout,
                                   memory=self.tenant_memory)
            else:
                res = self.store.query(msg.sql, rows, con=con, timeout=timeout)
        except wire.WireError as e:
            res = wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))
        query.reply(query.key_expr, wire.encode(res))

    def _stream(self, con, query, msg: wire.SqlQuery, chunk: str, customer: str | None,
                timeout: float) -> None:
        """The whole result (or its first max_rows rows) in parts of ``chunk`` rows."""
        from collector.store import QueryError
        from collector.tenant import tenant_rows
        try:
            size = min(max(int(chunk), 1), 100_000)
        except ValueError:
            size = 5000
        cap = msg.max_rows if msg.max_rows > 0 else None
        reader = query.parameters.get("reader")
        reader_key = f"{query.key_expr}/reader/{reader}" if reader and \
            _READER.match(reader) else None
        next_look = time.monotonic() + 0.5

        def gone() -> bool:
            """The requester's liveliness token is gone: it stopped reading (`| head`)."""
            nonlocal next_look
            if reader_key is None or self.session is None or time.monotonic() < next_look:
                return False
            next_look = time.monotonic() + 0.5
            try:
                return not any(r.ok is not None for r in
                               self.session.liveliness().get(reader_key, timeout=2))
            except zenoh.ZError:
                return False
        part = 0
        sent = 0

        def reply(res: wire.SqlResult, last: bool, rows=None) -> None:
            nonlocal part
            meta = {"part": part, "last": last, "rows": sent,
                    "left_out": rows.left_out if rows else 0,
                    "exact": rows.exact if rows else True}
            query.reply(query.key_expr, wire.encode(res), attachment=json.dumps(meta).encode())
            part += 1

        try:
            if customer is not None:
                ctx = tenant_rows(con, customer, msg.sql, cap, timeout, chunk=size,
                                  count_for=timeout / 2, memory=self.tenant_memory)
            else:
                ctx = self.store.rows(msg.sql, cap, con=con, chunk=size, timeout=timeout,
                                      count_for=timeout / 2)
            with ctx as rows:
                for block in rows.chunks():
                    if gone():
                        log.info("sql: the requester left after %d rows; query stopped",
                                 sent)
                        return
                    sent += len(block)
                    reply(wire.SqlResult(wire.SCHEMA_VERSION, rows.columns, rows.types,
                                         block), False)
                reply(wire.SqlResult(wire.SCHEMA_VERSION, rows.columns, rows.types, [],
                                     truncated=rows.left_out > 0), True, rows)
        except QueryError as e:
            reply(wire.SqlResult(wire.SCHEMA_VERSION, [], [], [],
                                 error=f"{e} ({sent} rows sent before)" if sent else str(e)),
                  True)


_READER = re.compile(r"^[0-9a-f]{8,64}$")


def is_loopback(endpoint: str) -> bool:
    """Whether ``endpoint`` (PROTO/HOST:PORT) listens on this host's loopback only:
    127.0.0.0/8, ::1 or localhost. 0.0.0.0 and [::] listen on every address."""
    host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def _office_session(endpoints: list[str] | None, stop: threading.Event):
    """The loopback-only session of the SQL and admin faces, or None (not needed)."""
    if not endpoints:
        yield None
        return
    with _open(collector_config(endpoints), stop, endpoints) as s:
        yield s


def pki_state(tls_dir: str | Path) -> tuple:
    """What the access control is made of: the certificate files and the revocation
    list, by name, size and modification time (cheap to poll)."""
    d = Path(tls_dir)
    files = [d / "ca.pem", d / "collector.pem", d / "revoked.txt",
             *sorted((d / "machines").glob("*/*.pem")), *sorted((d / "office").glob("*.pem"))]
    out = []
    for f in files:
        try:
            st = f.stat()
            out.append((str(f.relative_to(d)), st.st_size, st.st_mtime_ns))
        except OSError:
            out.append((str(f.relative_to(d)), None, None))
    return tuple(out)


def serve(db: str, listen: list[str], subscribe: str = "fleet/**",
          ready: threading.Event | None = None, stop: threading.Event | None = None,
          config_file: str | None = None, connect: list[str] | None = None,
          export_dir: str | None = None, export_every: float = 300.0,
          tls_dir: str | None = None, pki_poll: float = 10.0,
          checkpoint_every: float = 60.0, sql_workers: int = 2,
          sql_timeout: float = SQL_TIMEOUT, memory_limit: str | None = None,
          tenant_memory: int | None = None, tls_key: str | None = None) -> int:
    """Run until ``stop``. With ``tls_dir``, the PKI is checked every ``pki_poll``
    seconds (0: never): a machine issued or revoked since reopens the Zenoh session with
    the new access control (agents reconnect and resend; nothing acknowledged is lost).

    Without ``tls_dir`` nobody can be told from anybody, so the SQL and admin faces are
    offered only on loopback: on the session itself when every ``listen`` endpoint is a
    loopback one, otherwise on a second, loopback-only session (its endpoint in the
    sidecar file, for the office tools on this host)."""
    base = subscribe.rstrip("/")
    if not base.endswith("**"):
        raise ValueError(f"--subscribe {subscribe!r} must end with /** (e.g. fleet/acme/**)")
    store = Store(db)
    if store.lost_commits:
        log.warning("%s holds %d fewer ingest transactions than this collector committed "
                    "(a WAL cut short, or a database restored from a backup): rows may be "
                    "missing; agents send again what they still hold (their retention)",
                    db, store.lost_commits)
    try:
        store.confine([export_dir] if export_dir else [], memory_limit)
    except ValueError as e:
        store.close()
        raise UsageError(f"--memory-limit: {e}") from None
    name = collector_name(db)
    sql_key = wire.keys.collector_sql(name)
    ingest = AdminIngestor(store, checkpoint_every=checkpoint_every)
    sqlw = _SqlFace(store, sql_key, sql_workers, sql_timeout, tenant_memory)
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, lambda signum, frame: stop.set())
    ingest.start()
    sqlw.start()
    side = sidecar_path(db)
    office_eps = None
    if not tls_dir and not all(is_loopback(e) for e in listen):
        office_eps = [f"tcp/127.0.0.1:{_free_port()}"]
        log.warning("plain TCP on %s: the SQL and admin faces are served only on %s "
                    "(loopback); give --tls-dir to reach them with certificates",
                    ", ".join(listen), office_eps[0])
    try:
        tls = None
        if tls_dir:
            d = Path(tls_dir)
            tls = (str(d / "ca.pem"), str(d / "collector.pem"),
                   str(tls_key or d / "collector.key"))
            for f in tls:
                if not Path(f).exists():
                    raise ValueError(f"{f}: missing; run `fleet-collector pki init --dir "
                                     f"{tls_dir}`")
                if not os.access(f, os.R_OK):
                    raise ValueError(f"{f}: not readable by this user (uid {os.getuid()}); "
                                     "under systemd hand the key over with LoadCredential= "
                                     "and --tls-key %d/collector.key "
                                     "(deploy/fleet-collector.service)")
        next_export = 0.0
        next_expiry = 0.0
        state = pki_state(tls_dir) if tls_dir else None
        acl_next = None
        reopen = False              # a reopening waits for the port the closed session held
        while True:
            zconf = collector_config(listen, config_file, connect, tls)
            if tls_dir:
                acl = acl_next if acl_next is not None else access_control(tls_dir)
                zconf.insert_json5("access_control", json.dumps(acl))
                log.info("access control: %d machine certificates, each on its own keys",
                         len(acl["subjects"]) - 1)
            reload = False
            with _open(zconf, stop, listen, 15.0 if reopen else 0.0) as session, \
                    _office_session(office_eps, stop) as office:
                face = office or session
                q1 = session.declare_queryable(f"{base}/ingest" if base != "fleet/**" else
                                               "fleet/*/*/ingest", ingest.on_query)
                q2 = session.declare_queryable(f"{base}/hello" if base != "fleet/**" else
                                               "fleet/*/*/hello", ingest.on_query)
                q3 = face.declare_queryable(sql_key, sqlw.on_query)
                q3t = face.declare_queryable(f"{sql_key}/*", sqlw.on_query)   # tenants
                q4 = face.declare_queryable(admin_key(name), ingest.on_admin)
                live = session.liveliness().declare_subscriber(
                    "fleet/*/*/alive" if base == "fleet/**" else f"{base}/alive",
                    ingest.on_presence, history=True)
                token = session.liveliness().declare_token(wire.keys.collector_alive(name))
                sqlw.session = face
                side.write_text(json.dumps({"pid": os.getpid(), "listen": listen,
                                            "query_endpoints": office_eps or listen,
                                            "sql_key": sql_key,
                                            "admin_key": admin_key(name),
                                            "tls_dir": str(Path(tls_dir).resolve())
                                            if tls_dir else None}))
                log.info("collector listening on %s, database %s", ", ".join(listen), db)
                if ready is not None:
                    ready.set()
                next_pki = time.monotonic() + pki_poll
                while not stop.wait(0.5):
                    now = time.monotonic()
                    if export_dir and now >= next_export:
                        next_export = now + export_every
                        sqlw.export(export_dir)
                    if tls_dir and now >= next_expiry:
                        next_expiry = now + 86400.0     # at the start, then daily
                        try:
                            for line in expiry_warnings(tls_dir):
                                log.warning("%s", line)
                        except UsageError as e:
                            log.warning("cannot check certificate expiry: %s", e)
                    if tls_dir and pki_poll > 0 and now >= next_pki:
                        next_pki = now + pki_poll
                        new = pki_state(tls_dir)
                        if new != state:
                            try:      # a certificate being written is unreadable for now
                                acl_next = access_control(tls_dir)
                            except UsageError as e:
                                log.warning("PKI changed but cannot be read yet (%s); "
                                            "keeping the current access control", e)
                                continue
                            state, reload = new, True
                            break
                for h in (q1, q2, q3, q3t, q4, live, token):
                    h.undeclare()
                sqlw.session = None
                # answer what is queued while the session is still open
                if reload:
                    end = time.monotonic() + 5.0
                    while not ingest.q.empty() and time.monotonic() < end:
                        time.sleep(0.02)
                    time.sleep(0.1)            # the batch being committed
                else:
                    log.info("stopping: finishing queued work")
                    ingest.stop()
                    ingest.join()
            if not reload:
                break
            reopen = True
            log.info("the PKI changed (a machine issued or revoked): reopening the Zenoh "
                     "session with the new access control")
        if export_dir:
            sqlw.export(export_dir)
        sqlw.stop()
    finally:
        side.unlink(missing_ok=True)
        store.close()
    log.info("stopped: %(stored)d cycles stored, %(duplicates)d duplicates, "
             "%(rejected)d rejected", ingest.stats)
    return 0
