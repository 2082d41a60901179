"""``fleet-collector pki``: the fleet CA (init, issue, revoke, status)."""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from typing import Any

from collector.access import pki
from collector.cli.common import aligned
from shared.ids import ID_RULE

#: the longest validity a certificate is issued for (a hundred years)
DAYS_MAX = 36500


def _days(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of days, got {text!r}") \
            from None
    if not 1 <= n <= DAYS_MAX:
        raise argparse.ArgumentTypeError(f"must be 1 to {DAYS_MAX} days, got {n}")
    return n


def add_parser(sub: Any) -> None:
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
            px.add_argument("--days", type=_days, default=825,
                            help=f"validity in days, 1 to {DAYS_MAX} (default: 825)")
    ps = pks.add_parser("status", help="list the certificates and when they expire",
                        description="List the CA's, the collector's and every machine's "
                                    "certificate with its expiry. Exit status 1 if one is "
                                    "expired or expires within --warn-days (for a "
                                    "monitoring job), 0 otherwise.")
    ps.add_argument("--dir", required=True, metavar="PKI")
    ps.add_argument("--warn-days", type=int, default=30, metavar="DAYS",
                    help="warn about certificates expiring within DAYS (default: 30)")
    pk.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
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
    print("\n".join(aligned(head, rows)))
    if soon:
        print(f"{soon} certificate(s) expired or expiring within {args.warn_days} days",
              file=sys.stderr)
    return 1 if soon else 0
