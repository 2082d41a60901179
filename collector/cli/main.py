"""``fleet-collector``: the office side's command line."""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import io
import json
import logging
import sys
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import duckdb
import zenoh

from collector.store import QueryError
from shared import wire
from shared.cli import add_diagnostics, add_version, parse, run_command
from shared.errors import UsageError
from shared.ids import ID_RULE, check_id
from shared.zconfig import check_endpoint, client_config, open_session

DESCRIPTION = """\
Fleet collector: receives cycle summaries from loader agents over Zenoh, stores them
exactly once in DuckDB, and answers SQL over the fleet data.

start here:
  fleet-collector serve --db fleet.duckdb --listen tcp/127.0.0.1:7447
  fleet-collector sql --db fleet.duckdb "SELECT kind, count(*) FROM cycles GROUP BY kind"
"""


SQL_EPILOG = """\
rows: --csv and --json print every row, streamed in bounded memory (also through a
running collector, which sends the result in parts). The table holds at most 10000
rows. With --max-rows N (or the table's cap) the rows after the first N are counted
(for up to half of --timeout; past that "at least") and a note on stderr, and the
table's footer, say how many were left out; the exit status is still 0.

exit status: 0 the rows were printed (all of them, or the first N with the note);
2 bad input, a refused or failed query, or no complete answer from the collector (what
was printed before the error line is incomplete); 3 internal error; 130 interrupted.
"""


EPILOG = """\
exit status: 0 success; 1 `pki status`: a certificate expired or expires within
--warn-days; 2 bad input or a setting to fix (one "error: ..." line on stderr: a bad
option, a malformed endpoint or a port outside 1-65535, a listen port already in use,
a collector that cannot be reached, a refused or failed query); 3 internal error
(logged; --debug shows the traceback); 130 interrupted.
"""

SERVE_EPILOG = """\
exit status: 0 stopped by SIGTERM/SIGINT after committing and acknowledging what was
queued; 2 cannot start: a malformed --listen/--connect endpoint, a port outside
1-65535, the port already in use or the address not on this host (one "error: ..."
line naming the endpoint, at once); 3 internal error.
"""


def _serve(args) -> int:
    from collector.serve import serve
    for ep in args.connect or []:
        check_endpoint(ep)
    for ep in args.listen:
        check_endpoint(ep)
        host = ep.split("/", 1)[1].rsplit(":", 1)[0]
        if ep.startswith("tls/") and not args.tls_dir:
            raise UsageError(f"{ep}: a tls/ endpoint needs --tls-dir (see `fleet-collector "
                             "pki init`)")
        if ep.startswith("tcp/") and host not in ("127.0.0.1", "localhost", "[::1]"):
            logging.getLogger("collector").warning(
                "PLAIN TCP on a non-loopback address (%s): anyone on the network can send "
                "and read; use TLS outside the lab", ep)
    if args.sql_workers < 1 or args.sql_timeout <= 0 or args.tenant_memory <= 0:
        raise UsageError("--sql-workers, --sql-timeout and --tenant-memory must be positive")
    return serve(args.db, args.listen, args.subscribe, config_file=args.config,
                 connect=args.connect, export_dir=args.export, export_every=args.export_every,
                 tls_dir=args.tls_dir, pki_poll=args.pki_poll,
                 checkpoint_every=args.checkpoint_every, sql_workers=args.sql_workers,
                 sql_timeout=args.sql_timeout, memory_limit=args.memory_limit,
                 tenant_memory=int(args.tenant_memory * 2**20), tls_key=args.tls_key)


CERT_HELP = ("a customer's office certificate (fleet-collector pki issue --office; its "
             "key beside it, .key): query through the running collector as that "
             "customer, seeing only its rows")

#: SqlQuery.max_rows for "no cap" (a collector of an earlier release caps it at a million)
ALL_ROWS = 2**62
#: rows per reply when a result streams from a running collector
STREAM_CHUNK = 5000
#: the table format's default cap (it aligns columns, so it holds what it shows)
TABLE_ROWS = 10000


def _collector_info(db: str) -> dict:
    from collector.serve import sidecar_path
    side = sidecar_path(db)
    try:
        return json.loads(side.read_text())
    except (OSError, ValueError):
        raise UsageError(f"{db}: the database is in use by another process and no running "
                         f"collector announced itself in {side}") from None


def _running_collector(db: str) -> tuple[dict, list[str]]:
    """What the collector holding ``db`` announced in its sidecar file, and its
    endpoints as seen from this host."""
    info = _collector_info(db)
    return info, _query_endpoints(info)


def _query_endpoints(info: dict) -> list[str]:
    """Where the collector's SQL and admin faces are (a loopback-only endpoint of their
    own when it listens in plain TCP beyond loopback: collector/serve.py)."""
    eps = info.get("query_endpoints") or info.get("listen", [])
    return [e.replace("0.0.0.0", "127.0.0.1") for e in eps]


class _CollectorRows:
    """A query's rows through the running collector, part by part (the ``?stream``
    protocol of collector/serve.py), in memory bounded by a few parts. The same face as
    collector.store.Rows: ``columns``, ``types``, ``chunks()``, then ``left_out`` and
    ``exact``. A part missing, or the end marker not arriving, is an error (UsageError),
    never a shorter result."""

    def __init__(self, db: str, sql: str, max_rows: int | None, timeout: float,
                 customer: str | None = None, cert: str | None = None) -> None:
        info = _collector_info(db)
        self.eps = _query_endpoints(info)
        self.timeout = timeout
        self.shown, self.left_out, self.exact = 0, 0, True
        tls, key = _tls_of(info), info["sql_key"]
        if cert is not None:                  # a customer's office certificate
            if customer is None:              # (open_rows has checked it against --customer)
                customer = _cert_customer(cert, None)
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
            self._first = self._next()
            if self._first is None:
                raise UsageError(f"the collector at {', '.join(self.eps)} did not answer "
                                 f"within {timeout:g} s")
        except BaseException:
            self.close()
            raise
        res = self._first[0]
        if res.error:
            self.close()
            raise QueryError(res.error)
        self.columns, self.types = res.columns, res.types

    def _next(self) -> tuple[wire.SqlResult, dict | None] | None:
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

    def chunks(self) -> Iterator[list[list]]:
        part = self._first
        while True:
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
            if part is None:
                raise UsageError(f"the answer of the collector at {', '.join(self.eps)} "
                                 f"broke off after {self.shown} rows (within --timeout "
                                 f"{self.timeout:g} s?); the output is incomplete")

    def result(self) -> wire.SqlResult:
        rows = [r for part in self.chunks() for r in part]
        return wire.SqlResult(wire.SCHEMA_VERSION, self.columns, self.types, rows,
                              truncated=self.left_out > 0)

    def close(self) -> None:
        self._session.close()

    def __enter__(self) -> _CollectorRows:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ask_admin(db: str, request: dict, timeout: float) -> str | dict:
    """An admin request to the running collector that holds ``db`` (collector/admin.py);
    what it did, or UsageError with its refusal."""
    info, eps = _running_collector(db)
    if not info.get("admin_key"):
        raise UsageError(f"{db}: in use by a collector that takes no admin requests (an "
                         "older release): stop it, run this again, then start it")
    with open_session(client_config(eps, _tls_of(info)),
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


def _tls_of(info: dict) -> tuple[str, str, str] | None:
    """The office tools speak TLS with the collector's own certificate."""
    d = info.get("tls_dir")
    if not d:
        return None
    return (str(Path(d) / "ca.pem"), str(Path(d) / "collector.pem"),
            str(Path(d) / "collector.key"))


def _cert_customer(cert: str, customer: str | None) -> str:
    """The customer of an office certificate; --customer may only repeat it."""
    from collector.pki import office_customer
    mine = office_customer(cert)
    if customer is not None and customer != mine:
        raise UsageError(f"--cert {cert} is customer {mine}'s: it cannot query customer "
                         f"{customer}")
    return mine


@contextmanager
def open_rows(db: str, sql: str, max_rows: int | None = None, timeout: float = 30.0,
              customer: str | None = None, count_for: float | None = None,
              cert: str | None = None):
    """A read-only query's rows, read in chunks (``chunks()``; then ``left_out`` rows
    after ``max_rows`` were counted, ``exact`` or at least): on the file directly, or
    through the running collector. With ``customer``, the query sees only that
    customer's rows (collector/tenant.py). With ``cert`` (a customer's office
    certificate), only through the running collector, as that customer. Rows left out
    are counted for up to ``count_for`` seconds (default: half the timeout). Raises
    QueryError."""
    from collector.store import Rows
    if count_for is None:
        count_for = timeout / 2
    if not Path(db).exists():
        raise UsageError(f"{db}: no such database")
    if cert is not None:
        customer = _cert_customer(cert, customer)
        from collector.serve import sidecar_path
        if not sidecar_path(db).exists():
            raise UsageError(f"--cert: a customer's certificate queries through the running "
                             f"collector, and none holds {db}")
        con = None
    else:
        try:
            con = duckdb.connect(db, read_only=True)
        except duckdb.IOException:
            con = None                     # a running collector holds the file
    if con is None:
        with _CollectorRows(db, sql, max_rows, timeout, customer, cert) as rows:
            yield rows
        return
    try:
        if customer is not None:
            from collector.tenant import tenant_rows
            with tenant_rows(con, customer, sql, max_rows, timeout,
                             count_for=count_for) as rows:
                yield rows
            return
        from collector.views import create_views
        try:
            create_views(con, temp=True)   # this release's views, even on an older file
        except duckdb.Error:
            pass                           # a file without the tables: queries will say so
        with Rows(con, sql, max_rows, count_for=count_for) as rows:
            yield rows
    finally:
        con.close()


def run_sql(db: str, sql: str, max_rows: int = 10000, timeout: float = 30.0,
            customer: str | None = None, cert: str | None = None) -> wire.SqlResult:
    """Run a read-only query, all its rows at once (at most ``max_rows``; ``truncated``
    says if there were more): on the file directly, or through the running collector.
    With ``customer``, the query sees only that customer's rows (collector/tenant.py)."""
    try:
        with open_rows(db, sql, max_rows, timeout, customer, count_for=0.0,
                       cert=cert) as rows:
            return rows.result()
    except QueryError as e:
        return wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))


def _cert_only(args) -> str | None:
    """The customer to check a --cert against (the commands that narrow by customer
    themselves run office-wide otherwise)."""
    return args.customer if args.cert else None


def _complete(db: str, max_rows: int, timeout: float, customer: str | None = None,
              cert: str | None = None):
    """A query function for the office commands: all rows of a query, or an error if
    there are more than ``max_rows`` (a report on part of the data would mislead).
    With ``cert``, as that customer's office (through the running collector)."""
    if cert is not None:                  # the certificate read once, not per query
        customer = _cert_customer(cert, customer)

    def query(sql: str) -> wire.SqlResult:
        res = run_sql(db, sql, max_rows, timeout, customer, cert)
        if res.truncated:
            raise UsageError(f"{db}: a query of this command gave more than {max_rows} rows; "
                             "narrow it (e.g. --customer) or split the database")
        return res
    return query


def format_result(res: wire.SqlResult, fmt: str, left_out: int | None = None,
                  exact: bool = True) -> str:
    """The rows as JSON Lines, CSV or an aligned table; the table's footer says how many
    rows were left out (``left_out``, at least that many unless ``exact``)."""
    if fmt == "json":
        return "\n".join(_json_lines(res.columns, res.rows))
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(res.columns)
        w.writerows(res.rows)
        return buf.getvalue().rstrip("\n")
    cells = [[("NULL" if v is None else f"{v:.6g}" if isinstance(v, float) else str(v))
              for v in r] for r in res.rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(res.columns)]
    num = [t.upper() in ("BIGINT", "INTEGER", "DOUBLE", "FLOAT", "HUGEINT", "SMALLINT",
                         "TINYINT", "UBIGINT", "DECIMAL") or t.upper().startswith("DECIMAL")
           for t in res.types]

    def line(vals):
        return "  ".join(v.rjust(w) if n else v.ljust(w)
                         for v, w, n in zip(vals, widths, num, strict=True)).rstrip()
    out = [line(res.columns), "  ".join("-" * w for w in widths)]
    out += [line(r) for r in cells]
    n = len(res.rows)
    if left_out is None:
        left_out, exact = int(res.truncated), not res.truncated
    more = f"; {left_out_text(left_out, exact)}" if left_out else ""
    out.append(f"({n} row{'s' if n != 1 else ''}{more})")
    return "\n".join(out)


def left_out_text(n: int, exact: bool) -> str:
    return f"{'' if exact else 'at least '}{n} more row{'s' if n != 1 or not exact else ''} " \
           "left out"


def _json_lines(columns: list[str], rows: list[list]) -> Iterator[str]:
    for r in rows:
        yield json.dumps(dict(zip(columns, r, strict=True)))


def _export(args) -> int:
    from collector.lake import export_lake
    from collector.store import Store
    if not Path(args.db).exists():
        raise UsageError(f"{args.db}: no such database")
    try:
        st = Store(args.db)     # as the collector opens it: an older file gets its lake name
    except duckdb.IOException:
        raise UsageError(f"{args.db}: in use by a running collector; start it with "
                         "--export DIR to keep an export fresh") from None
    try:
        stats = export_lake(st.con, args.out)
    finally:
        st.close()
    print(f"exported to {args.out} as {stats.shard}: {stats.summary()}")
    return 0


def _match(args) -> int:
    from collector.match import load_catalog, match
    figs, out = match(_complete(args.db, 100000, args.timeout, _cert_only(args), args.cert),
                      load_catalog(args.catalog), args.customer)
    if not figs:
        raise UsageError(f"no cycles of customer {args.customer!r} in {args.db}")
    if args.json:
        for r in out:
            print(json.dumps({"customer_id": r.customer_id, "machine_id": r.machine_id,
                              "option_id": r.option.id, "option": r.option.name,
                              "weight": r.option.weight, "because": r.explanation()}))
        return 0
    from collector.tickets import recalibration, recalibration_text
    try:
        drift = recalibration(_complete(args.db, 100000, args.timeout), args.customer)
    except ValueError:             # a collector of an older release: no such view
        drift = {}
    for m in figs:
        mine = [r for r in out if r.machine_id == m]
        f = figs[m]
        print(f"{m}: {_pct(f['short_share'])} short, {_pct(f['long_share'])} long loading, "
              f"{_pct(f['idle_share'])} idle, {_num(f['loads_per_h'])} loads/h, "
              f"mean fill {_pct(f['fill_mean'])}")
        if m in drift:             # the figures above rest on the load estimate
            print(f"  {recalibration_text(drift[m])}")
        if not mine:
            print("  no option of the catalog stands out for this usage")
        for i, r in enumerate(mine, 1):
            print(f"  {i}. {r.explanation()}")
    return 0


def _report(args) -> int:
    from collector.report import build_report
    query = _complete(args.db, 1_000_000, args.timeout, _cert_only(args), args.cert)
    path = build_report(query, args.customer, args.out, args.catalog)
    print(f"wrote {path}")
    return 0


def _aemp(args) -> int:
    from collector.aemp import check_base_url, serve_snapshot, take, write_snapshot
    from collector.store import check_machine_field
    query = _complete(args.db, 1_000_000, args.timeout, args.customer, args.cert)
    try:
        oem = check_machine_field("oem_name", args.oem)
    except ValueError as e:
        raise UsageError(f"--oem: {e}") from None
    try:
        base_url = check_base_url(args.base_url) if args.base_url is not None else None
    except ValueError as e:
        raise UsageError(f"--base-url: {e}") from None
    if args.out:
        try:
            paths = write_snapshot(query, args.out, base_url, oem)
        except ValueError as e:
            raise UsageError(f"{args.db}: {e}") from None
        print(f"wrote {len(paths) // 2} page(s), JSON and XML, under "
              f"{Path(args.out) / 'Fleet'}")
        return 0
    host, _, port = args.serve.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise UsageError(f"--serve {args.serve!r}: expected HOST:PORT, e.g. 127.0.0.1:8015")
    try:
        take(query, oem)                   # a bad database or customer fails now, exit 2
    except ValueError as e:
        raise UsageError(f"{args.db}: {e}") from None
    import signal
    import threading
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: stop.set())
    try:
        serve_snapshot(query, host.strip("[]"), int(port), stop, args.refresh,
                       base_url=base_url, oem=oem)
    except OSError as e:
        raise UsageError(f"--serve {args.serve}: {e.strerror or e}") from None
    return 0


def _representative(args) -> int:
    from collector.representative import representative
    query = _complete(args.db, 10_000_000, args.timeout, _cert_only(args), args.cert)
    r = representative(query, args.customer, args.kind)
    if args.json:
        print(json.dumps(r))
    else:
        load = "-" if r["load"] is None else f"{r['load']:.2f}"
        print(f"most typical {r['kind']} cycle of {r['customer_id']} (medoid of "
              f"{r['candidates']} on {', '.join(r['features'])}): machine {r['machine_id']} "
              f"seq {r['seq']} at {r['started_at']}: {r['duration_s']:.1f} s, r "
              f"{_num(r['distance'])} m, load {load} t, events {r['events']}")
    return 0


def _fetch_cycle(args) -> int:
    from collector.serve import sidecar_path
    eps = args.connect
    info = {}
    if not eps:
        try:
            info = json.loads(sidecar_path(args.db).read_text())
        except (OSError, ValueError, TypeError):
            raise UsageError("give --connect ENDPOINT, or --db of a running collector") from None
        eps = [e.replace("0.0.0.0", "127.0.0.1") for e in info.get("listen", [])]
    customer = args.customer
    if customer is None and args.db:
        # the machine's own key: under TLS the access control passes no wildcard to it
        rows = run_sql(args.db, "SELECT customer_id FROM machines WHERE machine_id = "
                       f"'{args.machine}'", 1, args.timeout).rows
        customer = rows[0][0] if rows else None
    key = wire.keys.cycle(customer, args.machine) if customer else \
        f"fleet/*/{args.machine}/cycle"
    with open_session(client_config(eps, _tls_of(info)),
                      f"cannot reach {', '.join(eps)}") as s:
        reply = None
        for r in s.get(key, payload=wire.encode(wire.CycleRequest(wire.SCHEMA_VERSION,
                                                                  args.seq)),
                       timeout=args.timeout):
            if r.ok is not None:
                reply = wire.decode(r.ok.payload.to_bytes())
    if reply is None:
        raise UsageError(f"machine {args.machine} did not answer (is its agent running?)")
    if isinstance(reply, wire.Nack):
        raise UsageError(f"machine {args.machine}: {reply.reason}")
    import numpy as np
    cols = {c: np.asarray(v) for c, v in zip(reply.columns, reply.values, strict=True)}
    con = duckdb.connect()
    con.register("sig", cols)
    out = str(args.out).replace("'", "''")
    con.execute(f"COPY (SELECT * FROM sig) TO '{out}' (FORMAT parquet)").fetchall()
    con.close()
    print(f"wrote {args.out}: cycle {reply.seq} of {args.machine}, "
          f"{len(reply.values[0])} samples, {reply.end - reply.start:.1f} s")
    return 0


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _num(x) -> str:
    return "-" if x is None else f"{x:.0f}"


def _pki(args) -> int:
    from collector import pki
    if args.pki_command == "init":
        pki.init(args.dir, args.host or ["127.0.0.1", "localhost"])
        print(f"fleet CA and collector certificate written to {args.dir} (keys mode 0600)")
    elif args.pki_command == "issue" and args.office:
        pem = pki.issue_office(args.dir, args.customer, days=args.days)
        print(f"issued {pem} (common name {pki.common_name(pem)}, valid {args.days} days) "
              f"and its key: customer {args.customer}'s analysts query with --cert {pem} "
              "and see only its rows; a running collector admits it at its next PKI check")
    elif args.pki_command == "issue":
        pem = pki.issue_machine(args.dir, args.customer, args.machine, days=args.days)
        print(f"issued {pem} (common name {pki.common_name(pem)}, valid {args.days} days) "
              "and its key; a running collector admits it at its next PKI check")
    elif args.pki_command == "status":
        return _pki_status(pki, args)
    elif args.office:
        serial = pki.revoke_office(args.dir, args.customer)
        print(f"revoked the office certificate of {args.customer} (serial {serial:x}); a "
              "running collector shuts it out at its next PKI check")
    else:
        serial = pki.revoke(args.dir, args.customer, args.machine)
        print(f"revoked {args.customer}/{args.machine} (serial {serial:x}); its key pair is "
              "removed from the PKI directory; a running collector shuts it out at its next "
              "PKI check")
    return 0


def _pki_status(pki, args) -> int:
    """The certificates with their expiry; exit 1 if one expires within --warn-days."""
    now = dt.datetime.now(dt.UTC)
    certs = pki.status(args.dir)
    rows = []
    soon = 0
    for c in certs:
        left = c.days_left(now)
        state = "expired" if left <= 0 else "expires soon" if left <= args.warn_days else "ok"
        soon += state != "ok"
        rows.append((c.role, c.name, f"{c.serial:x}", c.not_after.strftime("%Y-%m-%d"),
                     f"{left:.0f}", state))
    head = ("role", "common name", "serial", "expires", "days left", "state")
    w = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        print("  ".join(x.ljust(w[i]) for i, x in enumerate(r)).rstrip())
    if soon:
        print(f"{soon} certificate(s) expired or expiring within {args.warn_days} days",
              file=sys.stderr)
    return 1 if soon else 0


MACHINE_COLS = ("machine_id", "customer_id", "model", "max_load", "tz", "first_seen",
                "last_seen", "oem_name", "serial_number", "pin")
#: machines' options that set an AEMP header field: (option, registry column)
MACHINE_FIELD_OPTIONS = (("oem", "oem_name"), ("serial", "serial_number"), ("pin", "pin"))


def _machines(args) -> int:
    """List the machine registry, or set a machine's time zone (--tz MACHINE ZONE) or
    AEMP header fields (--oem, --serial, --pin MACHINE VALUE): directly in the file, or
    through the running collector that holds it."""
    from collector.admin import field_done
    from collector.store import Store, check_machine_field, check_zone
    if not Path(args.db).exists():
        raise UsageError(f"{args.db}: no such database")
    changes: list[tuple[dict, str]] = []     # (admin request, what it does)
    if args.tz:
        machine, zone = args.tz
        check_id(machine, "machine id")
        check_zone(zone)
        changes.append(({"op": "set_tz", "machine": machine, "tz": zone},
                        f"machine {machine}: time zone {zone}"))
    for option, field in MACHINE_FIELD_OPTIONS:
        for machine, value in getattr(args, option) or []:
            check_id(machine, "machine id")
            try:
                value = check_machine_field(field, value)
            except ValueError as e:
                raise UsageError(f"--{option} {machine}: {e}") from None
            changes.append(({"op": "set_field", "machine": machine, "field": field,
                             "value": value}, field_done(machine, field, value)))
    if changes:
        try:
            st = Store(args.db)
        except duckdb.IOException:            # held by a running collector: ask it
            for req, _ in changes:
                print(_ask_admin(args.db, req, args.timeout))
            return 0
        try:
            for req, done in changes:
                if req["op"] == "set_tz":
                    st.set_machine_tz(req["machine"], req["tz"])
                else:
                    st.set_machine_field(req["machine"], req["field"], req["value"])
                print(done)
        finally:
            st.close()
        return 0
    res = run_sql(args.db, "SELECT * FROM machines ORDER BY machine_id", 1_000_000,
                  args.timeout)
    if res.error:
        raise UsageError(res.error)
    rows = [dict(zip(res.columns, r, strict=True)) for r in res.rows]
    for r in rows:                      # a file from before time zones has no tz: UTC
        r["tz"] = r.get("tz") or "UTC"
    out = wire.SqlResult(wire.SCHEMA_VERSION, list(MACHINE_COLS),
                         ["DOUBLE" if c == "max_load" else "VARCHAR" for c in MACHINE_COLS],
                         [[r.get(c) for c in MACHINE_COLS] for r in rows])
    print(format_result(out, "json" if args.json else "csv" if args.csv else "table"))
    return 0


def _sql(args) -> int:
    """Every row for --csv/--json, written as it arrives; at most --max-rows (the table:
    10000 by default); rows left out are counted and said on stderr, exit 0."""
    fmt = "json" if args.json else "csv" if args.csv else "table"
    cap = args.max_rows if args.max_rows is not None else \
        TABLE_ROWS if fmt == "table" else None
    if cap is not None and cap < 1:
        raise UsageError(f"--max-rows {cap}: give 1 or more (leave it out for all rows)")
    out = sys.stdout
    if args.query == "-":
        if sys.stdin.isatty():
            raise UsageError("sql -: reads the query from standard input, which is a "
                             "terminal (pipe it in: ... | fleet-collector sql --db F -)")
        args.query = sys.stdin.read()
    if args.lake is not None:
        if args.cert:
            raise UsageError("--cert queries a running collector; a lake is read directly "
                             "(--customer for one customer's rows)")
        from collector.lake import lake_rows
        opened = lake_rows(args.lake, args.query, cap, args.timeout, args.customer)
    else:
        opened = open_rows(args.db, args.query, cap, args.timeout, args.customer,
                           cert=args.cert)
    with opened as rows:
        if fmt == "table":
            res = rows.result()
            print(format_result(res, fmt, rows.left_out, rows.exact))
        elif fmt == "csv":
            w = csv.writer(out, lineterminator="\n")
            w.writerow(rows.columns)
            for part in rows.chunks():
                w.writerows(part)
        else:
            for part in rows.chunks():
                out.write("".join(line + "\n" for line in _json_lines(rows.columns, part)))
        out.flush()
    if rows.left_out:
        print(f"note: {rows.shown} rows shown, {left_out_text(rows.left_out, rows.exact)} "
              + (f"(--max-rows {cap})" if args.max_rows is not None else
                 f"(the table shows at most {cap}: raise it with --max-rows N, or give "
                 "--csv or --json for all)"), file=sys.stderr)
    return 0


def _office(p: argparse.ArgumentParser, customer: bool = True, timeout: float = 60.0) -> None:
    """The options every office query command shares."""
    p.add_argument("--db", required=True, metavar="FILE", help="fleet database (DuckDB)")
    if customer:
        p.add_argument("--customer", required=True, metavar="ID")
    p.add_argument("--timeout", type=float, default=timeout,
                   help="seconds to wait for a running collector")
    p.add_argument("--cert", metavar="PEM", help=CERT_HELP)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet-collector", description=DESCRIPTION,
                                epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version(p)
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    s = sub.add_parser("serve", help="run the collector (Zenoh endpoint + DuckDB)",
                       description="Accept Zenoh connections on ENDPOINT and store what "
                                   "agents send in the DuckDB file. SIGTERM/SIGINT stop "
                                   "it cleanly.", epilog=SERVE_EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--db", required=True, metavar="FILE", help="DuckDB file")
    s.add_argument("-l", "--listen", required=True, action="append", metavar="ENDPOINT",
                   help="e.g. tcp/127.0.0.1:7447 (repeatable)")
    s.add_argument("--subscribe", default="fleet/**", metavar="KEYS",
                   help="the part of the key space this collector owns, e.g. 'fleet/acme/**' "
                        "(default: all of fleet/**)")
    s.add_argument("-e", "--connect", action="append", metavar="ENDPOINT",
                   help="another collector's endpoint to mesh with (repeatable)")
    s.add_argument("--export", metavar="DIR",
                   help="keep this collector's part of the Parquet lake in DIR fresh "
                        "(cycles, operating hours, machines, tickets; see `export`)")
    s.add_argument("--export-every", type=float, default=300.0, metavar="SECONDS",
                   help="how often to refresh --export (default: 300; also on stop)")
    s.add_argument("--tls-dir", metavar="PKI",
                   help="mutual TLS with the fleet CA in PKI (fleet-collector pki init): "
                        "listen on tls/HOST:PORT; agents need a machine certificate")
    s.add_argument("--tls-key", metavar="FILE",
                   help="with --tls-dir: the collector's private key from FILE instead of "
                        "PKI/collector.key (under systemd, LoadCredential= hands it over "
                        "as %%d/collector.key)")
    s.add_argument("--pki-poll", type=float, default=10.0, metavar="SECONDS",
                   help="with --tls-dir: how often to look for machines issued or revoked "
                        "since; a change reopens the Zenoh session with the new access "
                        "control (default: 10; 0: only at start)")
    s.add_argument("--checkpoint-every", type=float, default=60.0, metavar="SECONDS",
                   help="write DuckDB's WAL into the database file this often, so the WAL "
                        "never holds more than that much data (default: 60)")
    s.add_argument("--sql-workers", type=int, default=2, metavar="N",
                   help="queries answered at once, each on its own connection (default: "
                        "2); at most 16 more wait, the next is answered 'busy'")
    s.add_argument("--sql-timeout", type=float, default=600.0, metavar="SECONDS",
                   help="the longest a query may run, whatever its --timeout (default: "
                        "600; a customer's at most 300)")
    s.add_argument("--memory-limit", metavar="SIZE",
                   help="DuckDB's memory limit for the whole collector, e.g. 8GB or 50%% "
                        "(default: DuckDB's, 80%% of RAM); a query that needs more fails, "
                        "the collector goes on")
    s.add_argument("--tenant-memory", type=float, default=1024.0, metavar="MIB",
                   help="what a customer's query may use beyond the copy of its rows "
                        "(default: 1024 MiB)")
    s.add_argument("-c", "--config", metavar="FILE",
                   help="Zenoh configuration (JSON5, e.g. deploy/zenoh-collector.json5); "
                        "--listen and disabled discovery override it")
    s.set_defaults(run=_serve)
    q = sub.add_parser("sql", help="run a read-only SQL query on the fleet database",
                       description="Run a read-only query and print the result. Works while "
                                   "`serve` runs on the same file (the query then goes "
                                   "through the collector), or over the Parquet lake "
                                   "(--lake DIR) that one or more collectors export.",
                       epilog=SQL_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    where = q.add_mutually_exclusive_group(required=True)
    where.add_argument("--db", metavar="FILE", help="the fleet database (DuckDB)")
    where.add_argument("--lake", metavar="DIR",
                       help="instead: the Parquet lake the collectors export (serve "
                            "--export DIR, fleet-collector export), every collector's "
                            "part of it, with the same tables and views")
    q.add_argument("query", help='e.g. "SELECT kind, count(*) FROM cycles GROUP BY 1"; - '
                                 'reads it from standard input')
    g = q.add_mutually_exclusive_group()
    g.add_argument("--csv", action="store_true", help="CSV with a header row")
    g.add_argument("--json", action="store_true", help="JSON Lines, one object per row")
    q.add_argument("--max-rows", type=int, metavar="N",
                   help="print at most N rows and say on stderr how many were left out "
                        "(default: all rows for --csv/--json, 10000 for the table)")
    q.add_argument("--customer", metavar="ID",
                   help="tenant mode: see only this customer's rows; no file access, "
                        "queries only, limited to --timeout seconds")
    q.add_argument("--timeout", type=float, default=30.0,
                   help="seconds for the whole answer through a running collector, and "
                        "in tenant mode (default: 30)")
    q.add_argument("--cert", metavar="PEM", help=CERT_HELP)
    q.set_defaults(run=_sql)
    ms = sub.add_parser("machines", help="list the machine registry; set a machine's time zone "
                                         "or AEMP header fields",
                        description="List the registered machines (from their agents' "
                                    "hellos) with customer, model, max load, time zone, "
                                    "first/last seen and the AEMP header's OEM name, serial "
                                    "number and PIN; or set a machine's time zone with "
                                    "--tz, those header fields with --oem, --serial, --pin "
                                    "(the AEMP feed leaves out what is not set). Days and "
                                    "weeks in the views are the calendar "
                                    "days of the machine's zone (UTC unless set). Works "
                                    "while `serve` runs on the same file (the change then "
                                    "goes through the collector).")
    ms.add_argument("--db", required=True, metavar="FILE")
    ms.add_argument("--tz", nargs=2, metavar=("MACHINE", "ZONE"),
                    help="set MACHINE's time zone to ZONE, an IANA name such as "
                         "Europe/Stockholm or America/Chicago (UTC for UTC)")
    ms.add_argument("--oem", nargs=2, action="append", metavar=("MACHINE", "NAME"),
                    help="set MACHINE's maker, the AEMP feed's OEMName (repeatable; \"\" "
                         "clears it)")
    ms.add_argument("--serial", nargs=2, action="append", metavar=("MACHINE", "SERIAL"),
                    help="set MACHINE's serial number, the AEMP SerialNumber (repeatable; "
                         "\"\" clears it)")
    ms.add_argument("--pin", nargs=2, action="append", metavar=("MACHINE", "PIN"),
                    help="set MACHINE's product identification number (ISO 10261), the "
                         "AEMP PIN (repeatable; \"\" clears it)")
    g = ms.add_mutually_exclusive_group()
    g.add_argument("--csv", action="store_true", help="CSV with a header row")
    g.add_argument("--json", action="store_true", help="JSON Lines, one object per row")
    ms.add_argument("--timeout", type=float, default=30.0,
                    help="seconds to wait for a running collector")
    ms.set_defaults(run=_machines)
    pk = sub.add_parser("pki", help="the fleet CA: init, issue, revoke certificates, status",
                        description="Manage the fleet's certificate authority for mutual TLS "
                                    "(serve --tls-dir, loader-agent --tls-dir).")
    pks = pk.add_subparsers(dest="pki_command", required=True, metavar="ACTION")
    pi = pks.add_parser("init", help="create the CA and the collector's certificate")
    pi.add_argument("--dir", required=True, metavar="PKI")
    pi.add_argument("--host", action="append", help="collector host name or IP for the "
                                                    "certificate (repeatable; default "
                                                    "127.0.0.1, localhost)")
    for name, hlp in (("issue", "issue a machine certificate"),
                      ("revoke", "take a machine certificate out")):
        px = pks.add_parser(name, help=hlp)
        px.add_argument("--dir", required=True, metavar="PKI")
        px.add_argument("--customer", required=True, metavar="ID", help=f"customer id: {ID_RULE}")
        who = px.add_mutually_exclusive_group(required=True)
        who.add_argument("--machine", metavar="ID", help="machine id, the same rule")
        who.add_argument("--office", action="store_true",
                         help="the customer's office certificate instead: its analysts "
                              "query the collector with it (sql/report/match/aemp --cert) "
                              "and see only this customer's rows")
        if name == "issue":
            px.add_argument("--days", type=int, default=825,
                            help="validity in days (default: 825)")
    ps = pks.add_parser("status", help="list the certificates and when they expire",
                        description="List the CA's, the collector's and every machine's "
                                    "certificate with its expiry. Exit status 1 if one is "
                                    "expired or expires within --warn-days (for a "
                                    "monitoring job), 0 otherwise.")
    ps.add_argument("--dir", required=True, metavar="PKI")
    ps.add_argument("--warn-days", type=int, default=30, metavar="DAYS",
                    help="warn about certificates expiring within DAYS (default: 30)")
    pk.set_defaults(run=_pki)
    mt = sub.add_parser("match", help="rank configuration options for a customer's machines",
                        description="Rank the catalog's configuration options for each "
                                    "machine of a customer, with the usage figures that "
                                    "drove each recommendation (the recommendations view "
                                    "holds the same).")
    _office(mt, timeout=30.0)
    mt.add_argument("--catalog", metavar="FILE", help="options catalog TOML "
                                                     "(default: the built-in one)")
    mt.add_argument("--json", action="store_true", help="JSON Lines, one recommendation each")
    mt.set_defaults(run=_match)
    rp = sub.add_parser("report", help="write a self-contained HTML usage report",
                        description="Write OUT/report.html for one customer, for its "
                                    "fleet manager: the period covered, a glossary, time "
                                    "share per activity, the machines, loaded distance and "
                                    "bucket load histograms, operators, daily tonnes per "
                                    "hour over each machine's local days, the weighbridge "
                                    "reconciliation where there are tickets, and the "
                                    "configuration recommendations with the figures each "
                                    "rests on.")
    _office(rp)
    rp.add_argument("--out", required=True, metavar="DIR")
    rp.add_argument("--catalog", metavar="FILE")
    rp.set_defaults(run=_report)
    ae = sub.add_parser("aemp", help="ISO 15143-3 (AEMP 2.0) fleet snapshot: files or HTTP",
                        description="Write OUT/Fleet/1.json and 1.xml, 2.json and 2.xml, "
                                    "... (--out), or serve the same pages read-only over "
                                    "HTTP at /Fleet/1, /Fleet/2, ... (--serve, until "
                                    "SIGTERM/SIGINT), XML for Accept: application/xml or "
                                    "text/xml, JSON otherwise (406 for a type neither "
                                    "covers): the equipment header from the machine "
                                    "registry (fleet-collector machines --oem/--serial/"
                                    "--pin) and cumulative counters in hours, litres and "
                                    "kilograms, each with its own datetime; snapshotTime "
                                    "is when the snapshot was taken; 100 items per page "
                                    "with absolute self/prev/next/last links.")
    _office(ae, customer=False)
    where = ae.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", metavar="DIR", help="write the pages as files")
    where.add_argument("--serve", metavar="HOST:PORT",
                       help="serve them over HTTP, e.g. 127.0.0.1:8015 (no authentication: "
                            "loopback, or behind the office's reverse proxy)")
    ae.add_argument("--customer", metavar="ID",
                    help="only this customer's machines (through the tenant sandbox)")
    ae.add_argument("--refresh", type=float, default=10.0, metavar="SECONDS",
                    help="with --serve: recompute the snapshot at most this often "
                         "(default: 10)")
    ae.add_argument("--oem", metavar="NAME",
                    help="OEMName for machines whose registry entry has none (default: "
                         "left out for them)")
    ae.add_argument("--base-url", metavar="URL",
                    help="what the pages' links start with, e.g. https://office.example/"
                         "aemp (default: with --serve the request's Host, http://HOST:PORT; "
                         "with --out the folder as a file:// URL)")
    ae.set_defaults(run=_aemp)
    rv = sub.add_parser("representative", help="the most typical cycle of a customer",
                        description="The medoid cycle on duration, loaded distance and "
                                    "load, for driving-cycle work.")
    _office(rv)
    rv.add_argument("--kind", required=True, help="e.g. short_loading")
    rv.add_argument("--json", action="store_true")
    rv.set_defaults(run=_representative)
    fc = sub.add_parser("fetch-cycle", help="fetch a recent cycle's raw signals from its agent",
                        description="Ask the live agent of MACHINE for the raw samples of "
                                    "cycle SEQ (kept on board for --cycle-ring seconds) and "
                                    "write them as Parquet.")
    fc.add_argument("--machine", required=True, metavar="ID")
    fc.add_argument("--customer", metavar="ID",
                    help="the machine's customer (default: from --db's machine registry; "
                         "needed through a TLS collector without --db)")
    fc.add_argument("--seq", required=True, type=int)
    fc.add_argument("--out", required=True, metavar="FILE.parquet")
    fc.add_argument("--db", metavar="FILE", help="a running collector's database (to find "
                                                 "its endpoint)")
    fc.add_argument("-e", "--connect", action="append", metavar="ENDPOINT")
    fc.add_argument("--timeout", type=float, default=10.0)
    fc.set_defaults(run=_fetch_cycle)
    x = sub.add_parser("export", help="bring the database's part of a Parquet lake up to date",
                       description="Write the tables the views need (cycles, operating, "
                                   "machines, tickets) as hive-partitioned Parquet under "
                                   "OUT: OUT/cycles/customer_id=*/day=*/*.parquet and the "
                                   "like, from a database not in use (a running collector "
                                   "keeps its own part fresh with serve --export). Only "
                                   "partitions that changed since the last export are "
                                   "written; several collectors export into one OUT side "
                                   "by side. Query it with `fleet-collector sql --lake "
                                   "OUT`.")
    x.add_argument("--db", required=True, metavar="FILE",
                   help="the fleet database, not in use by a running collector")
    x.add_argument("--out", required=True, metavar="DIR",
                   help="the lake (created if missing; other collectors' files in it are "
                        "left alone)")
    x.set_defaults(run=_export)
    from collector import bench
    b = sub.add_parser("bench", help="ingest throughput from many concurrent agents",
                       description=bench.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    bench.add_arguments(b)
    b.set_defaults(run=bench.run)
    from collector import tickets
    tk, tki = tickets.add_parser(sub)
    for sp in (s, ae):                   # services: a line per meaningful event
        sp.set_defaults(log_default="INFO")
    add_diagnostics(p)
    return p


def _ids_checked(run):
    """Every --customer and --machine of the office commands is an id (shared/ids.py):
    checked before the command does anything (a bad one: one error line, exit 2)."""
    def checked(args):
        for opt in ("customer", "machine"):
            value = getattr(args, opt, None)
            if value is not None:
                check_id(value, "customer" if opt == "customer" else "machine id")
        return run(args)
    return checked


def main(argv: list[str] | None = None) -> int:
    args = parse(build_parser(), argv)
    args.run = _ids_checked(args.run)
    return run_command(args, (duckdb.Error,), "collector")


if __name__ == "__main__":
    sys.exit(main())
