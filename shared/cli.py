"""What both command lines share: running a subcommand with meaningful exit codes.

0 success; 2 bad input (a one-line ``error: ...``); 3 internal error (logged with its
trace); 130 interrupted. ``--debug`` shows tracebacks instead.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from shared.errors import UsageError

__all__ = ["run_command", "setup_logging", "add_version"]

DISTRIBUTION = "wheel-loader-usage"


def add_version(p: argparse.ArgumentParser) -> None:
    """``--version``: the tool's name and the installed package's version."""
    from importlib import metadata
    try:
        v = metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:      # a source tree that was never installed
        from agent import __version__ as v
    p.add_argument("--version", action="version", version=f"{p.prog} {v}")


def setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def run_command(args: argparse.Namespace, user_errors: tuple[type[BaseException], ...] = (),
                logger: str = "main") -> int:
    setup_logging(args.log_level)
    try:
        return int(args.run(args) or 0)
    except BrokenPipeError:
        # the reader went away (| head): stop quietly, and keep Python's exit flush quiet too
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (UsageError, ValueError, OSError, *user_errors) as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception:  # an unexpected fault: say so, keep the trace for --debug
        if args.debug:
            raise
        logging.getLogger(logger).exception("internal error")
        return 3
