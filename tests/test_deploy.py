"""The shipped deployment files parse, keep discovery off, and are used as given."""

from __future__ import annotations

import configparser
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import zenoh

from shared.zconfig import agent_config, collector_config

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"


@pytest.mark.parametrize("name,mode", [("zenoh-collector.json5", "router"),
                                       ("zenoh-agent.json5", "peer")])
def test_zenoh_configs_parse_with_discovery_off(name, mode):
    c = zenoh.Config.from_file(str(DEPLOY / name))
    assert c.get_json("mode") == f'"{mode}"'
    assert c.get_json("scouting/multicast/enabled") == "false"
    assert c.get_json("scouting/gossip/enabled") == "false"
    built = (collector_config(["tcp/127.0.0.1:1"], str(DEPLOY / name)) if mode == "router"
             else agent_config(["tcp/127.0.0.1:1"], str(DEPLOY / name)))
    assert built.get_json("transport/unicast/compression/enabled") == "true"
    assert built.get_json("scouting/multicast/enabled") == "false"


@pytest.mark.parametrize("unit", ["fleet-collector.service", "loader-agent.service"])
def test_systemd_units_are_sandboxed(unit):
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.read(DEPLOY / unit)
    svc = cp["Service"]
    assert svc["DynamicUser"] == "yes" and svc["NoNewPrivileges"] == "yes"
    assert svc["ProtectSystem"] == "strict" and svc["ReadWritePaths"].startswith("/var/lib/")
    assert "--config /etc/" in svc["ExecStart"]
    assert "--tls-dir /etc/" in svc["ExecStart"] and "tls" in svc["ExecStart"]
    # the dynamic user cannot read a 0600 key: systemd hands it over as a credential
    name = svc["LoadCredential"].split(":")[0]
    assert f"--tls-key %d/{name}" in svc["ExecStart"]
    assert svc["CapabilityBoundingSet"] == "" and svc["UMask"] == "0077"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
@pytest.mark.parametrize("unit", ["fleet-collector.service", "loader-agent.service"])
def test_systemd_units_are_hardened(unit, tmp_path):
    """`systemd-analyze security` rates each unit's exposure at most 3.0 (was 8.3)."""
    r = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(DEPLOY / unit)],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", r.stdout)
    assert m, r.stdout[-500:] + r.stderr[-500:]
    assert float(m.group(1)) <= 3.0, r.stdout


@pytest.mark.parametrize("name,mode", [("zenoh-collector-tls.json5", "router"),
                                       ("zenoh-agent-tls.json5", "peer")])
def test_hardened_configs_have_security_on(name, mode):
    c = zenoh.Config.from_file(str(DEPLOY / name))
    assert c.get_json("scouting/multicast/enabled") == "false"
    assert c.get_json("scouting/gossip/enabled") == "false"
    assert c.get_json("transport/link/tls/enable_mtls") == "true"
    assert c.get_json("transport/link/tls/root_ca_certificate").startswith('"/etc/')
    eps = c.get_json("listen/endpoints" if mode == "router" else "connect/endpoints")
    assert "tcp/" not in eps and "tls/" in eps          # TLS only
    lease = int(c.get_json("transport/link/tx/lease"))
    assert 1000 <= lease <= 10000
    if mode == "router":
        assert c.get_json("access_control/enabled") == "true"
        assert c.get_json("access_control/default_permission") == '"deny"'


def test_generated_access_control_is_default_deny(tmp_path):
    from collector.access import pki
    pki.init(tmp_path, ["127.0.0.1"])
    pki.issue_machine(tmp_path, "acme", "m1")
    acl = pki.access_control(tmp_path)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    cn = pki.common_name(tmp_path / "machines" / "acme" / "m1.pem")
    assert cn.startswith("acme/m1#") and len(cn) == len("acme/m1#") + 8
    assert {"id": "s0", "cert_common_names": [cn]} in acl["subjects"]
    assert acl["rules"][0]["key_exprs"] == ["fleet/acme/m1/**"]
    c = zenoh.Config()
    import json
    c.insert_json5("access_control", json.dumps(acl))   # Zenoh accepts it


def test_nftables_limits_guard_the_tls_port():
    """The firewall rules in front of the collector's TLS port: the port the hardened
    configuration listens on, and all sources together held below the 10 failed
    handshakes a second that stall Zenoh's TLS accept loop; `nft -c` accepts the file
    where nft is installed."""
    text = (DEPLOY / "nftables-fleet-collector.nft").read_text()
    eps = zenoh.Config.from_file(str(DEPLOY / "zenoh-collector-tls.json5")).get_json(
        "listen/endpoints")
    port = re.search(r"tls/[^:]+:(\d+)", eps).group(1)
    rules = [ln.strip() for ln in text.splitlines() if "dport" in ln and not
             ln.strip().startswith("#")]
    assert rules and all(f"dport {port} " in r for r in rules)
    total = [r for r in rules if r.startswith(f"tcp dport {port} ct state new limit rate")]
    assert len(total) == 1
    rate = int(re.search(r"over (\d+)/second", total[0]).group(1))
    assert rate < 10 and total[0].endswith(" drop")
    if shutil.which("nft"):
        r = subprocess.run(["nft", "-c", "-f", str(DEPLOY / "nftables-fleet-collector.nft")],
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 0 and not r.stderr, r.stderr
