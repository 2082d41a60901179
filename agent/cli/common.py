"""Shared CLI pieces: option groups, logging, progress on terminals, error handling."""

from __future__ import annotations

import sys
import time

from shared.errors import UsageError

__all__ = ["Progress", "check_number"]


def check_number(flag: str, value: float, lo: float, hi: float, above: bool = False) -> None:
    """A numeric option within lo..hi (above lo, with ``above``), else a UsageError naming
    it: NaN, inf and a zero where it means nothing are refused before any work."""
    ok = (lo < value if above else lo <= value) and value <= hi    # NaN fails
    if not ok:
        low = f"above {lo:g} and at most" if above else f"{lo:g} to"
        raise UsageError(f"{flag} must be {low} {hi:g}, got {value}")


class Progress:
    """A one-line progress display on stderr, shown only when stderr is a terminal."""

    def __init__(self, total: float, label: str, stream=None) -> None:
        self.total = max(total, 1e-9)
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0
        self._t0 = time.monotonic()

    def update(self, done: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and done < self.total:
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        bar = "#" * int(frac * 30)
        self.stream.write(f"\r{self.label} [{bar:<30}] {frac:6.1%} {now - self._t0:6.1f}s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\r" + " " * (len(self.label) + 50) + "\r")
            self.stream.flush()
