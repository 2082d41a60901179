"""How far sequence numbers may go, so that no claim ends a machine's numbering
(docs/wire.md#sequence-numbers).

A summary may be numbered at most SEQ_JUMP past the higher of its machine's highest
number and the number of an epoch-time log starting a day ahead (such a log numbers
from its start in tenths of a second): an honest spool is never further ahead than the
cycles and the one log's samples it numbered before the collector heard of them, and
one forged summary moves the machine's highest number by at most this. An agent
numbers after a collector's highest number only up to SEQ_SYNC_MAX, so half the range
(2^52 numbers) stays in reserve whatever a collector claims.
"""

from __future__ import annotations

import math

from shared.wire import SEQ_MAX

__all__ = ["SEQ_JUMP", "SEQ_SYNC_MAX", "seq_ceiling", "PAST_CEILING"]

SEQ_JUMP = 2**32
SEQ_SYNC_MAX = 2**52 - 1
#: the words of the collector's refusal of a summary past the ceiling (an agent that
#: releases it from quarantine gives it a new number)
PAST_CEILING = "the most this machine may number now"


def seq_ceiling(held: int, now: float) -> int:
    """The highest number a summary of a machine whose highest number is ``held`` (-1:
    none) may have at ``now`` (Unix s): SEQ_JUMP past the higher of ``held`` and the
    number an epoch-time log starting a day ahead gets, never past SEQ_MAX."""
    epoch = int(math.floor((now + 86400.0) * 10))
    return min(max(held, epoch) + SEQ_JUMP, SEQ_MAX)
