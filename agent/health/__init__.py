"""Sensor health: findings that say when the signals cannot be trusted (docs/health.md).

Streams beside the identifier (agent/identifier.py feeds it every chunk) in bounded
memory: the log is judged in windows of ``[health] window`` s aligned on t, each window
reduced to a few numbers per signal (range, NaN count, readings out of bounds, jumps
faster than the sensor can move), and the rules run on the windows in time order. So
any chunking gives the same findings. ``update(chunk) -> list[Finding]`` returns the
findings raised by the chunk, ``flush()`` those of the last window; each finding is
logged once on stderr (logger ``agent.health``) when it is raised.

A signal is judged flat, or out of its range, only in windows of work: the engine
above idle (mean fuel rate above ``fuel_work`` and ``idle_factor`` x the lowest window
mean seen with the engine running) and at least ``work_signals`` of the
*other* signals moving, none of them under a finding, so a parked machine is never
"stuck" and one broken signal does not vouch for another.

The package: ``finding.py`` (the finding, the fault words, the signals judged and the
windows' reductions), ``rules.py`` (the rules, window by window), ``monitor.py`` (the
stream: chunks reduced to windows).
"""

from agent.health.finding import FAULTS, JUDGED, RESTS_ON, Finding
from agent.health.monitor import Health

__all__ = ["FAULTS", "Finding", "Health", "JUDGED", "RESTS_ON"]
