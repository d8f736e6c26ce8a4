"""Test hosts as Linux network namespaces joined by veth links, made and removed by a test.

Each "host" is a namespace with its own loopback; a link is a veth pair with one /30 of
TEST-NET-1 (192.0.2.0/24, RFC 5737: documentation only, never routed), so no traffic
can leave the machine. Processes are started *inside* a host by switching the calling
thread's network namespace around ``Popen`` (``inside``): a child inherits the
namespace of the thread that forks it, so the existing process helpers work unchanged.
Needs root (CAP_SYS_ADMIN) and ``ip`` from iproute2.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import subprocess
from collections.abc import Iterator

__all__ = ["TestHosts", "unavailable_reason"]

_RUN = "/run/netns"
_CLONE_NEWNET = 0x40000000


def _setns(fd: int) -> None:
    """setns(2) for the calling thread (os.setns exists only from Python 3.12)."""
    if ctypes.CDLL(None, use_errno=True).setns(fd, _CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"setns: {os.strerror(err)}")


def _ip(*args: str) -> str:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done.stdout


def unavailable_reason() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_SYS_ADMIN); run the suite as root"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not installed: apt-get install -y iproute2"
    probe = f"hvprobe{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except RuntimeError as exc:
        return f"`ip netns add` is not permitted here: {exc}"
    _ip("netns", "del", probe)
    return None


class TestHosts:
    """Namespaces and veth links of one test; ``close()`` removes them all."""

    __test__ = False   # not a test class, whatever its name says

    def __init__(self, tag: str) -> None:
        self.tag = tag
        self.hosts: list[str] = []
        self._next_link = 0

    def host(self, role: str) -> str:
        """A new namespace with its loopback up; returns its name."""
        name = f"{self.tag}-{role}"
        _ip("netns", "add", name)
        self.hosts.append(name)
        _ip("-n", name, "link", "set", "lo", "up")
        return name

    def link(self, a: str, b: str) -> tuple[tuple[str, str], tuple[str, str]]:
        """A veth pair between hosts ``a`` and ``b``; ((a's device, a's address), (b's ...))."""
        k = self._next_link
        self._next_link += 1
        dev_a, dev_b = f"{self.tag}{k}a", f"{self.tag}{k}b"
        addr_a, addr_b = f"192.0.2.{4 * k + 1}", f"192.0.2.{4 * k + 2}"
        _ip("link", "add", dev_a, "netns", a, "type", "veth", "peer", "name", dev_b,
            "netns", b)
        for host, dev, addr in ((a, dev_a, addr_a), (b, dev_b, addr_b)):
            _ip("-n", host, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", host, "link", "set", dev, "up")
        return (dev_a, addr_a), (dev_b, addr_b)

    def set_link(self, host: str, dev: str, up: bool) -> None:
        """``ip link set DEV up|down`` inside ``host``: cut or restore a link."""
        _ip("-n", host, "link", "set", dev, "up" if up else "down")

    def tcp_peers(self, host: str, port: int) -> set[tuple[str, int]]:
        """(address, port) of every established TCP connection to local ``port`` in ``host``."""
        out = subprocess.run(["ip", "netns", "exec", host, "ss", "-Htn", "state", "established",
                              f"( sport = :{port} )"], capture_output=True, text=True,
                             timeout=10, check=True).stdout
        peers = set()
        for line in out.splitlines():
            fields = line.split()
            if len(fields) >= 4:
                addr, _, p = fields[-1].rpartition(":")
                peers.add((addr, int(p)))
        return peers

    @contextlib.contextmanager
    def inside(self, host: str) -> Iterator[None]:
        """Run the block (and every process it starts) in ``host``'s network namespace."""
        own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
        target = os.open(f"{_RUN}/{host}", os.O_RDONLY)
        try:
            _setns(target)
            yield
        finally:
            _setns(own)
            os.close(target)
            os.close(own)

    def close(self) -> None:
        for host in reversed(self.hosts):   # deleting a namespace deletes its veth ends
            with contextlib.suppress(RuntimeError):
                _ip("netns", "del", host)
        self.hosts.clear()
