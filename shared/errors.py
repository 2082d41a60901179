"""Exception tree of the project.

    UsageError (ValueError)          bad input that a user can fix
    ├── LogFormatError               a sensor log breaks docs/log-format.md
    ├── ProfileError                 a machine profile breaks docs/machine-profile.md
    └── PatternError                 a cycle pattern file is malformed
    WireError (ValueError)           a message that cannot be decoded or fails validation

Every message says what was expected, what was found and where
(file, column, row / key), so the CLI can print it as ``error: ...``.
"""

from __future__ import annotations

__all__ = ["UsageError", "LogFormatError", "ProfileError", "PatternError", "WireError"]


class UsageError(ValueError):
    """Input a user can fix; the CLI prints it without a traceback."""


class LogFormatError(UsageError):
    """A sensor log that breaks the log contract."""


class ProfileError(UsageError):
    """A machine profile that breaks the profile contract."""


class PatternError(UsageError):
    """A cycle pattern file that cannot be compiled."""


class WireError(ValueError):
    """A message that cannot be decoded or fails validation; says what and where."""
