"""The Python client library: talk to one robot's daemon (and planner) over Zenoh.

    from handover.clients import HandoverClient

    with HandoverClient("fanuc_lrmate200id7l") as robot:
        print(robot.status().state.motion)
        goal = robot.move([0, 0.2, -0.1, 0, -1.2, 0], speed_scale=0.3)
        robot.wait_for_goal(goal.goal_id, timeout_s=10)

One ``request()`` carries every RPC; the methods are thin and typed. Outcomes a caller
must handle are distinct exceptions, never an empty or ``None`` result:

- ``NoServerError``: nobody serves the verb (a Zenoh get with no queryable returns
  nothing at once: that is an error, not success);
- ``RequestRefused``: the server is alive (its liveliness token is visible) but no reply
  came: on a secured deployment the access-control list denies this user the verb;
- ``RequestRejected``: the server answered with an ``ErrorReply``: ``code``, ``field``,
  ``value`` and ``allowed`` say what to change;
- ``RequestTimeout``: the server did not answer within the deadline.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence

from handover.clients.connection import Connection, open_client_session
from handover.errors import CommunicationError, HandoverError
from handover.proto import codec, task
from handover.proto.keys import RobotKeys
from handover.proto.messages import Event, RobotState
from handover.proto.rpc import (
    CommandReply, ConfigReply, ConfigRequest, ErrorReply, EstopRequest, MoveReply, MoveRequest,
    Reply, ResetRequest, StatusReply, StatusRequest, StopRequest,
)

__all__ = ["HandoverClient", "HandoverHandle", "HandoverFailed", "NoServerError",
           "RequestRefused", "RequestRejected", "RequestTimeout", "Subscription"]


class NoServerError(CommunicationError):
    """No process serves this request: the daemon (or planner) is not running or not reachable."""


class RequestRefused(CommunicationError):
    """The server is alive but no reply came: access control denies this request."""


class RequestTimeout(CommunicationError):
    """The server did not reply before the deadline."""


class RequestRejected(HandoverError):
    """The server refused the request and said why (an ``ErrorReply``)."""

    def __init__(self, reply: ErrorReply) -> None:
        detail = ""
        if reply.field:
            detail = f" [field {reply.field}"
            if reply.value is not None:
                detail += f" = {reply.value}"
            if reply.allowed:
                detail += f", allowed {reply.allowed}"
            detail += "]"
        super().__init__(f"{reply.code.value}: {reply.message}{detail}")
        self.reply = reply
        self.code = reply.code
        self.field = reply.field
        self.value = reply.value
        self.allowed = reply.allowed


class HandoverFailed(HandoverError):
    """A handover ended without completing: cancelled or aborted (``phase`` says which)."""

    def __init__(self, message: str, phase: str) -> None:
        super().__init__(message)
        self.phase = phase


class Subscription:
    """A live subscription; ``close()`` (or leaving the ``with`` block) ends it."""

    def __init__(self, subscriber) -> None:
        self._subscriber = subscriber

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
            self._subscriber = None

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class HandoverClient:
    """A synchronous client of one robot (``robot`` is the profile's ``[robot] name``)."""

    def __init__(self, robot: str, connection: Connection | None = None, *,
                 timeout_s: float = 3.0, session=None) -> None:
        self.keys = RobotKeys(robot)
        self.connection = connection or Connection.from_env()
        self.timeout_s = timeout_s
        self._own_session = session is None
        self._session = session if session is not None else open_client_session(self.connection)
        self._subscriptions: list[Subscription] = []
        self._lock = threading.Lock()

    # -- life ----------------------------------------------------------------------
    def close(self) -> None:
        """Undeclare every subscription, then close the session (no exit hang)."""
        for sub in self._subscriptions:
            sub.close()
        self._subscriptions.clear()
        if self._own_session and self._session is not None and not self._session.is_closed():
            self._session.close()

    def __enter__(self) -> HandoverClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self):
        return self._session

    # -- the one request -------------------------------------------------------------
    def request(self, key: str, payload: bytes, *, server: str = "daemon",
                timeout_s: float | None = None) -> bytes:
        """Send one query and return the raw payload of its successful reply.

        ``server`` names the liveliness token (``alive/<server>``) used to tell a refused
        request from a missing server.
        """
        timeout = self.timeout_s if timeout_s is None else timeout_s
        replies = list(self._session.get(key, payload=payload, timeout=timeout))
        if not replies:
            if self.is_alive(server):
                raise RequestRefused(
                    f"the {server} of '{self.keys.robot}' is alive but did not answer {key}: "
                    f"this user is not allowed this request (access control)")
            raise NoServerError(
                f"no {server} answers {key}: is `handover {server}` running for robot "
                f"'{self.keys.robot}' and reachable at {list(self.connection.connect)}?")
        reply = replies[0]
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        body = reply.err.payload.to_bytes()
        if body == b"Timeout":
            raise RequestTimeout(f"{key}: no reply within {timeout:.1f} s")
        return body  # an encoded ErrorReply: the caller's decoder raises RequestRejected

    def _call(self, verb: str, request, expected: type) -> Reply:
        body = self.request(self.keys.rpc(verb), codec.encode_request(request))
        reply = codec.decode_reply(body)
        if isinstance(reply, ErrorReply):
            raise RequestRejected(reply)
        if not isinstance(reply, expected):
            raise CommunicationError(f"rpc/{verb} answered with {type(reply).__name__}, "
                                     f"expected {expected.__name__}")
        return reply

    # -- the daemon's verbs ---------------------------------------------------------
    def status(self) -> StatusReply:
        return self._call("status", StatusRequest(), StatusReply)

    def move(self, q: Sequence[float], speed_scale: float = 1.0) -> MoveReply:
        """Send a joint goal (rad, URDF order); the daemon checks it before the robot sees it."""
        request = MoveRequest(q=tuple(float(x) for x in q), speed_scale=float(speed_scale),
                              t_sent=time.monotonic())
        return self._call("move", request, MoveReply)

    def stop(self) -> CommandReply:
        return self._call("stop", StopRequest(), CommandReply)

    def estop(self) -> CommandReply:
        return self._call("estop", EstopRequest(), CommandReply)

    def reset(self) -> CommandReply:
        return self._call("reset", ResetRequest(), CommandReply)

    def config(self) -> ConfigReply:
        return self._call("config", ConfigRequest(), ConfigReply)

    # -- the planner's verbs -----------------------------------------------------------
    def handover(self, object_name: str | None = None) -> HandoverHandle:
        """Start a handover of ``object_name`` (None: the profile's default object).

        Returns at once with a handle; ``handle.wait()`` blocks until the cycle is done
        (delivered, handed back, tool in its place, home) and raises ``HandoverFailed``
        if it was cancelled or aborted.
        """
        keys = task.TaskKeys(self.keys.robot)
        progress: queue.Queue = queue.Queue()
        sub = self._subscribe(keys.events, task.decode_phase, progress.put)
        try:
            accepted = self._call_task("handover", task.HandoverRequest(object=object_name),
                                       task.HandoverAccepted)
        except BaseException:
            sub.close()
            raise
        return HandoverHandle(self, accepted, progress, sub)

    def cancel(self, abort: bool = False) -> task.CancelReply:
        """Cancel the running handover (``abort``: stop where the robot is, until reset)."""
        return self._call_task("cancel", task.CancelRequest(abort=abort), task.CancelReply)

    def task_status(self) -> task.TaskStatusReply:
        return self._call_task("status", task.TaskStatusRequest(), task.TaskStatusReply)

    def _call_task(self, verb: str, request, expected: type):
        keys = task.TaskKeys(self.keys.robot)
        body = self.request(keys.rpc(verb), task.encode(request), server="planner")
        try:
            reply = task.decode_task_reply(body)
        except ValueError as exc:
            raise CommunicationError(f"task/rpc/{verb}: undecodable reply ({exc})") from None
        if isinstance(reply, ErrorReply):
            raise RequestRejected(reply)
        if not isinstance(reply, expected):
            raise CommunicationError(f"task/rpc/{verb} answered with {type(reply).__name__}")
        return reply

    def is_alive(self, process: str = "daemon") -> bool:
        """Whether ``process``'s liveliness token for this robot is visible now."""
        key = self.keys.alive(process)
        return any(r.ok is not None for r in self._session.liveliness().get(key, timeout=1.0))

    # -- streams -----------------------------------------------------------------------
    def on_state(self, callback: Callable[[RobotState], None]) -> Subscription:
        """Call ``callback`` with every state message (on Zenoh's callback thread)."""
        return self._subscribe(self.keys.state, codec.STATE.decode, callback)

    def on_event(self, callback: Callable[[Event], None]) -> Subscription:
        return self._subscribe(self.keys.events, codec.EVENT.decode, callback)

    def states(self, timeout_s: float | None = None) -> Iterator[RobotState]:
        """Iterate over state messages as they arrive; stops after ``timeout_s`` of silence."""
        return self._iterate(self.on_state, timeout_s)

    def events(self, timeout_s: float | None = None) -> Iterator[Event]:
        return self._iterate(self.on_event, timeout_s)

    def wait_for_goal(self, goal_id: int, timeout_s: float = 30.0) -> RobotState:
        """Block until the daemon reports ``goal_id`` reached; raise ``RequestTimeout`` if not."""
        deadline = time.monotonic() + timeout_s
        for state in self.states(timeout_s=timeout_s):
            if state.goal_id == goal_id and state.goal_reached:
                return state
            if time.monotonic() > deadline:
                break
        raise RequestTimeout(f"goal {goal_id} not reached within {timeout_s:.1f} s")

    def _subscribe(self, key: str, decode, callback) -> Subscription:
        def on_sample(sample) -> None:
            try:
                message = decode(sample.payload.to_bytes())
            except HandoverError:
                return  # a malformed sample from someone else is not this client's failure
            callback(message)

        sub = Subscription(self._session.declare_subscriber(key, on_sample))
        self._subscriptions.append(sub)
        return sub

    def _iterate(self, subscribe, timeout_s: float | None):
        inbox: queue.Queue = queue.Queue(maxsize=1024)

        def put(message) -> None:
            try:
                inbox.put_nowait(message)
            except queue.Full:
                pass  # a slow consumer misses messages while its inbox is full; zenoh never blocks

        sub = subscribe(put)
        try:
            while True:
                try:
                    yield inbox.get(timeout=timeout_s)
                except queue.Empty:
                    return
        finally:
            sub.close()
            if sub in self._subscriptions:
                self._subscriptions.remove(sub)


class HandoverHandle:
    """A running handover: follow its phases, wait for it, or cancel it."""

    def __init__(self, client: HandoverClient, accepted: task.HandoverAccepted,
                 progress: queue.Queue, subscription: Subscription) -> None:
        self.client = client
        self.object = accepted.object
        self.cycle = accepted.cycle
        self.phases: list[task.PhaseChange] = []
        self._progress = progress
        self._subscription = subscription
        self._outcome: str | None = None

    @property
    def done(self) -> bool:
        return self._outcome is not None

    def cancel(self, abort: bool = False) -> task.CancelReply:
        return self.client.cancel(abort=abort)

    def wait(self, timeout_s: float = 300.0,
             on_phase: Callable[[task.PhaseChange], None] | None = None) -> list[task.PhaseChange]:
        """Block until this handover completes; return its phase changes.

        ``on_phase`` sees every phase change as it comes (for a progress display).
        Raises ``HandoverFailed`` on cancel or abort, ``RequestTimeout`` after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        try:
            while self._outcome is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise RequestTimeout(f"handover of '{self.object}' not finished within "
                                         f"{timeout_s:.0f} s (last phase: "
                                         f"{self.phases[-1].phase if self.phases else 'none'})")
                try:
                    change = self._progress.get(timeout=min(remaining, 0.5))
                except queue.Empty:
                    continue
                self._take(change)
                if on_phase is not None:
                    on_phase(change)
        finally:
            self._subscription.close()
        if self._outcome != "completed":
            raise HandoverFailed(f"handover of '{self.object}' {self._outcome}: "
                                 f"{self.phases[-1].reason}", self._outcome)
        return self.phases

    def _take(self, change: task.PhaseChange) -> None:
        self.phases.append(change)
        if change.phase == "aborted":
            self._outcome = "aborted"
        elif change.phase == "idle":
            self._outcome = "completed" if change.cycle > self.cycle else "cancelled"
