"""The daemon's Zenoh session: config file, then profile, then command line; multicast off."""

from __future__ import annotations

import json
import threading

import pytest

from conftest import free_port, zenoh_peer
from handover.clients.cli.main import EXIT_USAGE, main
from handover.daemon.profile import ZenohConfig, load_profile
from handover.daemon.zenoh_session import build_config, close_session, open_session
from handover.errors import CommunicationError, ConfigError


def _get(config, key):
    return json.loads(config.get_json(key))


def test_the_shipped_profile_listens_on_loopback_with_multicast_off():
    config = build_config(load_profile("fanuc_lrmate200id7l").zenoh)
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(config, "scouting/multicast/enabled") is False
    assert _get(config, "mode") == "peer"


def test_command_line_endpoints_replace_the_profiles():
    zenoh_cfg = load_profile("kinova_gen3_7dof").zenoh
    config = build_config(zenoh_cfg, listen=["tcp/127.0.0.1:1234"],
                          connect=["tcp/127.0.0.1:4321"])
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:1234"]
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:4321"]


def test_a_config_file_keeps_its_endpoints_unless_overridden(tmp_path):
    path = tmp_path / "z.json5"
    path.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:9999"] } }')
    cfg = ZenohConfig(config_file=str(path), listen=())
    assert _get(build_config(cfg), "listen/endpoints") == ["tcp/127.0.0.1:9999"]
    assert _get(build_config(cfg, listen=["tcp/127.0.0.1:1"]), "listen/endpoints") == [
        "tcp/127.0.0.1:1"]
    path.write_text("{ this is not json5 ")
    with pytest.raises(ConfigError, match="cannot load Zenoh config"):
        build_config(cfg)


def test_a_session_links_to_a_peer_over_explicit_endpoints_and_closes_cleanly():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohConfig(listen=(endpoint,)))
    got = threading.Event()
    sub = session.declare_subscriber("handover/t/x", lambda s: got.set())
    peer = zenoh_peer(connect=[endpoint])
    pub = peer.declare_publisher("handover/t/x")
    for _ in range(50):
        pub.put(b"1")
        if got.wait(0.05):
            break
    assert got.is_set()
    close_session(session, [sub])
    close_session(session, [sub])  # twice is harmless
    assert session.is_closed()
    pub.undeclare()
    peer.close()


def test_a_port_in_use_is_a_communication_error_naming_the_endpoint():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    first = open_session(ZenohConfig(listen=(endpoint,)))
    try:
        with pytest.raises(CommunicationError, match=endpoint.replace(".", r"\.")):
            open_session(ZenohConfig(listen=(endpoint,)))
    finally:
        close_session(first)


def test_the_daemon_command_reports_profile_errors_in_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[robot]\nid = "fanuc_lrmate200id7l"\n[fanuc]\n[safety]\nmargin_m = "x"\n')
    assert main(["daemon", "--profile", str(bad)]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "Traceback" not in err
    assert f"{bad}:5: field 'safety.margin_m'" in err

