"""The recent samples of a few columns, kept for a time span, in blocks.

Both on-board histories use it: the load estimator's (t, lift, pls, idle) and the raw
signal ring of ``fetch-cycle``. A live source gives chunks of a sample or a few, and a
chunk kept as its own arrays costs about a kilobyte of headers a sample, so small
chunks are copied into blocks of at least ``block`` samples; large chunks (a block of
a whole log) are kept as they are, without a copy. Memory is then the samples in the
span plus a few blocks, whatever the chunking.
"""

from __future__ import annotations

import bisect

import numpy as np

__all__ = ["History"]


class History:
    """``append(chunk)``, ``drop_before(t)``, ``columns(t0, t1, names)``.

    ``chunk`` maps each column name to an array of one length; column "t" holds the
    sample times, ascending across chunks."""

    def __init__(self, dtypes: dict[str, type], block: int = 1024) -> None:
        if "t" not in dtypes:
            raise ValueError("a history needs a 't' column")
        self.dtypes = dict(dtypes)
        self.block = int(block)
        self._blocks: list[dict[str, np.ndarray]] = []
        self._fill: list[int] = []      # samples held in each block
        self._starts: list[float] = []  # time of each block's first sample
        self._open = False              # the last block was allocated here and has room

    def __len__(self) -> int:
        return sum(self._fill)

    def first_t(self) -> float | None:
        return self._starts[0] if self._starts else None

    def append(self, chunk: dict[str, np.ndarray]) -> None:
        n = int(chunk["t"].shape[0])
        if not n:
            return
        if n >= self.block:
            self._open = False
            self._blocks.append({c: np.asarray(chunk[c]) for c in self.dtypes})
            self._fill.append(n)
            self._starts.append(float(chunk["t"][0]))
            return
        if not self._open or self._fill[-1] + n > self._blocks[-1]["t"].shape[0]:
            self._blocks.append({c: np.empty(self.block, dtype=d) for c, d in self.dtypes.items()})
            self._fill.append(0)
            self._starts.append(float(chunk["t"][0]))
            self._open = True
        blk, k = self._blocks[-1], self._fill[-1]
        for c in self.dtypes:
            blk[c][k:k + n] = chunk[c]
        self._fill[-1] = k + n

    def drop_before(self, t: float) -> None:
        """Forget the blocks whose samples are all earlier than ``t``."""
        k = 0
        while k < len(self._blocks) and self._blocks[k]["t"][self._fill[k] - 1] < t:
            k += 1
        if k:
            if k == len(self._blocks):
                self._open = False
            del self._blocks[:k], self._fill[:k], self._starts[:k]

    def columns(self, t0: float, t1: float, names: tuple[str, ...]) -> tuple[np.ndarray, ...]:
        """The named columns of the samples with t0 <= t <= t1: views where they lie in
        one block, else joined."""
        first = max(bisect.bisect_right(self._starts, t0) - 1, 0)
        last = bisect.bisect_right(self._starts, t1)
        parts = []
        for blk, m in zip(self._blocks[first:last], self._fill[first:last], strict=True):
            t = blk["t"]
            a = 0 if t[0] >= t0 else int(np.searchsorted(t[:m], t0, "left"))
            b = m if t[m - 1] <= t1 else int(np.searchsorted(t[:m], t1, "right"))
            if b > a:
                parts.append((blk, a, b))
        if len(parts) == 1:
            blk, a, b = parts[0]
            return tuple(blk[c][a:b] for c in names)
        if not parts:
            return tuple(np.empty(0, dtype=self.dtypes[c]) for c in names)
        return tuple(np.concatenate([blk[c][a:b] for blk, a, b in parts]) for c in names)
