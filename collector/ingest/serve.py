"""``fleet-collector serve``: the office endpoint. Zenoh router on --listen, DuckDB behind.

Queryables:  fleet/*/*/ingest (batches of summaries), fleet/*/*/hello (registration),
             under --subscribe's part of the key space;
             fleet/collector/<name>/sql (read-only SQL for ``fleet-collector sql``:
             collector/ingest/sqlface.py), fleet/collector/<name>/sql/<customer> (the
             same, one customer's rows only; a streaming reader holds the liveliness
             token <that key>/reader/<id> while it reads),
             fleet/collector/<name>/admin (``fleet-collector machines --tz/--oem/
             --serial/--pin`` and ``tickets import``, applied by the ingest thread:
             collector/ingest/admin.py).
Sidecar:     <db>.collector.json names the process, the endpoints, the sql_key and
             admin_key above and the TLS directory, for the office commands.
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
import signal
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import duckdb
import zenoh

from collector.access.pki import access_control, expiry_warnings
from collector.ingest.admin import AdminIngestor, admin_key
from collector.ingest.sidecar import collector_name, sidecar_path
from collector.ingest.sqlface import SQL_TIMEOUT, SqlFace
from collector.store.base import held
from collector.store.db import Store, mark_path
from shared import wire
from shared.errors import UsageError
from shared.zconfig import collector_config, zenoh_reason

__all__ = ["serve", "is_loopback", "pki_state"]

log = logging.getLogger("collector.serve")

#: the key space a collector owns unless --subscribe narrows it
ALL_KEYS = f"{wire.keys.ROOT}/**"


def _open(zconf: zenoh.Config, stop: threading.Event, listen: list[str],
          patience: float = 0.0) -> zenoh.Session:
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
def _office_session(endpoints: list[str] | None,
                    stop: threading.Event) -> Iterator[zenoh.Session | None]:
    """The loopback-only session of the SQL and admin faces, or None (not needed)."""
    if not endpoints:
        yield None
        return
    with _open(collector_config(endpoints), stop, endpoints) as s:
        yield s


def pki_state(tls_dir: str | Path) -> tuple[tuple[str, int | None, int | None], ...]:
    """What the access control is made of: the certificate files and the revocation
    list, by name, size and modification time (cheap to poll)."""
    d = Path(tls_dir)
    files = [d / "ca.pem", d / "collector.pem", d / "revoked.txt",
             *sorted((d / "machines").glob("*/*.pem")), *sorted((d / "office").glob("*.pem"))]
    out: list[tuple[str, int | None, int | None]] = []
    for f in files:
        try:
            st = f.stat()
            out.append((str(f.relative_to(d)), st.st_size, st.st_mtime_ns))
        except OSError:
            out.append((str(f.relative_to(d)), None, None))
    return tuple(out)


def _tls_files(tls_dir: str | None, tls_key: str | None) -> tuple[str, str, str] | None:
    """The CA, the collector's certificate and its key, each checked readable."""
    if not tls_dir:
        return None
    d = Path(tls_dir)
    tls = (str(d / "ca.pem"), str(d / "collector.pem"), str(tls_key or d / "collector.key"))
    for f in tls:
        if not Path(f).exists():
            raise ValueError(f"{f}: missing; run `fleet-collector pki init --dir {tls_dir}`")
        if not os.access(f, os.R_OK):
            raise ValueError(f"{f}: not readable by this user (uid {os.getuid()}); "
                             "under systemd hand the key over with LoadCredential= "
                             "and --tls-key %d/collector.key "
                             "(deploy/fleet-collector.service)")
    return tls


def _open_store(db: str, export_dir: str | None, memory_limit: str | None) -> Store:
    try:
        store = Store(db)
    except duckdb.IOException as e:
        held(e, db)
        raise UsageError(f"{db}: held by another process (a collector serving it "
                         "already?)") from None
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
    return store


class _Service:
    """A running collector's sessions and timers; ``session()`` runs one Zenoh session
    until stop (False) or a PKI change that needs the session reopened (True)."""

    def __init__(self, db: str, listen: list[str], base: str, ingest: AdminIngestor,
                 sqlw: SqlFace, stop: threading.Event, opts: dict[str, Any]) -> None:
        self.db, self.listen, self.base = db, listen, base
        #: it opened its Zenoh session once (else it never served: see serve)
        self.listened = False
        self.ingest, self.sqlw, self.stop = ingest, sqlw, stop
        self.opts = opts
        self.tls_dir: str | None = opts["tls_dir"]
        self.name = collector_name(db)
        self.sql_key = sqlw.sql_key
        self.office_eps: list[str] | None = None
        if not self.tls_dir and not all(is_loopback(e) for e in listen):
            self.office_eps = [f"tcp/127.0.0.1:{_free_port()}"]
            log.warning("plain TCP on %s: the SQL and admin faces are served only on %s "
                        "(loopback); give --tls-dir to reach them with certificates",
                        ", ".join(listen), self.office_eps[0])
        self.next_export = 0.0
        self.next_expiry = 0.0
        self.next_pki = 0.0
        self.state = pki_state(self.tls_dir) if self.tls_dir else None
        self.acl_next: dict[str, Any] | None = None

    def _leaf(self, leaf: str) -> str:
        return f"{self.base}/{leaf}" if self.base != ALL_KEYS else \
            f"{wire.keys.ROOT}/*/*/{leaf}"

    def _config(self, tls: tuple[str, str, str] | None) -> zenoh.Config:
        zconf = collector_config(self.listen, self.opts["config_file"], self.opts["connect"],
                                 tls)
        if self.tls_dir:
            acl = self.acl_next if self.acl_next is not None else access_control(self.tls_dir)
            zconf.insert_json5("access_control", json.dumps(acl))
            log.info("access control: %d machine certificates, each on its own keys",
                     len(acl["subjects"]) - 1)
        return zconf

    def session(self, tls: tuple[str, str, str] | None, reopen: bool,
                ready: threading.Event | None) -> bool:
        zconf = self._config(tls)
        with _open(zconf, self.stop, self.listen, 15.0 if reopen else 0.0) as session, \
                _office_session(self.office_eps, self.stop) as office:
            self.listened = True
            face = office or session
            ingest, sqlw = self.ingest, self.sqlw
            handles: list[Any] = [
                session.declare_queryable(self._leaf("ingest"), ingest.on_query),
                session.declare_queryable(self._leaf("hello"), ingest.on_query),
                face.declare_queryable(self.sql_key, sqlw.on_query),
                face.declare_queryable(f"{self.sql_key}/*", sqlw.on_query),   # tenants
                face.declare_queryable(admin_key(self.name), ingest.on_admin),
                session.liveliness().declare_subscriber(self._leaf("alive"),
                                                        ingest.on_presence, history=True),
                session.liveliness().declare_token(wire.keys.collector_alive(self.name)),
            ]
            sqlw.session = face
            self._write_sidecar()
            log.info("collector listening on %s, database %s", ", ".join(self.listen),
                     self.db)
            if ready is not None:
                ready.set()
            self.next_pki = time.monotonic() + self.opts["pki_poll"]
            reload = False
            while not reload and not self.stop.wait(0.5):
                reload = self._tick(time.monotonic())
            for h in handles:
                h.undeclare()
            sqlw.session = None
            self._drain(reload)    # answer what is queued while the session is still open
        return reload

    def _write_sidecar(self) -> None:
        tls_dir = self.tls_dir
        sidecar_path(self.db).write_text(json.dumps({
            "pid": os.getpid(), "listen": self.listen,
            "query_endpoints": self.office_eps or self.listen,
            "sql_key": self.sql_key, "admin_key": admin_key(self.name),
            "tls_dir": str(Path(tls_dir).resolve()) if tls_dir else None}))

    def _tick(self, now: float) -> bool:
        """The periodic work: export, expiry warnings, the PKI check (True: changed)."""
        export_dir = self.opts["export_dir"]
        if export_dir and now >= self.next_export:
            self.next_export = now + self.opts["export_every"]
            self.sqlw.export(export_dir)
        if not self.tls_dir:
            return False
        if now >= self.next_expiry:
            self.next_expiry = now + 86400.0     # at the start, then daily
            try:
                for line in expiry_warnings(self.tls_dir):
                    log.warning("%s", line)
            except UsageError as e:
                log.warning("cannot check certificate expiry: %s", e)
        pki_poll = self.opts["pki_poll"]
        if pki_poll > 0 and now >= self.next_pki:
            self.next_pki = now + pki_poll
            return self._pki_changed()
        return False

    def _pki_changed(self) -> bool:
        assert self.tls_dir is not None
        new = pki_state(self.tls_dir)
        if new == self.state:
            return False
        try:      # a certificate being written is unreadable for now
            self.acl_next = access_control(self.tls_dir)
        except UsageError as e:
            log.warning("PKI changed but cannot be read yet (%s); keeping the current "
                        "access control", e)
            return False
        self.state = new
        return True

    def _drain(self, reload: bool) -> None:
        if reload:
            end = time.monotonic() + 5.0
            while not self.ingest.q.empty() and time.monotonic() < end:
                time.sleep(0.02)
            time.sleep(0.1)            # the batch being committed
        else:
            log.info("stopping: finishing queued work")
            self.ingest.stop()
            self.ingest.join()


def serve(db: str, listen: list[str], subscribe: str = ALL_KEYS,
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
    fresh = not Path(db).exists()
    store = _open_store(db, export_dir, memory_limit)
    ingest = AdminIngestor(store, checkpoint_every=checkpoint_every)
    sqlw = SqlFace(store, wire.keys.collector_sql(collector_name(db)), sql_workers,
                   sql_timeout, tenant_memory)
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, lambda signum, frame: stop.set())
    ingest.start()
    sqlw.start()
    svc: _Service | None = None
    try:
        svc = _Service(db, listen, base, ingest, sqlw, stop, {
            "tls_dir": tls_dir, "config_file": config_file, "connect": connect,
            "export_dir": export_dir, "export_every": export_every, "pki_poll": pki_poll})
        tls = _tls_files(tls_dir, tls_key)
        reopen = False          # a reopening waits for the port the closed session held
        while svc.session(tls, reopen, ready):
            reopen = True
            log.info("the PKI changed (a machine issued or revoked): reopening the Zenoh "
                     "session with the new access control")
        if export_dir:
            sqlw.export(export_dir)
        sqlw.stop()
    finally:
        sidecar_path(db).unlink(missing_ok=True)
        store.close()
        if fresh and (svc is None or not svc.listened):
            # it never served (the port taken, a bad config): leave no empty file behind
            for f in (Path(db), Path(f"{db}.wal"), mark_path(db)):
                f.unlink(missing_ok=True)
    log.info("stopped: %(stored)d cycles stored, %(duplicates)d duplicates, "
             "%(rejected)d rejected", ingest.stats)
    return 0
