"""The compiled front end: preprocessing and rules (1)-(6) in one C pass per sample.

Same interface and results as the reference pair ``Preprocessor`` + ``EventDetector``
(the tests compare them on simulated logs and random chunkings). ``available()`` is
False where the C extension could not be built; the identifier then uses the reference.
"""

from __future__ import annotations

import numpy as np

from agent.accel import core
from agent.events.detector import LETTER_ORDER, Event, release
from agent.events.preprocess import Kept
from shared.profile import IdentifierParams
from shared.signals import Samples

_c = core("agent.events._fastdetect")   # None: not built, or LOADER_PUREPYTHON

__all__ = ["FastFrontEnd", "available"]

_CODES = ("d", "a", "l", "u", "b", "f", "bf")
#: LETTER_ORDER of each code, for sorting events as Event.sort_key does
_RANK = np.array([LETTER_ORDER[c] for c in _CODES], dtype=np.int64)


def available() -> bool:
    return _c is not None


def _f64(a: np.ndarray) -> np.ndarray:
    if a.dtype == np.float64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64)


class FastFrontEnd:
    """``update(samples) -> (kept, events)``; ``flush() -> events``."""

    def __init__(self, params: IdentifierParams, metres_per_shaft_rad: float) -> None:
        if _c is None:
            raise RuntimeError("the compiled event detector is not available")
        self.params = params
        self.k = float(metres_per_shaft_rad)
        self.reset()

    def reset(self) -> None:
        p = self.params
        self._s = _c.new(np.array(
            [self.k, p.standstill_speed, p.dormant_time, p.still_window, p.still_lift_tol,
             p.still_tilt_tol, p.unload_tilt, p.unload_rearm, p.load_lift, p.load_tilt,
             p.load_window, p.weak_load_window, p.reversal_dip_speed,
             1.0 if p.load_forward_leg else 0.0, 1.0 if p.neutral_coasting else 0.0]))
        self._pending: list[Event] = []
        self._cap = 0

    def __getstate__(self):
        return {"params": self.params, "k": self.k, "state": _c.snapshot(self._s),
                "pending": self._pending}

    def __setstate__(self, st) -> None:
        self.params, self.k, self._pending = st["params"], st["k"], st["pending"]
        self._s = _c.restore(st["state"])
        self._cap = 0

    def _buffers(self, n: int) -> None:
        cap = max(n, 64)
        self._keep = np.empty(cap, dtype=np.uint8)
        self._evf = np.empty(4 * (8 * cap + 8))   # rows: t, dist, fuel, enter
        self._evi = np.empty(3 * (8 * cap + 8), dtype=np.int8)
        self._cap = cap

    def update(self, s: Samples) -> tuple[Kept, list[Event]]:
        n = len(s)
        if n > self._cap or not self._cap:   # (none yet: a first chunk may be empty)
            self._buffers(n)
        cap = max(n, 1)
        # fresh each call, as the kept arrays are views of them; the C core writes the
        # cleaned t, lift, pls only where they differ from the input (dropped samples,
        # held gaps), so a clean log is passed through without a copy
        out = np.empty(3 * cap)
        steady = np.empty(cap, dtype=bool)
        t, lift, pls = _f64(s.t), _f64(s.lift_angle), _f64(s.ls_pressure)
        m, ne, wm_l, wm_d, copied, fuel = _c.update(
            self._s, t, _f64(s.shaft_speed), _f64(s.direction), lift, _f64(s.tilt_angle), pls,
            _f64(s.fuel_rate), self._keep, out, steady.view(np.uint8), self._evf, self._evi)
        presorted = True
        if ne:
            ecap = self._evf.shape[0] // 4
            t_, code, opt = self._evf[:ne], self._evi[:ne], self._evi[ecap:ecap + ne]
            # in Event.sort_key order (lexsort is stable, as list.sort)
            order = np.lexsort((_RANK[code] + 10 * opt, t_))
            t_ = t_[order].tolist()
            d = self._evf[ecap:ecap + ne][order].tolist()
            f = self._evf[2 * ecap:2 * ecap + ne][order].tolist()
            code = code[order].tolist()
            opt = opt[order].tolist()
            sg = self._evi[2 * ecap:2 * ecap + ne][order].tolist()
            en = self._evf[3 * ecap:3 * ecap + ne][order].tolist()
            new = [Event(t_[i], _CODES[code[i]], opt[i] != 0, d[i], f[i], sg[i], en[i])
                   for i in range(ne)]
            presorted = not self._pending
            self._pending += new
        if copied:
            o = out.reshape(3, cap)
            t, lift, pls = o[0, :m], o[1, :m], o[2, :m]
        kept = Kept(t, lift, pls, steady[:m], fuel if m else float("nan"))
        return kept, self._release(wm_l, wm_d, presorted)

    def flush(self) -> list[Event]:
        r = _c.flush(self._s)
        if r is not None:
            self._pending.append(Event(r[0], "a", False, r[1], r[2]))
        return self._release(np.inf, np.inf)

    def _release(self, wm_l: float, wm_d: float, presorted: bool = False) -> list[Event]:
        out, self._pending = release(self._pending, wm_l, wm_d, presorted)
        return out
