"""One seam for the compiled cores: the event detector, the matcher's thread set and the
load estimator.

Each core is the compiled twin of a Python/numpy reference that gives the same results.
``core(name)`` imports the compiled module once, or returns None where the reference
is to be used:

- ``LOADER_PUREPYTHON=1`` in the environment (read at import) makes every stage use
  its reference, the load estimator's filter and window choice included (as
  ``MSGPACK_PUREPYTHON`` does for msgpack), so both paths can be run by the tests;
- a core that was not built (no C compiler at install time) falls back to its
  reference, and the process says so once, on stderr, instead of silently running
  slower.
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType

__all__ = ["PURE_PYTHON", "core", "missing"]

#: Every stage on its Python/numpy reference (environment variable LOADER_PUREPYTHON set
#: to anything but "", "0", "false" or "no").
PURE_PYTHON = os.environ.get("LOADER_PUREPYTHON", "").strip().lower() not in (
    "", "0", "false", "no")

_missing: list[str] = []
_told = False


def core(name: str) -> ModuleType | None:
    """The compiled module ``name`` (e.g. "agent.events._fastdetect"), or None: with
    LOADER_PUREPYTHON set, or where it was not built (said once on stderr)."""
    global _told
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


def missing() -> list[str]:
    """The compiled cores that were looked for and not found (not counting
    LOADER_PUREPYTHON)."""
    return list(_missing)
