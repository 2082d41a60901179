"""The shipped deployment files parse, keep discovery off, and are used as given."""

from __future__ import annotations

import configparser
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
