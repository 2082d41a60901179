"""``loader-agent quarantine --spool DIR [--release]``: list the summaries a spool
holds in quarantine, and put back those that would now pass, to be sent again."""

from __future__ import annotations

import argparse
import time
from datetime import UTC, datetime

import msgspec

from agent.delivery.quarantine import CONFLICT, unreadable
from agent.delivery.spool import Spool
from shared import seqnum, wire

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
#: the verdict on a summary that passes under a new number
RENUMBER = "passes under a new number"


def verdict(seq: int, payload: bytes | None, reason: str, now: float) -> str | None:
    """Why a quarantined summary would still be refused now; None when it passes as it
    is, RENUMBER when its number was the trouble (a number holding another cycle at the
    collector, one past the collector's ceiling or the sequence bound) and it passes
    under another."""
    if payload is None:
        return "no summary kept"
    why = unreadable(seq, payload)
    if why is not None:
        return why
    c = _summary.decode(payload)
    why = wire.check_summary(c, now)
    renumbered = wire.check_summary(msgspec.structs.replace(c, seq=0), now)
    by_number = CONFLICT in reason or seqnum.PAST_CEILING in reason or (
        why is not None and renumbered is None)
    return (RENUMBER if renumbered is None else renumbered) if by_number else why


def run(args: argparse.Namespace) -> int:
    spool = Spool.existing(args.spool)
    try:
        now = time.time()
        rows = spool.quarantine_rows()
        judged = [(rid, seq, verdict(seq, payload, why, now), why, at)
                  for rid, seq, payload, why, at in rows]
        if not args.release:
            print("seq\tquarantined_at\tnow\treason")
            for _, seq, still, why, at in judged:
                when = datetime.fromtimestamp(at, UTC).isoformat(timespec="seconds")
                print(f"{seq}\t{when}\t{'passes' if still is None else still}\t{why}")
            n_ok = sum(1 for r in judged if r[2] in (None, RENUMBER))
            print(f"{len(rows)} quarantined in {spool.dir}; {n_ok} would pass now "
                  "(--release puts them back)")
            return 0
        ok = [(rid, still == RENUMBER) for rid, _, still, _, _ in judged
              if still in (None, RENUMBER)]
        spool.release(ok)
        stay = [(seq, still) for _, seq, still, _, _ in judged
                if still not in (None, RENUMBER)]
        released = len(ok)
        shown = "; ".join(f"seq {q}: {why}" for q, why in stay[:5])
        more = f" (and {len(stay) - 5} more)" if len(stay) > 5 else ""
        print(f"released {released} summaries from {spool.dir} (the next replay or run "
              f"sends them; {spool.released_count()} get a new number after the "
              f"collector's highest first); {len(stay)} stay"
              + (f": {shown}{more}" if stay else ""))
        return 0
    finally:
        spool.close()
