"""Everything a user sees is documented in docs/, and the docs stand alone.

Names are discovered from the real code through stable faces, so module moves do not
break this file:

- tables and views, with their columns: a fresh database made by a real
  ``fleet-collector serve`` (started, then stopped with SIGTERM), read back with
  ``fleet-collector sql --csv`` (``duckdb_columns()`` / ``duckdb_views()``);
- profile keys: the public msgspec Structs of the profile (``profile_struct()``
  below), walked field by field;
- identifier parameters: ``IdentifierParams`` (the same walk), and the pattern
  settings: the fields of the pattern type and the keys of the shipped pattern files
  (``pattern_sources()`` below);
- commands and flags: ``loader-agent --help`` / ``fleet-collector --help`` and each
  (sub)command's own ``--help``.

The rules a document must follow:

- docs/database.md: each table or view has a heading with its name in backticks
  (e.g. ``## `cycles` ``), and each of its columns is the first cell, in backticks, of a
  table row under that heading (before the next heading);
- docs/machine-profile.md: each key is the first cell, in backticks, of a table row
  under the heading naming its TOML table in backticks (``## `[load_model]` ``);
- docs/method.md: each identifier parameter and pattern setting is the first cell, in
  backticks, of a table row;
- docs/commands.md: each command has a heading with its full name in backticks
  (``### `loader-agent identify` ``), and each of its long flags appears in backticks
  in that section (the flags common to every command, in the document).
"""

from __future__ import annotations

import csv
import io
import os
import re
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import msgspec
import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
BIN = Path(sys.executable).parent
AGENT = str(BIN / "loader-agent")
COLLECTOR = str(BIN / "fleet-collector")

#: flags every command has, documented once in docs/commands.md
COMMON_FLAGS = {"--help", "--log-level", "--debug", "--version"}


# -- where the code defines the names (repoint these after a module move) ----------------

def profile_struct():
    """The machine profile's public Struct."""
    from shared.profile import MachineProfile
    return MachineProfile


def identifier_struct():
    from shared.profile import IdentifierParams
    return IdentifierParams


def pattern_sources():
    """(the pattern type, the shipped pattern files)."""
    import agent.cycles.patterns as patterns
    here = Path(patterns.__file__).parent
    return patterns.Pattern, sorted(here.glob("*.toml"))


# -- helpers ---------------------------------------------------------------------------

def _sections(path: Path) -> list[tuple[str, str]]:
    """(heading, text up to the next heading) of a Markdown file; code blocks skipped."""
    out, head, buf, fence = [], "", [], False
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            fence = not fence
            continue
        if not fence and re.match(r"#{1,6} ", line):
            out.append((head, "\n".join(buf)))
            head, buf = line, []
        elif not fence:
            buf.append(line)
    out.append((head, "\n".join(buf)))
    return out


def _first_cells(text: str) -> set[str]:
    """The backticked names in the first cell of each table row."""
    names = set()
    for line in text.splitlines():
        m = re.match(r"\|\s*([^|]*)\|", line)
        if m:
            names |= set(re.findall(r"`([^`]+)`", m.group(1)))
    # `--flag ARG` and `[x] key` cells: the names themselves
    return names | {n.split()[0] for n in names if n.split()} | {
        n.split()[-1] for n in names if n.split()}


def _under(path: Path, name: str) -> str | None:
    """The text under the heading that names ``name`` in backticks, or None."""
    for head, text in _sections(path):
        if f"`{name}`" in head:
            return text
    return None


# -- tables and views -----------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def schema(tmp_path_factory) -> dict[str, tuple[bool, list[str]]]:
    """{table or view: (is a view, [columns])} of a fresh database made by the collector."""
    db = tmp_path_factory.mktemp("docs") / "fresh.duckdb"
    proc = subprocess.Popen([COLLECTOR, "serve", "--db", str(db), "--listen",
                             f"tcp/127.0.0.1:{_free_port()}", "--log-level", "ERROR"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        side = Path(str(db) + ".collector.json")
        end = time.monotonic() + 60
        while not side.exists():
            if proc.poll() is not None or time.monotonic() > end:
                pytest.fail(f"fleet-collector serve did not start: {proc.stderr.read()!r}")
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    q = ("SELECT DISTINCT c.table_name, c.column_index, c.column_name, "
         "v.view_name IS NOT NULL AS is_view FROM duckdb_columns() c LEFT JOIN "
         "(SELECT DISTINCT view_name FROM duckdb_views() WHERE NOT internal) v "
         "ON v.view_name = c.table_name WHERE NOT c.internal ORDER BY 1, 2")
    r = subprocess.run([COLLECTOR, "sql", "--db", str(db), "--csv", q],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out: dict[str, tuple[bool, list[str]]] = {}
    for row in csv.DictReader(io.StringIO(r.stdout)):
        is_view = row["is_view"].lower() == "true"
        out.setdefault(row["table_name"], (is_view, []))[1].append(row["column_name"])
    assert "cycles" in out and "machine_day" in out, sorted(out)
    return out


def _check_relations(schema, want_views: bool) -> None:
    doc = DOCS / "database.md"
    missing = []
    for name, (is_view, cols) in sorted(schema.items()):
        if is_view != want_views:
            continue
        text = _under(doc, name)
        if text is None:
            missing.append(f"{name}: no heading")
            continue
        have = _first_cells(text)
        missing += [f"{name}.{c}" for c in cols if c not in have]
    assert not missing, f"undocumented in docs/database.md: {missing}"


def test_every_view_and_column_is_documented(schema):
    assert any(v for v, _ in schema.values())
    _check_relations(schema, want_views=True)


def test_every_table_and_column_is_documented(schema):
    _check_relations(schema, want_views=False)


# -- machine profile --------------------------------------------------------------------

def _struct_keys(struct, section: str) -> dict[str, set[str]]:
    """{TOML table: keys} of a profile Struct: scalar fields of the top Struct are the
    [machine] table's; a Struct-typed field is a table of its own, walked recursively;
    the load model's ``fitted`` record is the [load_model.fitted] table."""
    out: dict[str, set[str]] = {}
    for f in msgspec.structs.fields(struct):
        t = f.type
        if isinstance(t, type) and issubclass(t, msgspec.Struct):
            name = f.name if section == "machine" else f"{section}.{f.name}"
            for k, v in _struct_keys(t, name).items():
                out.setdefault(k, set()).update(v)
        else:
            out.setdefault(section, set()).add(f.name)
    return out


def test_every_profile_key_is_documented():
    keys = _struct_keys(profile_struct(), "machine")
    assert {"machine", "load_model", "identifier"} <= set(keys), keys
    doc = DOCS / "machine-profile.md"
    missing = []
    for table, names in sorted(keys.items()):
        text = _under(doc, f"[{table}]")
        if text is None:
            missing.append(f"[{table}]: no heading")
            continue
        have = _first_cells(text)
        missing += [f"{table}.{k}" for k in sorted(names) if k not in have]
    assert not missing, f"undocumented in docs/machine-profile.md: {missing}"


# -- identifier parameters --------------------------------------------------------------

def test_every_identifier_parameter_is_documented():
    names = {f.name for f in msgspec.structs.fields(identifier_struct())}
    pattern, files = pattern_sources()
    import dataclasses
    settings = {f.name for f in dataclasses.fields(pattern) if f.name != "automaton"}
    for p in files:
        for table in tomllib.loads(p.read_text()).get("pattern", []):
            settings |= set(table)
    assert len(names) > 10 and {"priority", "pause_max"} <= settings
    text = (DOCS / "method.md").read_text()
    have = set()
    for _, body in _sections(DOCS / "method.md"):
        have |= _first_cells(body)
    missing = sorted(n for n in names | settings if n not in have)
    assert not missing, f"undocumented in docs/method.md: {missing}"
    assert text


# -- commands and flags -----------------------------------------------------------------

def _help(argv: list[str]) -> str:
    r = subprocess.run(argv + ["--help"], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0, (argv, r.stderr)
    return r.stdout


def _subcommands(text: str) -> list[str]:
    """The names argparse lists under its COMMAND / ACTION positional."""
    m = re.search(r"\n  (COMMAND|ACTION)\n(.*?)\n\n", text, re.S)
    if not m:
        return []
    return re.findall(r"^    ([a-z][a-z-]*)\b", m.group(2), re.M)


def _commands() -> dict[str, set[str]]:
    """{"loader-agent identify": {long flags}, ...}, every leaf command."""
    out: dict[str, set[str]] = {}

    def walk(argv: list[str]) -> None:
        text = _help(argv)
        subs = _subcommands(text)
        name = " ".join([Path(argv[0]).name] + argv[1:])
        # the flags the command defines: its option lines, "  -e ENDPOINT, --connect ..."
        out[name] = set(re.findall(r"^  (?:-\w(?: [A-Z_.]+)?, )?(--[a-z][a-z0-9-]*)", text,
                                   re.M))
        for s in subs:
            walk(argv + [s])

    for tool in (AGENT, COLLECTOR):
        walk([tool])
    return out


def test_every_command_and_flag_is_documented():
    doc = DOCS / "commands.md"
    text = doc.read_text()
    cmds = _commands()
    assert "loader-agent identify" in cmds and "fleet-collector pki issue" in cmds, sorted(cmds)
    missing = [f for f in sorted(COMMON_FLAGS) if f"`{f}" not in text]
    for name, flags in sorted(cmds.items()):
        if " " not in name:
            continue                              # the tools themselves: common flags only
        body = _under(doc, name)
        if body is None:
            if any(other.startswith(name + " ") for other in cmds):
                continue                          # a group (pki, tickets): its actions are
            missing.append(f"{name}: no heading")
            continue
        for f in sorted(flags - COMMON_FLAGS):
            if not re.search(rf"`[^`]*{re.escape(f)}(?![\w-])", body):
                missing.append(f"{name} {f}")
    assert not missing, f"undocumented in docs/commands.md: {missing}"


# -- the docs stand alone ---------------------------------------------------------------

def _user_docs() -> list[Path]:
    return [ROOT / "README.md"] + sorted(DOCS.rglob("*.md"))


FORBIDDEN = [r"SPEC\.md", r"\bSPEC\b", r"STYLE\.md", r"\bSTYLE(-| notes| guide)", r"ZENOH-NOTES",
             r"DUCKDB-NOTES", r"\.\./shared", r"/work/", r"\bsection \d", r"§\s*\d"]


def test_docs_point_nowhere_outside_the_repository():
    bad = []
    for p in _user_docs():
        for i, line in enumerate(p.read_text().splitlines(), 1):
            for pat in FORBIDDEN:
                if re.search(pat, line, re.I if pat.startswith(r"\bsection") else 0):
                    bad.append(f"{p.relative_to(ROOT)}:{i}: {pat}: {line.strip()[:80]}")
    assert not bad, "\n".join(bad)


def test_every_relative_link_resolves():
    bad = []
    for p in _user_docs():
        for target in re.findall(r"\]\(([^)\s]+)\)", p.read_text()):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = target.split("#", 1)[0]
            dest = (p.parent / path).resolve()
            rel = dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else None
            if rel is None:
                bad.append(f"{p.relative_to(ROOT)}: {target} leaves the repository")
            elif not dest.exists():
                bad.append(f"{p.relative_to(ROOT)}: {target} does not exist")
    assert not bad, "\n".join(bad)


def test_readme_starts_with_the_two_newcomer_commands():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```sh\n(.*?)```", text, re.S)
    assert blocks[:2] == ["make demo\n", "make test\n"], blocks[:2]
    for p in sorted(DOCS.glob("*.md")):
        assert f"docs/{p.name}" in text or p.name == "README.md", f"README links no {p.name}"
