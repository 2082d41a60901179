"""Red-team attacks on what the office writes to disk, kept as regressions: the PKI's
modes under a hardened umask, outputs that must not follow planted symbolic links."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest


@pytest.fixture
def umask_077():
    old = os.umask(0o077)
    try:
        yield
    finally:
        os.umask(old)


def _modes(root: Path) -> dict[str, int]:
    out = {".": stat.S_IMODE(root.stat().st_mode)}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = stat.S_IMODE(p.stat().st_mode)
    return out


def test_a_pki_made_under_umask_077_is_readable_by_the_service_user(tmp_path, umask_077):
    """Under umask 077 (hardened hosts) the directories were 0700, so the unit's
    unprivileged collector exited with "Permission denied: .../machines": directories
    0755, certificates and revoked.txt 0644, keys 0600, whatever the umask; a missing
    parent of the PKI gets 0755 too."""
    from collector.access import pki
    d = tmp_path / "etc" / "fleet" / "pki"
    pki.init(d, ["127.0.0.1"])
    pki.issue_machine(d, "acme", "T1")
    pki.issue_machine(d, "acme", "T2")
    pki.issue_office(d, "acme")
    pki.revoke(d, "acme", "T2")
    modes = _modes(d)
    for name, mode in modes.items():
        if (d / name).is_dir():
            assert mode == 0o755, (name, oct(mode))
        elif name.endswith(".key"):
            assert mode == 0o600, (name, oct(mode))
        else:                           # .pem, .pem.revoked, revoked.txt
            assert mode == 0o644, (name, oct(mode))
    assert {"machines", "machines/acme", "office", "revoked.txt", "ca.key",
            "machines/acme/T1.pem", "machines/acme/T2.pem.revoked"} <= set(modes)
    assert stat.S_IMODE((tmp_path / "etc" / "fleet").stat().st_mode) == 0o755


def test_issuing_mends_a_pki_made_with_0700_directories(tmp_path, umask_077):
    from collector.access import pki
    d = tmp_path / "pki"
    pki.init(d, ["127.0.0.1"])
    pki.issue_machine(d, "acme", "T1")
    for p in (d, d / "machines", d / "machines" / "acme"):
        os.chmod(p, 0o700)                         # as an older version left it
    pki.issue_machine(d, "acme", "T2")
    for p in (d, d / "machines", d / "machines" / "acme"):
        assert stat.S_IMODE(p.stat().st_mode) == 0o755, p
