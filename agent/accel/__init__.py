"""Where the compiled cores plug in: loading them, the switch, what crosses the seam.

Three stages have a compiled twin (C, built in place by ``pip install -e .``) of their
Python/numpy reference, with the same results (the tests compare them):

=========  ==========================  ==========================================
core       compiled module (source)    reference
=========  ==========================  ==========================================
detector   agent.events._fastdetect    agent/events/preprocess.py + detector.py
           (agent/events/fastdetect.c, binding fastdetect_module.c; used by
           agent/events/fast.py)
matcher    agent.cycles._fastmatch     agent/cycles/matcher.py ``PyThreads``
           (agent/cycles/fastmatch.c, binding fastmatch_module.c; used by
           matcher.CThreads)
load       agent.estimates._fastload   agent/estimates/load.py (numpy code)
           (agent/estimates/fastload.c)
=========  ==========================  ==========================================

- ``core(name)`` imports a compiled module once, or returns None where the reference
  is to be used; ``available(name)`` says which;
- ``LOADER_PUREPYTHON=1`` in the environment (read at import) makes every stage use
  its reference, the load estimator's filter and window choice included (as
  ``MSGPACK_PUREPYTHON`` does for msgpack), so both paths can be run by the tests;
- a core that was not built (no C compiler at install time) falls back to its
  reference, and the process says so once, on stderr, instead of silently running
  slower (the install says so too: setup.py);
- agent/accel/seam.py defines the event codes and the parameter structs both sides
  use; agent/accel/seam.h is generated from it; the ``.pyi`` stubs beside each compiled
  module type the calls into C.

``python -m agent.accel`` prints which cores are in use.
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType

__all__ = ["CORES", "PURE_PYTHON", "available", "core", "missing"]

#: Every stage on its Python/numpy reference (environment variable LOADER_PUREPYTHON set
#: to anything but "", "0", "false" or "no").
PURE_PYTHON = os.environ.get("LOADER_PUREPYTHON", "").strip().lower() not in (
    "", "0", "false", "no")

#: The compiled cores by short name.
CORES = {"detector": "agent.events._fastdetect", "matcher": "agent.cycles._fastmatch",
         "load": "agent.estimates._fastload"}

_missing: list[str] = []
_told = False


def core(name: str) -> ModuleType | None:
    """The compiled module ``name`` (a short name of CORES, or the module's, e.g.
    "agent.events._fastdetect"), or None: with LOADER_PUREPYTHON set, or where it was not
    built (said once on stderr)."""
    global _told
    name = CORES.get(name, name)
    if PURE_PYTHON:
        return None
    try:
        return importlib.import_module(name)
    except ImportError:
        _missing.append(name)
        if not _told:
            _told = True
            sys.stderr.write(
                f"loader-agent: the compiled core {name} is not built (no C compiler at "
                "install?); using the Python references: the same results, slower. "
                "Set LOADER_PUREPYTHON=1 to choose them on purpose.\n")
        return None


def available(name: str) -> bool:
    """Whether the stages use the compiled core ``name`` (as core: short or module name)."""
    return core(name) is not None


def missing() -> list[str]:
    """The compiled cores that were looked for and not found (not counting
    LOADER_PUREPYTHON)."""
    return list(_missing)
