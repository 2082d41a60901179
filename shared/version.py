"""The software's version, in one place: both command lines' ``--version`` and the agent's
hello (``software``) read it. Keep it equal to pyproject.toml's ``version``."""

from __future__ import annotations

__all__ = ["DISTRIBUTION", "VERSION", "installed_version"]

#: the distribution both command lines come in
DISTRIBUTION = "wheel-loader-usage"
#: this source tree's version (pyproject.toml's)
VERSION = "0.1.0"


def installed_version() -> str:
    """The installed distribution's version; VERSION in a source tree never installed."""
    from importlib import metadata
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return VERSION
