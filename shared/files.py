"""Writing outputs without following symbolic links someone else planted.

A directory an output goes into (a report's, a lake's, a spool's) may be writable by
others: a symbolic link planted at a name the program writes would have it write
wherever the link points (over a user's file, into another tree). So:

- a file is replaced whole: written to a new file of a random name beside it (created
  exclusively and without following a link, so never a planted one), flushed, then
  renamed over the name (a rename replaces a link at the name itself, never what it
  points to): ``replace_file``;
- a file opened where it is (a lock, a log to append to) is opened with O_NOFOLLOW:
  ``open_nofollow``;
- a directory an output goes through, below the one the user named, must not be a
  link: ``check_no_links``.

The directory the user names is theirs to make a link; only what lies below it is
checked. Failures are OSError/UsageError with the path, which the command lines print
as one ``error:`` line.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from shared.errors import UsageError

__all__ = ["replace_file", "open_nofollow", "check_no_links", "check_not_link"]


def replace_file(path: str | Path, data: bytes, fsync: bool = True) -> None:
    """Replace ``path`` whole with ``data`` (a reader sees the old or the new file, never
    half); a symbolic link at ``path`` is replaced, not followed. The new file's mode is
    0666 less the umask, as a file simply created there would have."""
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:
            continue
    else:
        raise OSError(f"{path.parent}: cannot create a temporary file beside {path.name}")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def open_nofollow(path: str | Path, flags: int, mode: int = 0o666) -> int:
    """os.open without following a symbolic link at ``path`` (one there: UsageError)."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW, mode)
    except OSError as e:
        if Path(path).is_symlink():
            raise UsageError(f"{path}: a symbolic link; refusing to write through it "
                             "(remove it)") from None
        raise e


def check_not_link(path: str | Path) -> None:
    """UsageError if ``path`` is a symbolic link."""
    if Path(path).is_symlink():
        raise UsageError(f"{path}: a symbolic link; refusing to write through it "
                         "(remove it)")


def check_no_links(root: str | Path, path: str | Path) -> None:
    """UsageError if ``path``, or any directory between ``root`` and it, is a symbolic
    link (``root`` itself, the user's choice, is not checked)."""
    root, path = Path(root), Path(path)
    q = root
    for part in path.relative_to(root).parts:
        q = q / part
        check_not_link(q)
