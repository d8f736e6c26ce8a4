"""The fake Gen3 in its own process (``handover sim-robot kinova``) and its client.

The real arm is another machine; tests of the daemon should cross a process boundary the
same way. Kortex's own framing is not public (kortex.md §3), so this is a small protocol of
our own: msgpack (msgspec) messages, each prefixed by its 4-byte big-endian length, over TCP
on 127.0.0.1. One request, one reply, matched by ``id`` so a reply that arrives after its
caller timed out is recognised and dropped.

Test hooks travel on the same link (``Inject``): latency, dropped replies (the client sees a
timeout), and a disconnect: every live connection is dropped (the daemon's link too, as a
network loss or an arm-side session drop would) and new ones are refused for a while.
Meanwhile the fake arm keeps executing the last joint speeds, as the Gen3 does when its
client falls silent (kortex.md "Safety"; whether the arm stops when its session is lost is
unconfirmed, so the fake assumes the worst): it comes to rest only when a client's Stop or
deadman reaches it again; a bounded joint that meets its limit meanwhile stays there.
"""

from __future__ import annotations

import argparse
import signal
import socket
import socketserver
import struct
import sys
import threading
import time
from collections.abc import Callable

import msgspec
import numpy as np

from handover.adapters.kortex.backend import (
    N_JOINTS, ArmState, Backend, DeadmanTripped, Feedback, KortexCommunicationError,
    KortexDisconnected, KortexRobotError, KortexTimeout, error_from_codes,
    validate_joint_speeds,
)
from handover.adapters.kortex.deadman import Deadman
from handover.adapters.kortex.fake import FakeGen3

__all__ = ["FakeGen3Server", "RemoteFakeBackend", "add_arguments", "main"]

_HEADER = struct.Struct(">I")
_MAX_FRAME = 1 << 16


# --- messages --------------------------------------------------------------------------

class _Req(msgspec.Struct, tag_field="op", kw_only=True, frozen=True):
    id: int


class Connect(_Req, tag="connect"):
    pass


class RefreshFeedback(_Req, tag="feedback"):
    pass


class SendJointSpeeds(_Req, tag="speeds"):
    speeds: list[float]


class Stop(_Req, tag="stop"):
    pass


class EmergencyStop(_Req, tag="estop"):
    pass


class ClearFaults(_Req, tag="clear_faults"):
    pass


class SendGripper(_Req, tag="gripper"):
    opening_m: float


class Inject(_Req, tag="inject"):
    """Test hook: ``latency_s`` on every following call, drop the next ``drop_replies``
    replies, or drop every live connection and refuse new ones for ``disconnect_s``."""

    latency_s: float | None = None
    drop_replies: int = 0
    disconnect_s: float = 0.0


Request = Connect | RefreshFeedback | SendJointSpeeds | Stop | EmergencyStop | ClearFaults \
    | SendGripper | Inject


class FeedbackMsg(msgspec.Struct, array_like=True, frozen=True):
    t: float
    q: list[float]
    dq: list[float]
    tau: list[float]
    arm_state: int
    base_fault_bank_a: int
    gripper_opening: float | None


class ErrorMsg(msgspec.Struct, frozen=True):
    code: int
    sub_code: int
    kind: str            # "robot", "timeout", "disconnected", "communication"
    message: str


class Reply(msgspec.Struct, frozen=True, kw_only=True):
    id: int
    feedback: FeedbackMsg | None = None
    error: ErrorMsg | None = None


def _send_frame(sock: socket.socket, payload: bytes) -> None:
    sock.sendall(_HEADER.pack(len(payload)) + payload)


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("connection closed by the peer")
        buf += chunk
    return bytes(buf)


def _recv_frame(sock: socket.socket) -> bytes:
    (size,) = _HEADER.unpack(_recv_exact(sock, _HEADER.size))
    if size > _MAX_FRAME:
        raise ConnectionError(f"frame of {size} bytes exceeds {_MAX_FRAME}")
    return _recv_exact(sock, size)


def _error_msg(exc: Exception) -> ErrorMsg:
    kind = ("timeout" if isinstance(exc, KortexTimeout) else
            "disconnected" if isinstance(exc, KortexDisconnected) else
            "communication" if isinstance(exc, KortexCommunicationError) else "robot")
    return ErrorMsg(getattr(exc, "code", 0), getattr(exc, "sub_code", 0), kind, str(exc))


def _raise_error(err: ErrorMsg) -> None:
    if err.kind == "timeout":
        raise KortexTimeout(err.message, code=err.code, sub_code=err.sub_code)
    if err.kind == "disconnected":
        raise KortexDisconnected(err.message, code=err.code, sub_code=err.sub_code)
    if err.kind == "communication":
        raise KortexCommunicationError(err.message, code=err.code, sub_code=err.sub_code)
    exc = error_from_codes(err.code, err.sub_code)
    exc.args = (err.message,)
    raise exc


# --- server ----------------------------------------------------------------------------

class _Links:
    """The server's live connections, and the window in which new ones are refused.

    A disconnect must reach every client, not only the one that asked for it: each
    connection thread is blocked reading its own socket, and only ``shutdown`` (not
    ``close``) from another thread wakes that read. Admission and the sweep share one
    lock, so a connection accepted as the window opens is either swept or refused.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._live: set[socket.socket] = set()
        self._refuse_until = float("-inf")

    def admit(self, sock: socket.socket) -> bool:
        """Track ``sock``; False (do not serve it) while the refusal window is open."""
        with self._lock:
            if time.monotonic() < self._refuse_until:
                return False
            self._live.add(sock)
            return True

    def release(self, sock: socket.socket) -> None:
        with self._lock:
            self._live.discard(sock)

    def drop_all(self, refuse_s: float, sparing: socket.socket) -> None:
        """Shut every live connection but ``sparing`` down and refuse new ones for
        ``refuse_s``. ``sparing`` is the one that asked: its owner closes it afterwards,
        so its client cannot see its own link drop (and call again on another) before
        every other link is down."""
        with self._lock:
            self._refuse_until = time.monotonic() + refuse_s
            for sock in self._live - {sparing}:
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:           # already closed by its peer
                    pass


class FakeGen3Server:
    """Serves one ``FakeGen3`` (real monotonic time) to any number of clients at once."""

    def __init__(self, fake: FakeGen3 | None = None, host: str = "127.0.0.1",
                 port: int = 0) -> None:
        self.fake = fake or FakeGen3()
        self._lock = threading.Lock()
        self._latency_s = 0.0
        self._drop_replies = 0
        self._links = _Links()
        self.requests = 0
        outer = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                outer._serve_connection(self.request)

        class Server(socketserver.ThreadingTCPServer):
            allow_reuse_address = True
            daemon_threads = True

        self._server = Server((host, port), Handler)
        self.address: tuple[str, int] = self._server.server_address[:2]

    def serve_forever(self) -> None:
        self._server.serve_forever(poll_interval=0.1)

    def start_in_thread(self) -> threading.Thread:
        thread = threading.Thread(target=self.serve_forever, name="fake-gen3", daemon=True)
        thread.start()
        return thread

    def shutdown(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        with self._lock:
            if self.fake.connected:
                self.fake.stop()

    def _serve_connection(self, sock: socket.socket) -> None:
        if not self._links.admit(sock):
            sock.close()
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        decoder = msgspec.msgpack.Decoder(Request)
        encoder = msgspec.msgpack.Encoder()
        try:
            while True:
                req = decoder.decode(_recv_frame(sock))
                reply, disconnect_s = self._handle(req)
                if reply is not None:
                    _send_frame(sock, encoder.encode(reply))
                if disconnect_s > 0:
                    self._links.drop_all(disconnect_s, sparing=sock)
                    return
        except (ConnectionError, OSError, msgspec.DecodeError):
            return
        finally:
            self._links.release(sock)
            sock.close()

    def _handle(self, req) -> tuple[Reply | None, float]:
        """The reply to ``req`` (None: dropped) and how long to refuse links after it
        (> 0: drop every link, this one included)."""
        self.requests += 1
        if isinstance(req, Inject):
            if req.latency_s is not None:
                self._latency_s = max(0.0, req.latency_s)
            self._drop_replies += max(0, req.drop_replies)
            if req.disconnect_s > 0:
                return None, req.disconnect_s
            return Reply(id=req.id), 0.0
        if self._latency_s:
            time.sleep(self._latency_s)
        with self._lock:
            reply = self._apply(req)
        if self._drop_replies:
            self._drop_replies -= 1
            return None, 0.0
        return reply, 0.0

    def _apply(self, req) -> Reply:
        fake = self.fake
        try:
            match req:
                case Connect():
                    fake.connect()
                case RefreshFeedback():
                    fb = fake.refresh_feedback()
                    return Reply(id=req.id, feedback=FeedbackMsg(
                        fb.t, fb.q.tolist(), fb.dq.tolist(), fb.tau.tolist(), int(fb.arm_state),
                        fb.base_fault_bank_a, fb.gripper_opening))
                case SendJointSpeeds():
                    fake.send_joint_speeds(req.speeds)
                case Stop():
                    fake.stop()
                case EmergencyStop():
                    fake.emergency_stop()
                case ClearFaults():
                    fake.clear_faults()
                case SendGripper():
                    fake.send_gripper_opening(req.opening_m)
        except (KortexRobotError, KortexCommunicationError) as exc:
            return Reply(id=req.id, error=_error_msg(exc))
        return Reply(id=req.id)


# --- client ----------------------------------------------------------------------------

class RemoteFakeBackend(Backend):
    """The ``Backend`` over the fake server's socket, with the same deadman and Stop-on-exit
    duties as ``KortexBackend``."""

    def __init__(self, host: str = "127.0.0.1", port: int = 10000, *,
                 call_timeout_s: float = 0.1, deadman_timeout_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.address = (host, int(port))
        self.call_timeout_s = call_timeout_s
        self._clock = clock
        self._sock: socket.socket | None = None
        self._next_id = 0
        self._io = threading.Lock()
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder = msgspec.msgpack.Decoder(Reply)
        self._deadman = Deadman(deadman_timeout_s, self._stop_from_deadman, clock=clock)
        self.late_replies = 0

    @property
    def deadman(self) -> Deadman:
        return self._deadman

    def connect(self) -> None:
        if self._sock is None:
            try:
                sock = socket.create_connection(self.address, timeout=self.call_timeout_s * 10)
            except OSError as exc:
                raise KortexDisconnected(
                    f"cannot reach the fake Gen3 at {self.address[0]}:{self.address[1]}: {exc}"
                ) from exc
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(self.call_timeout_s)
            self._sock = sock
        try:
            self._call(Connect)
        except KortexCommunicationError:
            self._drop_socket()
            raise
        self._deadman.start()

    def refresh_feedback(self) -> Feedback:
        m = self._call(RefreshFeedback).feedback
        return Feedback(t=self._clock(), q=np.array(m.q), dq=np.array(m.dq),
                        tau=np.array(m.tau), arm_state=ArmState(m.arm_state),
                        base_fault_bank_a=m.base_fault_bank_a, gripper_opening=m.gripper_opening)

    def send_joint_speeds(self, dq) -> None:
        arr = np.array(dq, dtype=float).reshape(-1)
        if self._deadman.tripped:
            raise DeadmanTripped("the deadman stopped the arm; call stop() before moving again")
        try:
            # Sent unchanged: the fake checks count, finiteness and limits as the arm does.
            self._call(SendJointSpeeds, speeds=arr.tolist())
        except (KortexCommunicationError, KortexRobotError):
            self._best_effort_stop()
            raise
        self._deadman.kick(moving=bool(np.any(arr != 0.0)))

    def stop(self) -> None:
        self._call(Stop)
        self._deadman.kick(moving=False)
        self._deadman.acknowledge()

    def emergency_stop(self) -> None:
        self._call(EmergencyStop)
        self._deadman.kick(moving=False)

    def clear_faults(self) -> None:
        self._call(ClearFaults)

    def send_gripper_opening(self, opening_m: float) -> None:
        self._call(SendGripper, opening_m=float(opening_m))

    def inject(self, *, latency_s: float | None = None, drop_replies: int = 0,
               disconnect_s: float = 0.0) -> None:
        """Test hook (see ``Inject``); a disconnect drops this client's socket as well as
        every other client's."""
        try:
            self._call(Inject, latency_s=latency_s, drop_replies=drop_replies,
                       disconnect_s=disconnect_s)
        except KortexDisconnected:
            if disconnect_s <= 0:
                raise

    def close(self) -> None:
        self._deadman.close()
        if self._sock is not None:
            try:
                self._call(Stop)
            except KortexCommunicationError:
                pass
            self._drop_socket()

    # --- internals -----------------------------------------------------------------------

    def _call(self, cls, **fields) -> Reply:
        with self._io:
            if self._sock is None:
                raise KortexDisconnected(f"{cls.__name__}: not connected to the fake Gen3")
            self._next_id += 1
            req_id = self._next_id
            try:
                _send_frame(self._sock, self._encoder.encode(cls(id=req_id, **fields)))
                while True:
                    reply = self._decoder.decode(_recv_frame(self._sock))
                    if reply.id == req_id:
                        break
                    self.late_replies += 1
            except TimeoutError as exc:
                raise KortexTimeout(f"{cls.__name__}: no answer within "
                                    f"{self.call_timeout_s * 1e3:.0f} ms") from exc
            except (ConnectionError, OSError, msgspec.DecodeError) as exc:
                self._drop_socket_locked()
                raise KortexDisconnected(f"{cls.__name__}: link to the fake Gen3 lost: {exc}"
                                         ) from exc
        if reply.error is not None:
            _raise_error(reply.error)
        return reply

    def _drop_socket(self) -> None:
        with self._io:
            self._drop_socket_locked()

    def _drop_socket_locked(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _best_effort_stop(self) -> None:
        try:
            self._call(Stop)
            self._deadman.kick(moving=False)
        except KortexCommunicationError:
            pass

    def _stop_from_deadman(self) -> None:
        try:
            self._call(SendJointSpeeds, speeds=[0.0] * N_JOINTS)
        finally:
            self._call(Stop)


# --- command line ----------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--port", type=int, default=10000,
                        help="TCP port (0 = any free port; the chosen one is printed)")
    parser.add_argument("--q0-deg", type=float, nargs=N_JOINTS, metavar="DEG",
                        help="initial joint angles in degrees (default: all zero)")
    parser.add_argument("--latency-ms", type=float, default=0.0,
                        help="extra latency added to every call")


def main(args: argparse.Namespace) -> int:
    from handover.errors import CommunicationError, ValidationError

    if not 0 <= args.port <= 65535:
        raise ValidationError(f"--port {args.port} is outside 0..65535", field="port",
                              value=args.port, allowed="0..65535")
    if args.latency_ms < 0:
        raise ValidationError(f"--latency-ms {args.latency_ms} must be >= 0",
                              field="latency_ms", value=args.latency_ms, allowed=">= 0")
    q0 = None if args.q0_deg is None else np.radians(args.q0_deg)
    try:
        fake = FakeGen3(q0)
    except ValueError as exc:
        raise ValidationError(f"--q0-deg: {exc}", field="q0_deg", value=args.q0_deg) from exc
    fake.inject_latency(args.latency_ms / 1e3)
    try:
        server = FakeGen3Server(fake, args.host, args.port)
    except OSError as exc:
        raise CommunicationError(f"cannot listen on {args.host}:{args.port}: "
                                 f"{exc.strerror or exc}") from exc
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    server.start_in_thread()
    host, port = server.address
    print(f"fake Gen3 listening on {host}:{port}", flush=True)
    stop.wait()
    server.shutdown()
    print(f"fake Gen3 stopped after {server.requests} requests", file=sys.stderr, flush=True)
    return 0
