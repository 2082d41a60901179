"""Customer and machine ids: one grammar, checked wherever an id comes in.

An id is 1 to 64 characters of ASCII letters, digits, ``.``, ``_`` and ``-``, and
begins with a letter or a digit (so never ``.``, ``..`` or a hidden file name). Ids
are case-sensitive. They name key chunks (fleet/<customer>/<machine>/...), files of
the PKI (machines/<customer>/<machine>.pem) and export partitions, so nothing else
is allowed: no path separators, no wildcards, no control or direction characters.
One customer id is reserved: ``collector``, whose key chunk fleet/collector/... holds
the collectors' own faces (SQL, admin): a machine of that customer would be let onto them.
"""

from __future__ import annotations

import re

from shared.errors import UsageError

__all__ = ["ID_MAX", "ID_RULE", "RESERVED_CUSTOMERS", "check_id", "id_problem", "is_id"]

ID_MAX = 64
ID_RULE = (f"1-{ID_MAX} ASCII letters, digits, '.', '_' or '-', beginning with a letter "
           "or digit")
#: customer ids taken by the key space itself
RESERVED_CUSTOMERS = frozenset({"collector"})
_ID = re.compile(rf"[A-Za-z0-9][A-Za-z0-9._-]{{0,{ID_MAX - 1}}}")


def is_id(value: object) -> bool:
    return isinstance(value, str) and _ID.fullmatch(value) is not None


def _shown(value: object) -> str:
    """The value for an error line: ASCII only (escapes for the rest), cut short."""
    text = ascii(value)
    if len(text) > 40:
        n = len(value) if isinstance(value, str) else "?"
        text = f"{text[:32]}...' ({n} characters)"
    return text


def id_problem(value: object, what: str = "id") -> str | None:
    """Why ``value`` is not an id (a one-line reason naming it and the rule), or None.
    A ``what`` naming a customer also refuses the reserved customer ids."""
    if is_id(value):
        if "customer" in what and value in RESERVED_CUSTOMERS:
            return (f"{what} {value!r} is reserved (fleet/{value}/... are the collectors' "
                    "own keys)")
        return None
    return f"{what} {_shown(value)} is not an id ({ID_RULE})"


def check_id(value: object, what: str = "id") -> str:
    """``value`` if it is an id; UsageError naming it and the rule otherwise."""
    why = id_problem(value, what)
    if why is not None:
        raise UsageError(why)
    return value  # type: ignore[return-value]
