"""Stub of the compiled event detector (agent/events/fastdetect.c), used by fast.py."""

import numpy as np
from typing_extensions import CapsuleType

#: the seam as compiled in (agent/accel/seam.h): event letters by code, struct fields
SEAM_EVENTS: tuple[str, ...]
DETECTOR_PARAMS: tuple[str, ...]
LIFT_GATES: tuple[str, ...]
LOAD_WINDOW: tuple[str, ...]

def new(params: np.ndarray, /) -> CapsuleType:
    """A detector state; ``params`` is seam.pack(DetectorParams)."""

def update(state: CapsuleType, t: np.ndarray, shaft: np.ndarray, direction: np.ndarray,
           lift: np.ndarray, tilt: np.ndarray, pls: np.ndarray, fuel_rate: np.ndarray,
           keep: np.ndarray, out: np.ndarray, steady: np.ndarray, ev_f: np.ndarray,
           ev_i: np.ndarray, /) -> tuple[int, int, float, float, int, float]:
    """(kept, n_events, wm_l, wm_d, copied, fuel) of one chunk (fastdetect.c says more)."""

def flush(state: CapsuleType, /) -> tuple[float, float, float] | None:
    """(t, dist, fuel) of the a closing a stream that ends dormant, or None."""

def snapshot(state: CapsuleType, /) -> bytes: ...
def restore(snapshot: bytes, /) -> CapsuleType: ...
