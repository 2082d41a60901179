"""What both command lines share: running a subcommand with meaningful exit codes.

0 success; 2 bad input (a one-line ``error: ...``); 3 internal error (logged with its
trace); 130 interrupted. ``--debug`` shows tracebacks instead.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import traceback
from collections.abc import Iterator, Sequence

from shared.errors import UsageError
from shared.version import installed_version

__all__ = ["run_command", "setup_logging", "add_version", "add_diagnostics", "parse",
           "command_line"]

LEVELS = ["DEBUG", "INFO", "WARNING", "ERROR"]



class _Version(argparse.Action):
    """``--version``, the installed version looked up only when asked (reading the
    package metadata costs a run 30 ms)."""

    def __init__(self, option_strings: list[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=default,
                         help=help or "show program's version number and exit")

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        sys.stdout.write(f"{parser.prog} {installed_version()}\n")
        parser.exit()


def add_version(p: argparse.ArgumentParser) -> None:
    """``--version``: the tool's name and the installed package's version."""
    p.add_argument("--version", action=_Version)


def _subparsers(p: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """Every subcommand's parser below ``p``, at any depth (``pki init``...)."""
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sp in dict.fromkeys(action.choices.values()):
                yield sp
                yield from _subparsers(sp)


def add_diagnostics(p: argparse.ArgumentParser) -> None:
    """``--log-level`` and ``--debug`` before the subcommand and after it, at every
    depth. A subcommand's default level is its ``log_default`` (set_defaults), else
    WARNING."""
    g = p.add_argument_group("diagnostics (also after the subcommand)")
    g.add_argument("--log-level", choices=LEVELS, default=None,
                   help="what to log on stderr (default: WARNING; INFO for services)")
    g.add_argument("--debug", action="store_true", default=False,
                   help="show tracebacks on errors")
    for sp in _subparsers(p):
        g = sp.add_argument_group("diagnostics")
        g.add_argument("--log-level", choices=LEVELS, default=argparse.SUPPRESS,
                       help="what to log on stderr (default: "
                            f"{sp.get_default('log_default') or 'WARNING'})")
        g.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show tracebacks on errors")


def _chosen(p: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The parser of the (sub)subcommand ``args`` were parsed for."""
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            sp = action.choices.get(getattr(args, action.dest, None) or "")
            if sp is not None:
                return _chosen(sp, args)
    return p


def parse(p: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """Parse ``argv``; an unknown option is reported with the usage of the subcommand it
    was given to (argparse alone shows the top-level usage), exit 2."""
    args, extra = p.parse_known_args(argv)
    if extra:
        _chosen(p, args).error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def command_line(prog: str, description: str, epilog: str, package: str,
                 subcommands: Sequence[str], argv: list[str] | None) -> argparse.Namespace:
    """A tool's command line parsed: ``--version``, one subcommand per module of
    ``package`` (``add_parser(sub)`` of ``package.<name>``, a ``-`` in the name read as
    ``_``), the diagnostics flags.

    Only the named subcommand's module is imported where the line names one, so a
    command does not load what the others need (a tenth of a second of every run);
    --help and typos get the whole line.
    """
    args = sys.argv[1:] if argv is None else argv
    command = next((a for a in args if not a.startswith("-")), None)
    p = argparse.ArgumentParser(prog=prog, description=description, epilog=epilog,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version(p)
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = [command] if command is not None and command in subcommands else subcommands
    for name in chosen:
        importlib.import_module(f"{package}.{name.replace('-', '_')}").add_parser(sub)
    add_diagnostics(p)
    return parse(p, argv)


def setup_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def run_command(args: argparse.Namespace, user_errors: tuple[type[BaseException], ...] = (),
                logger: str = "main") -> int:
    setup_logging(getattr(args, "log_level", None) or getattr(args, "log_default", None)
                  or "WARNING")
    try:
        return int(args.run(args) or 0)
    except BrokenPipeError:
        # the reader went away (| head): stop quietly, and keep Python's exit flush quiet too
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (UsageError, ValueError, OSError) + user_errors as e:
        if args.debug:                 # the traceback too; the exit status stays
            traceback.print_exc()
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.debug:
            traceback.print_exc()
        return 130
    except Exception:  # an unexpected fault: say so, with its traceback (logged)
        logging.getLogger(logger).exception("internal error")
        return 3
