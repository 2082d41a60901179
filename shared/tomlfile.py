"""Reading a TOML file that the package also ships a default of, with clear errors."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["read_toml", "parse_toml"]


def read_toml(path: str | Path | None, package: str, default: str, what: str,
              error: type[Exception]) -> tuple[dict[str, Any], str]:
    """(data, source) from ``path``, or the packaged ``package/default`` when None.
    Unreadable or invalid files raise ``error`` naming the file and the problem."""
    if path is None:
        text = resources.files(package).joinpath(default).read_text("utf-8")
        source = f"{default} (built in)"
    else:
        try:
            text = Path(path).read_text("utf-8")
        except OSError as e:
            raise error(f"{path}: cannot read {what}: {e.strerror}") from None
        except UnicodeDecodeError as e:
            raise error(f"{path}: cannot read {what}: not UTF-8 text ({e.reason} at byte "
                        f"{e.start})") from None
        source = str(path)
    return parse_toml(text, source, error), source


def parse_toml(text: str, source: str, error: type[Exception]) -> dict[str, Any]:
    """``text`` as TOML; invalid or too deeply nested (tomllib recurses per level and
    raises RecursionError) raises ``error`` naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{source}: not valid TOML: {e}") from None
    except RecursionError:
        raise error(f"{source}: not valid TOML: arrays or tables nested too deeply") from None
