"""The compiled front end: preprocessing and rules (1)-(6) in one C pass per sample.

Same interface and results as the reference pair ``Preprocessor`` + ``EventDetector``
(the tests compare them on simulated logs and random chunkings). ``available()`` is
False where the C core could not be built; the identifier then uses the reference.
"""

from __future__ import annotations

import ctypes
import importlib.util

import numpy as np

from agent.events.detector import Event
from agent.events.preprocess import Clean
from shared.profile import IdentifierParams
from shared.signals import Samples

__all__ = ["FastFrontEnd", "available"]

_CODES = ("d", "a", "l", "u", "b", "f", "bf")
_P = ctypes.c_void_p
_lib = None


def _load():
    global _lib
    if _lib is not None:
        return _lib
    spec = importlib.util.find_spec("agent.events._fastdetect")
    if spec is None or not spec.origin:
        _lib = False
        return _lib
    lib = ctypes.CDLL(spec.origin)
    lib.wl_new.restype = _P
    lib.wl_new.argtypes = [_P]
    lib.wl_free.argtypes = [_P]
    lib.wl_update.restype = ctypes.c_int64
    lib.wl_update.argtypes = [_P, ctypes.c_int64] + [_P] * 7 + [_P] * 10 + [_P] * 6 + [
        ctypes.c_int64, _P, _P]
    lib.wl_flush.restype = ctypes.c_int
    lib.wl_flush.argtypes = [_P, _P, _P, _P]
    lib.wl_snapshot_size.restype = ctypes.c_int64
    lib.wl_snapshot_size.argtypes = [_P]
    lib.wl_snapshot.argtypes = [_P, _P]
    lib.wl_restore.restype = _P
    lib.wl_restore.argtypes = [_P]
    _lib = lib
    return lib


def available() -> bool:
    return bool(_load())


def _ptr(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def _f64(a: np.ndarray) -> np.ndarray:
    return a if a.dtype == np.float64 and a.flags.c_contiguous else np.ascontiguousarray(
        a, dtype=np.float64)


class FastFrontEnd:
    """``update(samples) -> (clean, steady, events)``; ``flush() -> events``."""

    def __init__(self, params: IdentifierParams, metres_per_shaft_rad: float) -> None:
        self.params = params
        self.k = float(metres_per_shaft_rad)
        self._lib = _load()
        if not self._lib:
            raise RuntimeError("the compiled event detector is not available")
        self._new()

    def _new(self) -> None:
        p = self.params
        arr = np.array([self.k, p.standstill_speed, p.dormant_time, p.still_window,
                        p.still_lift_tol, p.still_tilt_tol, p.unload_tilt, p.unload_rearm,
                        p.load_lift, p.load_tilt, p.load_window, p.weak_load_window,
                        p.reversal_dip_speed, 1.0 if p.load_forward_leg else 0.0])
        self._s = self._lib.wl_new(_ptr(arr))
        if not self._s:
            raise MemoryError("cannot allocate the event detector state")
        self._pending: list[Event] = []
        self._cap = 0
        self._scalars = np.zeros(4)
        self._nev = np.zeros(1, dtype=np.int64)

    def reset(self) -> None:
        self._lib.wl_free(self._s)
        self._new()

    def __del__(self) -> None:
        if getattr(self, "_s", None) and self._lib:
            self._lib.wl_free(self._s)
            self._s = None

    def __getstate__(self):
        size = self._lib.wl_snapshot_size(self._s)
        buf = ctypes.create_string_buffer(size)
        self._lib.wl_snapshot(self._s, buf)
        return {"params": self.params, "k": self.k, "state": buf.raw,
                "pending": self._pending}

    def __setstate__(self, st) -> None:
        self.params, self.k = st["params"], st["k"]
        self._lib = _load()
        self._s = self._lib.wl_restore(ctypes.create_string_buffer(st["state"]))
        self._pending = st["pending"]
        self._cap = 0
        self._scalars = np.zeros(4)
        self._nev = np.zeros(1, dtype=np.int64)

    def _buffers(self, n: int) -> None:
        if n <= self._cap:
            return
        cap = max(n, 256)
        self._keep = np.empty(cap, dtype=np.uint8)
        self._out = [np.empty(cap) for _ in range(8)]
        self._steady = np.empty(cap, dtype=np.uint8)
        ecap = 8 * cap + 8
        self._ev = (np.empty(ecap), np.empty(ecap, dtype=np.int8), np.empty(ecap, dtype=np.uint8),
                    np.empty(ecap), np.empty(ecap), np.empty(ecap, dtype=np.int8))
        self._ptrs = ([_ptr(self._keep)] + [_ptr(a) for a in self._out] + [_ptr(self._steady)]
                      + [_ptr(a) for a in self._ev])
        self._ecap = ecap
        self._cap = cap

    def update(self, s: Samples) -> tuple[Clean, np.ndarray, list[Event]]:
        n = len(s)
        self._buffers(n)
        cols = [_f64(s.t), _f64(s.shaft_speed), _f64(s.direction), _f64(s.lift_angle),
                _f64(s.tilt_angle), _f64(s.ls_pressure), _f64(s.fuel_rate)]
        pk = self._ptrs
        m = self._lib.wl_update(self._s, n, *[_ptr(c) for c in cols], *pk[:10], *pk[10:16],
                                self._ecap, _ptr(self._nev), _ptr(self._scalars))
        if m < 0:
            raise MemoryError("event detector history could not grow")
        ne = int(self._nev[0])
        if ne:
            t, code, opt, d, f, sg = (a[:ne].tolist() for a in self._ev)
            self._pending += [Event(t[i], _CODES[code[i]], bool(opt[i]), d[i], f[i], sg[i])
                              for i in range(ne)]
        o = self._out
        op = s.operator
        if op is not None and m != n:
            op = op[self._keep[:n].view(bool)]
        clean = Clean(t=o[0][:m].copy(), v=o[1][:m].copy(), direction=o[2][:m].copy(),
                      lift=o[3][:m].copy(), tilt=o[4][:m].copy(), pls=o[5][:m].copy(),
                      dist=o[6][:m].copy(), fuel=o[7][:m].copy(), operator=op)
        steady = self._steady[:m].view(bool).copy()
        return clean, steady, self._release(float(self._scalars[0]))

    def flush(self) -> list[Event]:
        sc = self._scalars
        if self._lib.wl_flush(self._s, _ptr(sc[0:]), _ptr(sc[1:]), _ptr(sc[2:])):
            self._pending.append(Event(float(sc[0]), "a", False, float(sc[1]), float(sc[2])))
        return self._release(np.inf)

    def _release(self, wm: float) -> list[Event]:
        if not self._pending:
            return []
        self._pending.sort(key=Event.sort_key)
        i = 0
        while i < len(self._pending) and self._pending[i].t < wm:
            i += 1
        out, self._pending = self._pending[:i], self._pending[i:]
        return out
