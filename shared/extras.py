"""Optional dependencies (pyproject extras), imported when a feature needs them."""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

from shared.errors import LogFormatError, UsageError

__all__ = ["need", "existing_log"]


def need(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module`` or say which extra to install for ``what``."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise UsageError(f"{what} need the [{extra}] extra: "
                         f"pip install 'wheel-loader-usage[{extra}]'") from None


def existing_log(path: str | Path) -> Path:
    p = Path(path)
    if not p.is_file():
        raise LogFormatError(f"{p}: no such log file")
    return p
