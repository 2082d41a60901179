"""The fleet database's tables: their DDL, and the columns later releases added.

One writer: the ingest thread owns the write connection (DuckDB allows one writing
process; within it, cursors share the database). The tables and their columns are
described in docs/database.md.
"""

from __future__ import annotations

import secrets

import duckdb

from collector.store.fields import MACHINE_FIELDS

__all__ = ["SCHEMA", "table_ddl", "table_names", "migrate", "SHARD_KEY", "new_shard_id"]

SCHEMA = """
CREATE TABLE IF NOT EXISTS cycles (
    customer_id VARCHAR NOT NULL,
    machine_id  VARCHAR NOT NULL,
    seq         BIGINT NOT NULL,
    kind        VARCHAR NOT NULL,
    started_at  TIMESTAMPTZ NOT NULL,
    ended_at    TIMESTAMPTZ NOT NULL,
    events      VARCHAR NOT NULL,
    distance    DOUBLE,
    load        DOUBLE,
    fuel        DOUBLE NOT NULL,
    edits       INTEGER NOT NULL DEFAULT 0,
    operator    VARCHAR,
    received_at TIMESTAMPTZ NOT NULL,
    load_sd     DOUBLE,               -- t, one standard deviation of load (NULL: not sent)
    PRIMARY KEY (machine_id, seq)
);
CREATE TABLE IF NOT EXISTS machines (
    machine_id  VARCHAR PRIMARY KEY,
    customer_id VARCHAR NOT NULL,
    model       VARCHAR,
    max_load    DOUBLE,
    software    VARCHAR,
    first_seen  TIMESTAMPTZ,
    last_seen   TIMESTAMPTZ,
    tz          VARCHAR,     -- IANA time zone of the machine's days, NULL for UTC
    oem_name    VARCHAR,     -- the maker (AEMP OEMName), set by the office, NULL: unknown
    serial_number VARCHAR,   -- the maker's serial number, set by the office, NULL: unknown
    pin         VARCHAR      -- product identification number (ISO 10261), NULL: unknown
);
CREATE TABLE IF NOT EXISTS rejected (
    received_at TIMESTAMPTZ NOT NULL,
    key         VARCHAR,
    reason      VARCHAR NOT NULL,
    payload     BLOB
);
CREATE TABLE IF NOT EXISTS rejected_counts (
    minute      TIMESTAMPTZ NOT NULL,   -- start of the UTC minute
    source      VARCHAR NOT NULL,       -- customer/machine of the key, or (invalid key)
    count       BIGINT NOT NULL,        -- every rejection, recorded in rejected or not
    PRIMARY KEY (source, minute)
);
CREATE TABLE IF NOT EXISTS operating (
    customer_id VARCHAR NOT NULL,
    machine_id  VARCHAR NOT NULL,
    source      VARCHAR NOT NULL,
    hour        TIMESTAMPTZ NOT NULL,
    logged_s    DOUBLE NOT NULL,
    engine_s    DOUBLE NOT NULL,
    fuel_l      DOUBLE NOT NULL,
    received_at TIMESTAMPTZ NOT NULL,
    PRIMARY KEY (machine_id, source, hour)
);
CREATE TABLE IF NOT EXISTS replayed_logs (
    machine_id  VARCHAR NOT NULL,
    log_key     VARCHAR NOT NULL,       -- the log's content hash
    start_time  DOUBLE NOT NULL,        -- Unix s of its t = 0, as first replayed
    received_at TIMESTAMPTZ NOT NULL,
    PRIMARY KEY (machine_id, log_key)
);
CREATE TABLE IF NOT EXISTS quarantine (
    received_at TIMESTAMPTZ NOT NULL,
    customer_id VARCHAR NOT NULL,
    machine_id  VARCHAR NOT NULL,
    seq         BIGINT NOT NULL,
    reason      VARCHAR NOT NULL,
    stored      VARCHAR,
    received    VARCHAR,
    payload     BLOB
);
CREATE TABLE IF NOT EXISTS collector_state (
    key   VARCHAR PRIMARY KEY,
    value BIGINT NOT NULL
);
CREATE TABLE IF NOT EXISTS tickets (
    customer_id VARCHAR NOT NULL,
    ticket_id   VARCHAR NOT NULL,
    weighed_at  TIMESTAMPTZ NOT NULL,
    net_t       DOUBLE NOT NULL,      -- t, as the weighbridge weighed it
    hauler      VARCHAR,
    machine_id  VARCHAR,              -- the loader, where the scale records it
    min_lag_s   DOUBLE NOT NULL,      -- the matching window of its import: the truck's
    max_lag_s   DOUBLE NOT NULL,      -- last bucket ended this long before weighed_at
    source      VARCHAR,              -- the file it came from
    imported_at TIMESTAMPTZ NOT NULL,
    PRIMARY KEY (customer_id, ticket_id)
);
CREATE TABLE IF NOT EXISTS presence (
    customer_id VARCHAR,
    machine_id  VARCHAR,
    online      BOOLEAN,
    seen_at     TIMESTAMPTZ
);
"""

#: collector_state key of this database's name in a lake shared by several collectors
#: (collector/publish/lake.py)
SHARD_KEY = "lake_shard"


def new_shard_id() -> int:
    """A fresh shard id (48 random bits)."""
    return secrets.randbits(48)


def table_names(con: duckdb.DuckDBPyConnection) -> set[str]:
    """The tables (and views) a connection sees."""
    return {r[0] for r in con.execute(
        "SELECT table_name FROM information_schema.tables").fetchall()}


def table_ddl() -> dict[str, str]:
    """Each table's CREATE statement, by table name."""
    out = {}
    for stmt in SCHEMA.split(";"):
        if stmt.strip():
            out[stmt.split()[5]] = stmt.strip()
    return out


def migrate(con: duckdb.DuckDBPyConnection) -> None:
    """Bring a file of an earlier release to this release's tables: what SCHEMA lacks
    is created, and the columns added since are added at the end, in SCHEMA's order."""
    con.execute(SCHEMA).fetchall()
    # a file from before time zones: the column at the end, as in SCHEMA
    con.execute("ALTER TABLE machines ADD COLUMN IF NOT EXISTS tz VARCHAR").fetchall()
    # a file from before the AEMP header fields: the same, in SCHEMA's order
    for col in MACHINE_FIELDS:
        con.execute(f"ALTER TABLE machines ADD COLUMN IF NOT EXISTS {col} VARCHAR").fetchall()
    # a file from before the load's uncertainty (schema 4): the column at the end
    con.execute("ALTER TABLE cycles ADD COLUMN IF NOT EXISTS load_sd DOUBLE").fetchall()
