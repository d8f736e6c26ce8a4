"""The ``[rt]`` section of a robot profile: how the real-time loop is scheduled and supervised.

This Struct is what the rt loop itself needs to know; the daemon's ``RobotProfile``
embeds it as its ``rt`` field so that one TOML file configures both processes. Every
bound is checked in ``validate()`` with a message naming the field, the value and the
allowed range (msgspec checks the types when the profile is decoded).
"""

from __future__ import annotations

import math

import msgspec

from handover.errors import ConfigError

__all__ = ["RtConfig", "RealtimePolicy"]


class RealtimePolicy:
    """libfranka's ``RealtimeConfig``: ENFORCE refuses to drive a robot without real-time
    scheduling and locked memory; IGNORE runs anyway and reports what it got."""

    ENFORCE = "enforce"
    IGNORE = "ignore"
    ALL = (ENFORCE, IGNORE)


class RtConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Scheduling and supervision of the rt loop (SI units: seconds).

    ``period``: tick period (FANUC 0.001 s, Kinova 1/30 s). ``priority``: SCHED_FIFO
    priority 1..99 (0 = stay SCHED_OTHER). ``cpu``: CPU to pin the rt process to (None =
    no pinning). ``spin_us``: the last part of each sleep is spent polling the clock, which
    trades a core for lower wake latency; 0 turns it off (required on 2-core machines).
    ``human_max_age_s``: human capsules older than this (by capture time) stop the robot.
    ``heartbeat_timeout_s``: silence of the daemon after which the robot is brought to
    rest and the rt process ends. ``lock_memory``: mlockall at start. ``timer_slack_ns``:
    the process's timer slack (Linux default 50 000 ns). ``policy``: see RealtimePolicy.
    """

    period: float = 0.001
    priority: int = 80
    cpu: int | None = None
    spin_us: float = 0.0
    human_max_age_s: float = 0.2
    heartbeat_timeout_s: float = 0.5
    lock_memory: bool = True
    timer_slack_ns: int = 1
    policy: str = RealtimePolicy.ENFORCE

    def validate(self, path: str | None = None) -> RtConfig:
        """Raise ConfigError naming the first field outside its range; return self."""
        def bad(field: str, value: object, allowed: str) -> ConfigError:
            return ConfigError(f"{value!r} is outside {allowed}", path=path, field=f"rt.{field}")

        if not (math.isfinite(self.period) and 1e-4 <= self.period <= 0.1):
            raise bad("period", self.period, "[0.0001, 0.1] s")
        if not 0 <= self.priority <= 99:
            raise bad("priority", self.priority, "0..99 (0 = no SCHED_FIFO)")
        if self.cpu is not None and self.cpu < 0:
            raise bad("cpu", self.cpu, "a CPU index >= 0 or absent")
        if not (math.isfinite(self.spin_us) and 0.0 <= self.spin_us < self.period * 1e6):
            raise bad("spin_us", self.spin_us, f"[0, {self.period * 1e6:g}) us")
        if not (math.isfinite(self.human_max_age_s) and 0.0 < self.human_max_age_s <= 5.0):
            raise bad("human_max_age_s", self.human_max_age_s, "(0, 5] s")
        if not (math.isfinite(self.heartbeat_timeout_s)
                and 2 * self.period <= self.heartbeat_timeout_s <= 10.0):
            raise bad("heartbeat_timeout_s", self.heartbeat_timeout_s,
                      f"[{2 * self.period:g}, 10] s")
        if not 1 <= self.timer_slack_ns <= 1_000_000:
            raise bad("timer_slack_ns", self.timer_slack_ns, "1..1000000 ns")
        if self.policy not in RealtimePolicy.ALL:
            raise bad("policy", self.policy, " | ".join(RealtimePolicy.ALL))
        return self
