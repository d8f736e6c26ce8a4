"""The controller daemon: one robot, its rt-loop process, and its Zenoh face.

Start-up order matters: model, shared-memory bridge, rt-loop process (a fresh
interpreter, started *before* any Zenoh session: Zenoh's runtime does not survive a
fork), then the Zenoh session, then asyncio on uvloop. READY goes to systemd once the rt
loop reports the robot up (lifecycle ACTIVE); the liveliness token
``handover/<robot>/alive/daemon`` appears at the same moment.

The asyncio thread is the only writer of the bridge's daemon->rt slots. Zenoh delivers
samples and queries on its own threads; their callbacks only copy the payload and hand
it over with ``call_soon_threadsafe``, so nothing blocks Zenoh and nothing races.

One periodic tick at the profile's state rate (125 Hz FANUC, 30 Hz Gen3) writes the
daemon's heartbeat, publishes the state and the events drained from the bridge's ring,
and judges the rt loop's health: systemd's WATCHDOG is pinged only while the rt process
is alive and its tick count moves. If the rt process dies, an ``rt_loop_lost`` event is
published and the daemon exits with failure (``Restart=on-failure`` brings it back).

SIGTERM/SIGINT: STOPPING to systemd, SIGTERM to the rt process, which brings the robot
to rest and ends the robot session (FANUC last-data + Stop, Kortex Stop) while the
daemon keeps publishing state and events; then every Zenoh entity is undeclared and the
session closed before the interpreter exits, so the Zenoh exit hang cannot happen.
"""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import time
from collections.abc import Sequence

from handover.daemon.handlers import Handlers
from handover.daemon.profile import RobotProfile
from handover.daemon.rt_link import RtLink
from handover.daemon.sd_notify import Notifier
from handover.daemon.zenoh_session import close_session, open_session
from handover.proto import codec
from handover.proto.keys import RPC_VERBS, RobotKeys
from handover.proto.messages import Event, EventKind, Lifecycle
from handover.proto.qos import publisher_qos

__all__ = ["DaemonService", "run_daemon"]

_MSGPACK = "application/msgpack"
_JSON = "application/json"


def _log(text: str) -> None:
    print(f"handover daemon: {text}", file=sys.stderr, flush=True)


class DaemonService:
    """The asyncio side of the daemon (after the rt process and the session exist)."""

    def __init__(self, profile: RobotProfile, model, link: RtLink, rt_process, session,
                 notifier: Notifier, *, ready_timeout_s: float = 30.0,
                 stop_timeout_s: float = 10.0) -> None:
        self.profile = profile
        self.link = link
        self.rt = rt_process
        self.session = session
        self.notifier = notifier
        self.keys = RobotKeys(profile.name)
        self.ready_timeout_s = ready_timeout_s
        self.stop_timeout_s = stop_timeout_s
        # The rt loop counts as stalled after this long without a tick (at least 0.25 s,
        # so a Gen3 loop at 30 Hz gets several periods of slack).
        self.rt_stall_s = max(0.25, 20 * profile.rt.period)
        self.handlers = Handlers(profile, model, link, self._publish_event, self._rt_info)
        self._declared: list[object] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = asyncio.Event()
        self._token = None
        self._tasks: set[asyncio.Task] = set()

    # ------------------------------------------------------------------ wiring
    def _rt_info(self) -> tuple[bool, int | None]:
        return self.rt.is_alive(), self.rt.pid

    def _declare(self) -> None:
        import zenoh

        s = self.session
        self._state_pub = s.declare_publisher(
            self.keys.state, encoding=zenoh.Encoding(_MSGPACK + ";schema=RobotState"),
            express=True, **publisher_qos("state"))
        self._event_pub = s.declare_publisher(
            self.keys.events, encoding=zenoh.Encoding(_MSGPACK + ";schema=Event"),
            **publisher_qos("events"))
        self._declared += [self._state_pub, self._event_pub]
        self._declared.append(s.declare_subscriber(
            self.keys.goal, self._sample_callback(self.handlers.handle_goal)))
        self._declared.append(s.declare_subscriber(
            self.keys.human, self._sample_callback(self.handlers.handle_human)))
        for verb in RPC_VERBS:
            self._declared.append(s.declare_queryable(
                self.keys.rpc(verb), self._query_callback(verb), complete=True))

    def _sample_callback(self, handler):
        def on_sample(sample) -> None:  # Zenoh thread: stamp, copy and hand over, nothing else
            received = time.monotonic()   # freshness counts from here (daemon's clock)
            self._call_soon(handler, sample.payload.to_bytes(), received)
        return on_sample

    def _query_callback(self, verb: str):
        def on_query(query) -> None:  # Zenoh thread
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self._call_soon(self._spawn, self._answer(verb, query, payload))
        return on_query

    def _call_soon(self, fn, *args) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop closed between the check and the call
            pass

    def _spawn(self, coro) -> None:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _answer(self, verb: str, query, payload: bytes) -> None:
        json = codec.is_json(payload)
        try:
            reply = await self.handlers.handle_request(verb, payload)
            data = codec.encode_reply(reply, json=json)
            encoding = _JSON if json else _MSGPACK
            if type(reply).__name__ == "ErrorReply":
                query.reply_err(data, encoding=encoding)
            else:
                query.reply(self.keys.rpc(verb), data, encoding=encoding)
        finally:
            query.drop()

    def _publish_event(self, event: Event) -> None:
        self._event_pub.put(codec.EVENT.encode(event))
        if event.kind in (EventKind.ALARM, EventKind.FAULT, EventKind.RT_LOOP_LOST,
                          EventKind.ESTOP):
            _log(f"{event.kind.value}: {event.text}")

    # ------------------------------------------------------------------ running
    async def run(self) -> int:
        """Serve until SIGTERM/SIGINT or the rt process dies; return the exit code."""
        self._loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._loop.add_signal_handler(sig, self._stop.set)
        self._declare()
        try:
            code = await self._serve()
            if self.rt.is_alive():
                code = await self._shutdown(code)
            return code
        finally:
            for task in list(self._tasks):
                task.cancel()
            self._loop = None

    async def _serve(self) -> int:
        period = 1.0 / self.profile.state_rate_hz
        ready = False
        started = time.monotonic()
        next_tick = started
        last_ping = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            self._tick(now)
            alive = self.rt.is_alive()
            lifecycle = self.link.lifecycle()
            if not ready:
                if lifecycle is Lifecycle.ACTIVE:
                    ready = True
                    self._became_ready()
                elif not alive or lifecycle is Lifecycle.ERROR:
                    self._lost(f"rt process failed to start (exit code {self.rt.exitcode}, "
                               f"lifecycle {lifecycle and lifecycle.value})")
                    return 1
                elif now - started > self.ready_timeout_s:
                    self._lost(f"robot not up after {self.ready_timeout_s:g} s")
                    return 1
            elif not alive:
                self._lost(f"rt process {self.rt.pid} ended (exit code {self.rt.exitcode})")
                return 1
            elif (self.notifier.watchdog_interval_s is not None
                  and self.link.rt_progressing(now, self.rt_stall_s)
                  and now - last_ping >= self.notifier.watchdog_interval_s):
                self.notifier.watchdog()
                last_ping = now
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < 0:  # late (a slow reply, a busy machine): skip, don't burst
                next_tick = time.monotonic()
                delay = 0
            try:
                await asyncio.wait_for(self._stop.wait(), delay)
            except asyncio.TimeoutError:
                pass
        return 0

    def _tick(self, now: float) -> None:
        self.link.heartbeat(now, os.getpid())
        state = self.link.read_state()
        if state is not None:
            self._state_pub.put(codec.STATE.encode(state))
        for event in self.link.drain_events():
            self._publish_event(event)

    def _became_ready(self) -> None:
        self._token = self.session.liveliness().declare_token(self.keys.alive("daemon"))
        self._declared.append(self._token)
        report = self.link.realtime_report()
        status = (f"robot {self.profile.name} up; rt pid {self.rt.pid}; "
                  f"SCHED_FIFO {'yes' if report['sched_fifo'] else 'no'}, "
                  f"memory locked {'yes' if report['memory_locked'] else 'no'}")
        self.notifier.ready(status)
        _log(status)

    def _lost(self, text: str) -> None:
        self._publish_event(self.link.make_event(EventKind.RT_LOOP_LOST, text))

    async def _shutdown(self, code: int) -> int:
        """Robot to rest through the rt process, still publishing, then report.

        After a failed start-up (``code`` != 0) the rt process is already on its way out
        (it reported ERROR): it gets a moment to end by itself before it is told to."""
        period = 1.0 / self.profile.state_rate_hz
        if code != 0:
            _log("waiting for the rt process to end")
            deadline = time.monotonic() + 2.0
            while self.rt.is_alive() and time.monotonic() < deadline:
                self._tick(time.monotonic())
                await asyncio.sleep(period)
        else:
            self.notifier.stopping(f"bringing robot {self.profile.name} to rest")
            _log("stopping: bringing the robot to rest")
        stopper = asyncio.ensure_future(asyncio.to_thread(self.rt.stop, self.stop_timeout_s))
        while not stopper.done():
            self._tick(time.monotonic())
            await asyncio.wait([stopper], timeout=period)
        self._tick(time.monotonic())
        rt_code = stopper.result()
        _log(f"rt process ended with exit code {rt_code}")
        return code if rt_code == 0 else 1

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        close_session(self.session, self._declared)
        self._declared.clear()


def run_daemon(profile: RobotProfile, *, allow_non_rt: bool,
               listen: Sequence[str] | None = None, connect: Sequence[str] | None = None,
               ready_timeout_s: float = 30.0) -> int:
    """Run the daemon for ``profile`` until SIGTERM; return the process exit code."""
    import uvloop

    from handover.models.robot import load_robot
    from handover.rt_loop.bridge import Bridge
    from handover.rt_loop.process import start_rt_process

    model = load_robot(profile.robot.id, capsule_set=profile.robot.capsule_set,
                       tool=profile.robot.tool)
    bridge = Bridge.create(None, model.nq)
    rt = session = service = None
    try:
        link = RtLink(bridge, profile.rt.period)
        rt = start_rt_process(profile, bridge.name, allow_non_rt=allow_non_rt)
        session = open_session(profile.zenoh, listen=listen, connect=connect)
        # Opening the session can take a while on a busy machine: beat now, so the rt
        # loop does not count that time against its heartbeat timeout.
        link.heartbeat(time.monotonic(), os.getpid())
        service = DaemonService(profile, model, link, rt, session, Notifier(),
                                ready_timeout_s=ready_timeout_s)
        return uvloop.run(service.run())
    finally:
        if rt is not None and rt.is_alive():
            rt.stop(10.0)
        if service is not None:
            service.close()
        elif session is not None:
            close_session(session)
        bridge.close()
        bridge.unlink()
