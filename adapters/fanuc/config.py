"""The ``[fanuc]`` section of a robot profile: where the controller is and how to stream to it.

Units follow the rest of the product (SI, radians) except where the field name says
otherwise. The client's own velocity / acceleration / jerk bounds are per *FANUC axis*
(J3 is the forearm angle, J3_fanuc = q3 - q2): they are compared with what the
controller checks, which is the coupled axis. They must sit below the controller's
tables; the client uses the smaller of the two on every command.

``[fanuc.emulator]`` configures ``handover sim-robot fanuc --profile FILE``; the real
client ignores it.
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec

from handover.errors import ConfigError
from handover.tomlfile import convert, located, parse

__all__ = ["FanucConfig", "EmulatorConfig", "load_fanuc_config", "UNDERFLOW_MODES"]

UNDERFLOW_MODES = ("alarm", "coast")
MAX_PAYLOAD_KG = 7.0
"""LR Mate 200iD/7L rated payload."""

_SIX_ZEROS = [0.0] * 6


class EmulatorConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Controller emulator settings (see docs/stream_motion.md).

    ``buffer_cycles``: commands are executed this many periods after their status
    (``$PKT_STACK`` slack). ``servo_lag_ms``: extra lag from executed command to reported
    position. ``payload_kg``: the payload the emulated controller checks the tables at.
    """

    servo_lag_ms: float = 48.0
    buffer_cycles: int = 5
    underflow: str = "alarm"
    coast_cycles: int = 10
    payload_kg: float = 1.0
    ibgn_delay_cycles: int = 3

    def validate(self, path: str | None = None, prefix: str = "") -> EmulatorConfig:
        """Raise ConfigError naming the first field outside its range; return self."""
        def bad(field: str, value: object, allowed: str) -> ConfigError:
            return ConfigError(f"{value!r} is outside {allowed}", path=path,
                               field=prefix + field)

        if self.underflow not in UNDERFLOW_MODES:
            raise bad("underflow", self.underflow, str(UNDERFLOW_MODES))
        if not 1 <= self.buffer_cycles <= 10:
            raise bad("buffer_cycles", self.buffer_cycles, "1..10 ($PKT_STACK)")
        if not (math.isfinite(self.servo_lag_ms) and 0 <= self.servo_lag_ms <= 500):
            raise bad("servo_lag_ms", self.servo_lag_ms, "[0, 500] ms")
        if not 1 <= self.coast_cycles <= 100:
            raise bad("coast_cycles", self.coast_cycles, "1..100")
        if not (math.isfinite(self.payload_kg) and 0 <= self.payload_kg <= MAX_PAYLOAD_KG):
            raise bad("payload_kg", self.payload_kg, f"[0, {MAX_PAYLOAD_KG}] kg")
        if not 0 <= self.ibgn_delay_cycles <= 1000:
            raise bad("ibgn_delay_cycles", self.ibgn_delay_cycles, "0..1000")
        return self


class FanucConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Stream Motion client settings for one FANUC controller."""

    address: str = "192.168.1.100"
    port: int = 60015
    local_address: str = "0.0.0.0"
    local_port: int = 0
    period_ms: int = 8
    protocol_version: int = 1
    axes: int = 6
    # URDF joint range (rad), checked on every command before it is sent.
    joint_lower_rad: list[float] = msgspec.field(default_factory=lambda: list(_SIX_ZEROS))
    joint_upper_rad: list[float] = msgspec.field(default_factory=lambda: list(_SIX_ZEROS))
    # The client's own bounds per FANUC axis (rad/s, rad/s^2, rad/s^3).
    velocity_limit: list[float] = msgspec.field(default_factory=lambda: list(_SIX_ZEROS))
    acceleration_limit: list[float] = msgspec.field(default_factory=lambda: list(_SIX_ZEROS))
    jerk_limit: list[float] = msgspec.field(default_factory=lambda: list(_SIX_ZEROS))
    # Fraction of the controller's queried tables the client allows itself.
    table_fraction: float = 0.9
    # The flange-speed estimate is multiplied by this before the table look-up.
    speed_margin: float = 1.25
    max_payload_kg: float = MAX_PAYLOAD_KG
    # Payload the client checks the tables at (the max payload is always safe).
    check_payload_kg: float = 7.0
    tool_mass_kg: float = 0.0
    tool_tcp_m: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Digital I/O: which points the status reports, which the gripper output is.
    read_io_type: int = 1          # DI
    read_io_index: int = 1
    read_io_mask: int = 0xFFFF
    gripper_io_type: int = 2       # DO
    gripper_io_index: int = 1
    # Bring-up and shutdown timeouts (s).
    threshold_timeout_s: float = 0.3
    threshold_retries: int = 3
    ready_timeout_s: float = 2.0
    stop_timeout_s: float = 2.0
    # A silent robot for this long is a fault (read() returns ERROR).
    status_timeout_s: float = 0.1
    emulator: EmulatorConfig = msgspec.field(default_factory=EmulatorConfig)

    @property
    def period_s(self) -> float:
        return self.period_ms / 1000.0

    @property
    def payload_fraction(self) -> float:
        return self.check_payload_kg / self.max_payload_kg

    def validate(self, path: str | None = None) -> FanucConfig:
        """Raise ConfigError naming the first field outside its range; return self."""
        def bad(field: str, value: object, allowed: str) -> ConfigError:
            return ConfigError(f"{value!r} is outside {allowed}", path=path,
                               field=f"fanuc.{field}")

        if not 1 <= self.port <= 65535:
            raise bad("port", self.port, "1..65535")
        if not 0 <= self.local_port <= 65535:
            raise bad("local_port", self.local_port, "0..65535")
        if self.period_ms not in (4, 8):
            raise bad("period_ms", self.period_ms, "{4, 8} ($STMO.$COM_INT)")
        if self.protocol_version != 1:
            raise bad("protocol_version", self.protocol_version, "{1} (Gen A v1)")
        if self.axes != 6:
            raise bad("axes", self.axes, "{6}")
        for name in ("joint_lower_rad", "joint_upper_rad", "velocity_limit",
                     "acceleration_limit", "jerk_limit"):
            values = getattr(self, name)
            if len(values) != self.axes or not all(math.isfinite(v) for v in values):
                raise bad(name, values, f"{self.axes} finite numbers")
        for name in ("velocity_limit", "acceleration_limit", "jerk_limit"):
            for i, v in enumerate(getattr(self, name)):
                if not v > 0:
                    raise bad(f"{name}[{i}]", v, "> 0")
        for i, (lo, hi) in enumerate(zip(self.joint_lower_rad, self.joint_upper_rad)):
            if not lo < hi:
                raise bad(f"joint_lower_rad[{i}]", lo, f"< joint_upper_rad[{i}] = {hi}")
        if not 0 < self.table_fraction <= 1:
            raise bad("table_fraction", self.table_fraction, "(0, 1]")
        if not 1 <= self.speed_margin <= 10:
            raise bad("speed_margin", self.speed_margin, "[1, 10]")
        if not 0 <= self.check_payload_kg <= self.max_payload_kg:
            raise bad("check_payload_kg", self.check_payload_kg,
                      f"[0, max_payload_kg = {self.max_payload_kg}]")
        if not 0 <= self.tool_mass_kg <= self.max_payload_kg:
            raise bad("tool_mass_kg", self.tool_mass_kg, f"[0, {self.max_payload_kg}]")
        if len(self.tool_tcp_m) != 3:
            raise bad("tool_tcp_m", self.tool_tcp_m, "3 numbers (m, flange frame)")
        if not (math.isfinite(self.status_timeout_s)
                and 2 * self.period_s <= self.status_timeout_s <= 5.0):
            raise bad("status_timeout_s", self.status_timeout_s,
                      f"[{2 * self.period_s}, 5.0] s (at least two periods)")
        for name in ("threshold_timeout_s", "ready_timeout_s", "stop_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v <= 60):
                raise bad(name, v, "(0, 60] s")
        if not 1 <= self.threshold_retries <= 20:
            raise bad("threshold_retries", self.threshold_retries, "1..20")
        for name in ("read_io_index", "gripper_io_index"):
            if not 0 <= getattr(self, name) <= 65535:
                raise bad(name, getattr(self, name), "0..65535")
        self.emulator.validate(path, prefix="fanuc.emulator.")
        return self


def load_fanuc_config(path: str | Path) -> FanucConfig:
    """Read and validate the ``[fanuc]`` section of a TOML profile."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read profile: {exc.strerror}", path=str(path)) from exc
    doc = parse(text, path=str(path))
    if "fanuc" not in doc:
        raise ConfigError("no [fanuc] section", path=str(path), field="fanuc")
    cfg = convert(doc["fanuc"], FanucConfig, text, path=str(path), at=("fanuc",))
    try:
        return cfg.validate(str(path))
    except ConfigError as exc:
        raise located(exc, text, str(path)) from None
