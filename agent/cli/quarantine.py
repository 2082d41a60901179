"""``loader-agent quarantine --spool DIR [--release]``: list the summaries a spool
holds in quarantine, and put back those that would now pass, to be sent again."""

from __future__ import annotations

import argparse
import time
from datetime import UTC, datetime

import msgspec

from agent.delivery.spool import Spool
from agent.delivery.uplink import unreadable
from shared import wire

HELP = "list a spool's quarantined summaries; --release puts back those that now pass"
DESCRIPTION = """\
A summary the collector refused (implausible: a start more than a day ahead, a number
past its ceiling), one whose number holds another cycle there, and one that cannot be
read back leave the outbox for the spool's quarantine with their reason. This lists
them, oldest first: seq, when it was quarantined, whether it would pass now, and why
it was quarantined.

Once the cause is fixed (the time has come, the collector was mended or upgraded),
--release checks each again by the collector's rules at this moment and puts those
that pass back in the outbox, unsent, in one transaction; the next `replay` or `run`
with this spool sends them. A release done twice sends each summary once, and the
collector adds nothing for a cycle it holds. Those that still fail stay, each with its
reason; a summary refused again comes back to the quarantine.

exit status: 0; 2 no spool in DIR.
"""


def add_parser(sub) -> None:
    p = sub.add_parser("quarantine", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--spool", required=True, metavar="DIR", help="the spool directory")
    p.add_argument("--release", action="store_true",
                   help="put the summaries that now pass back in the outbox, to be sent")
    p.set_defaults(run=run)


_summary = msgspec.msgpack.Decoder(wire.CycleSummary)


def verdict(seq: int, payload: bytes | None, now: float) -> str | None:
    """Why a quarantined summary would still be refused now, or None."""
    if payload is None:
        return "no summary kept"
    why = unreadable(seq, payload)
    if why is not None:
        return why
    return wire.check_summary(_summary.decode(payload), now)


def run(args: argparse.Namespace) -> int:
    spool = Spool.existing(args.spool)
    try:
        now = time.time()
        rows = spool.quarantine_rows()
        judged = [(rid, seq, verdict(seq, payload, now), why, at)
                  for rid, seq, payload, why, at in rows]
        if not args.release:
            print("seq\tquarantined_at\tnow\treason")
            for _, seq, still, why, at in judged:
                when = datetime.fromtimestamp(at, UTC).isoformat(timespec="seconds")
                print(f"{seq}\t{when}\t{'passes' if still is None else still}\t{why}")
            n_ok = sum(1 for r in judged if r[2] is None)
            print(f"{len(rows)} quarantined in {spool.dir}; {n_ok} would pass now "
                  "(--release puts them back)")
            return 0
        ok = [rid for rid, _, still, _, _ in judged if still is None]
        kept = spool.release(ok)
        stay = [(seq, still) for _, seq, still, _, _ in judged if still is not None] + kept
        released = len(ok) - len(kept)
        shown = "; ".join(f"seq {q}: {why}" for q, why in stay[:5])
        more = f" (and {len(stay) - 5} more)" if len(stay) > 5 else ""
        print(f"released {released} summaries to the outbox of {spool.dir} (the next "
              f"replay or run sends them); {len(stay)} stay" + (f": {shown}{more}"
                                                               if stay else ""))
        return 0
    finally:
        spool.close()
