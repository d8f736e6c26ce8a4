"""``[kortex]``: the Kinova Gen3 section of a robot profile, and where credentials come from.

Credentials never live in the profile or the repository: the profile names either two
environment variables or a file readable by its owner only (mode 0600), holding
``username = "..."`` and ``password = "..."`` in TOML.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from handover.adapters.kortex.backend import GEN3_HARD_SPEED_LIMIT, N_JOINTS
from handover.errors import ConfigError
from handover.tomlfile import parse

__all__ = ["KortexConfig", "Credentials", "load_kortex_section", "resolve_credentials",
           "MAX_COMMAND_RATE_HZ"]

#: The arm handles high-level commands every 25 ms (kortex.md §1 "Rate").
MAX_COMMAND_RATE_HZ = 40.0

_Ms = Annotated[int, msgspec.Meta(ge=1)]


class KortexConfig(msgspec.Struct, kw_only=True, frozen=True, forbid_unknown_fields=True):
    """The ``[kortex]`` profile section (units in the field names)."""

    #: ``kortex``: the real arm through kortex_api; ``fake``: FakeGen3 in the rt process;
    #: ``fake-remote``: the fake served by ``handover sim-robot kinova`` at address:port.
    backend: Literal["kortex", "fake", "fake-remote"] = "kortex"
    address: str = "192.168.1.10"
    port: Annotated[int, msgspec.Meta(ge=1, le=65535)] = 10000
    credentials: Literal["env", "file"] = "env"
    username_env: str = "HANDOVER_KORTEX_USERNAME"
    password_env: str = "HANDOVER_KORTEX_PASSWORD"
    credentials_file: str | None = None
    #: The arm closes an idle session / connection after these (CreateSessionInfo).
    session_inactivity_timeout_ms: _Ms = 2000
    connection_inactivity_timeout_ms: _Ms = 1000
    #: Per-call RouterClientSendOptions.timeout_ms for cycle calls (the API default is 10 s).
    call_timeout_ms: _Ms = 100
    #: Timeout for set-up and shutdown calls (session, servoing mode, Stop on close).
    setup_timeout_ms: _Ms = 1000
    #: Our deadman: no joint-speed command for this long while moving -> zeros + Stop().
    deadman_timeout_s: float = 0.1
    #: A lost link: a new one (whose first command is Stop) is tried this often.
    reconnect_interval_s: float = 0.5
    rate_hz: float = 30.0
    #: Per-joint limits the control path keeps within (rad/s, rad/s^2); None = the model's.
    joint_speed_limit_rad_s: list[float] | None = None
    joint_accel_limit_rad_s2: list[float] | None = None
    tool: Literal["none", "robotiq_2f_85"] = "robotiq_2f_85"
    gripper_stroke_m: float = 0.085

    def __post_init__(self) -> None:
        period = 1.0 / self.rate_hz if self.rate_hz > 0 else float("inf")
        if not 0.0 < self.rate_hz <= MAX_COMMAND_RATE_HZ:
            raise ConfigError(f"rate_hz = {self.rate_hz} is outside 0 < rate_hz <= "
                              f"{MAX_COMMAND_RATE_HZ:g} (the arm takes a command every 25 ms)",
                              field="kortex.rate_hz")
        if self.call_timeout_ms > 1000:
            raise ConfigError(f"call_timeout_ms = {self.call_timeout_ms} is outside "
                              "1 <= call_timeout_ms <= 1000", field="kortex.call_timeout_ms")
        if not period < self.deadman_timeout_s <= 0.5:
            raise ConfigError(f"deadman_timeout_s = {self.deadman_timeout_s} is outside "
                              f"{period:.4f} (one period, 1 / rate_hz at rate_hz = "
                              f"{self.rate_hz:g}) < deadman_timeout_s <= 0.5",
                              field="kortex.deadman_timeout_s")
        if not 0.01 <= self.reconnect_interval_s <= 10.0:
            raise ConfigError(f"reconnect_interval_s = {self.reconnect_interval_s} is outside "
                              "0.01 <= reconnect_interval_s <= 10",
                              field="kortex.reconnect_interval_s")
        if self.credentials == "file" and not self.credentials_file:
            raise ConfigError("credentials = 'file' needs credentials_file",
                              field="kortex.credentials_file")
        if not 0.0 < self.gripper_stroke_m <= 0.2:
            raise ConfigError(f"gripper_stroke_m = {self.gripper_stroke_m} is outside "
                              "0 < gripper_stroke_m <= 0.2", field="kortex.gripper_stroke_m")
        self._check_limits("joint_speed_limit_rad_s", self.joint_speed_limit_rad_s,
                           GEN3_HARD_SPEED_LIMIT)
        self._check_limits("joint_accel_limit_rad_s2", self.joint_accel_limit_rad_s2, None)

    @staticmethod
    def _check_limits(name: str, values: list[float] | None, ceiling) -> None:
        if values is None:
            return
        if len(values) != N_JOINTS:
            raise ConfigError(f"{name} has {len(values)} values; the Gen3 has {N_JOINTS}",
                              field=f"kortex.{name}")
        for i, v in enumerate(values):
            top = float("inf") if ceiling is None else float(ceiling[i])
            if not 0.0 < v <= top:
                raise ConfigError(f"{name}[{i}] (joint_{i + 1}) = {v} is outside "
                                  f"0 < value <= {top:.4f}", field=f"kortex.{name}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Credentials:
    """A Kortex login; the password is kept out of ``repr`` and logs."""

    username: str
    password: str

    def __repr__(self) -> str:
        return f"Credentials(username={self.username!r}, password=<hidden>)"


def load_kortex_section(section: Mapping, *, path: str | None = None) -> KortexConfig:
    """Decode a ``[kortex]`` table; errors name the field (and the file when given)."""
    try:
        return msgspec.convert(dict(section), KortexConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(str(exc), path=path, field="kortex") from exc
    except ConfigError as exc:
        if path is None:
            raise
        raise ConfigError(str(exc), path=path) from exc


def resolve_credentials(config: KortexConfig,
                        environ: Mapping[str, str] | None = None) -> Credentials:
    """The username and password named by the profile, or a ``ConfigError`` saying where
    they were looked for."""
    env = os.environ if environ is None else environ
    if config.credentials == "env":
        missing = [n for n in (config.username_env, config.password_env) if not env.get(n)]
        if missing:
            raise ConfigError(f"environment variable(s) {', '.join(missing)} not set; "
                              "export the Kortex username and password there",
                              field="kortex.credentials")
        return Credentials(env[config.username_env], env[config.password_env])
    return _credentials_from_file(Path(os.path.expanduser(str(config.credentials_file))))


def _credentials_from_file(path: Path) -> Credentials:
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read the credentials file: {exc.strerror}",
                          path=str(path), field="kortex.credentials_file") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"credentials file mode is {stat.S_IMODE(mode):o}; it must not be "
                          "readable by group or others (chmod 600)", path=str(path),
                          field="kortex.credentials_file")
    data = parse(text, path=str(path))
    user, password = data.get("username"), data.get("password")
    if not isinstance(user, str) or not user or not isinstance(password, str):
        raise ConfigError("needs string keys 'username' and 'password'", path=str(path),
                          field="kortex.credentials_file")
    return Credentials(user, password)
