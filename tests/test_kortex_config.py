"""The [kortex] profile section and the credentials it points to."""

import os
import tomllib
from importlib import resources

import pytest

from handover.adapters.kortex.config import (
    Credentials, KortexConfig, load_kortex_section, resolve_credentials,
)
from handover.errors import ConfigError


def shipped_profile() -> dict:
    text = resources.files("handover.deploy").joinpath("config/kinova_gen3_7dof.toml").read_text()
    return tomllib.loads(text)


def test_the_shipped_profile_decodes_and_holds_no_credentials():
    data = shipped_profile()
    assert data["robot"]["id"] == "kinova_gen3_7dof"
    cfg = load_kortex_section(data["kortex"], path="kinova_gen3_7dof.toml")
    assert cfg.port == 10000 and cfg.rate_hz == 30.0 and cfg.credentials == "env"
    assert cfg.call_timeout_ms <= 1000 and cfg.period_s < cfg.deadman_timeout_s
    assert "password" not in data["kortex"] and "username" not in data["kortex"]


@pytest.mark.parametrize("field, value, words", [
    ("rate_hz", 50.0, "rate_hz = 50.0 is outside 0 < rate_hz <= 40"),
    ("call_timeout_ms", 10000, "call_timeout_ms = 10000 is outside"),
    ("deadman_timeout_s", 0.02, "deadman_timeout_s = 0.02 is outside"),
    ("joint_speed_limit_rad_s", [2.0] * 7, "joint_speed_limit_rad_s[0] (joint_1) = 2.0"),
    ("joint_accel_limit_rad_s2", [1.0] * 6, "has 6 values"),
    ("port", 70000, "port"),
    ("backend", "ros", "backend"),
    ("passwrd", "x", "passwrd"),
])
def test_out_of_range_fields_are_named(field, value, words):
    with pytest.raises(ConfigError) as info:
        load_kortex_section({field: value}, path="p.toml")
    assert words in str(info.value) and "p.toml" in str(info.value)


def test_a_deadman_shorter_than_the_period_names_the_rate_it_depends_on():
    with pytest.raises(ConfigError) as info:
        load_kortex_section({"rate_hz": 0.25}, path="p.toml")
    text = str(info.value)
    assert "deadman_timeout_s = 0.1 is outside 4.0000" in text and "rate_hz = 0.25" in text


def test_credentials_from_the_environment():
    cfg = KortexConfig()
    creds = resolve_credentials(cfg, {"HANDOVER_KORTEX_USERNAME": "op",
                                      "HANDOVER_KORTEX_PASSWORD": "pw"})
    assert creds == Credentials("op", "pw")
    assert "pw" not in repr(creds)
    with pytest.raises(ConfigError, match="HANDOVER_KORTEX_PASSWORD"):
        resolve_credentials(cfg, {"HANDOVER_KORTEX_USERNAME": "op"})


def test_credentials_from_a_private_file(tmp_path):
    path = tmp_path / "kortex.toml"
    path.write_text('username = "op"\npassword = "pw"\n')
    os.chmod(path, 0o600)
    cfg = KortexConfig(credentials="file", credentials_file=str(path))
    assert resolve_credentials(cfg, {}) == Credentials("op", "pw")
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        resolve_credentials(cfg, {})


def test_file_credentials_need_a_file_and_both_keys(tmp_path):
    with pytest.raises(ConfigError, match="credentials_file"):
        KortexConfig(credentials="file")
    path = tmp_path / "kortex.toml"
    path.write_text('username = "op"\n')
    os.chmod(path, 0o600)
    with pytest.raises(ConfigError, match="'username' and 'password'"):
        resolve_credentials(KortexConfig(credentials="file", credentials_file=str(path)), {})
    with pytest.raises(ConfigError, match="cannot read"):
        resolve_credentials(KortexConfig(credentials="file",
                                         credentials_file=str(tmp_path / "none")), {})
    path.write_text('username = "op"\npassword = \n')
    with pytest.raises(ConfigError) as err:
        resolve_credentials(KortexConfig(credentials="file", credentials_file=str(path)), {})
    assert str(err.value) == f"{path}:2:12: not valid TOML: Invalid value"


def test_the_factory_builds_the_backend_the_section_names():
    from handover.adapters.kortex.factory import make_backend
    from handover.adapters.kortex.fake import FakeGen3
    from handover.adapters.kortex.fake_server import RemoteFakeBackend
    from handover.adapters.kortex.kortex_backend import KortexBackend

    assert isinstance(make_backend(KortexConfig(backend="fake")), FakeGen3)
    remote = make_backend(KortexConfig(backend="fake-remote", address="127.0.0.1", port=10123))
    assert isinstance(remote, RemoteFakeBackend) and remote.address == ("127.0.0.1", 10123)
    env = {"HANDOVER_KORTEX_USERNAME": "op", "HANDOVER_KORTEX_PASSWORD": "pw"}
    assert isinstance(make_backend(KortexConfig(), environ=env), KortexBackend)
    with pytest.raises(ConfigError, match="HANDOVER_KORTEX_USERNAME"):
        make_backend(KortexConfig(), environ={})
