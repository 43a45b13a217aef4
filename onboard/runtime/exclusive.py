"""One daemon per vehicle. Two daemons writing GUARD_MODE for the same vehicle interleave
their counters and nothing downstream can tell which one to obey, so:

* on one machine, a daemon holds an abstract Unix socket named after its platoon and
  vehicle (Linux; released by the kernel when the process ends, however it ends): a second
  one cannot bind it and refuses to start, naming the holder's pid and command line;
* across the zenoh network, each daemon declares a liveliness token
  ``platoon/<p>/daemon/<vehicle>/<start time>-<host>-<pid>`` and watches that prefix: when it
  sees another, the one that started later stops (exit status 2) naming the other, and the
  older one logs that it saw it.
"""

from __future__ import annotations

import hashlib
import logging
import os
import socket
import threading
import time
from typing import Any

log = logging.getLogger(__name__)


class AlreadyRunning(RuntimeError):
    """Another daemon serves this vehicle."""


def lock_name(platoon_id: int, vehicle_id: int, network: str) -> str:
    """Per vehicle and per network it is on: a SocketCAN bus is the machine's own medium;
    a zenoh one is as wide as the endpoints it uses, so rigs on other ports do not collide."""
    digest = hashlib.sha1(network.encode()).hexdigest()[:16]
    return f"platoon-guard/{platoon_id}/vehicle/{vehicle_id}/{digest}"


def _holder(name: str) -> str:
    """Who holds an abstract socket: its pid and command line, read from /proc."""
    try:
        with open("/proc/net/unix") as fh:
            inode = next(line.split()[6] for line in fh
                         if line.rstrip().endswith("@" + name))
        target = f"socket:[{inode}]"
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                fds = os.listdir(f"/proc/{pid}/fd")
            except OSError:
                continue
            for fd in fds:
                try:
                    if os.readlink(f"/proc/{pid}/fd/{fd}") == target:
                        with open(f"/proc/{pid}/cmdline", "rb") as fh:
                            cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
                        return f"pid {pid} ({cmd.strip()})"
                except OSError:
                    continue
    except (OSError, StopIteration, IndexError):
        pass
    return "another process"


def claim_on_this_machine(platoon_id: int, vehicle_id: int, network: str
                          ) -> socket.socket | None:
    """The machine-wide claim; None where abstract sockets do not exist (not Linux)."""
    if not hasattr(socket, "AF_UNIX") or not os.path.exists("/proc/net/unix"):
        return None
    name = lock_name(platoon_id, vehicle_id, network)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind("\0" + name)
    except OSError:
        sock.close()
        raise AlreadyRunning(f"another daemon of vehicle {vehicle_id} (platoon {platoon_id}) "
                             f"runs on this machine: {_holder(name)}") from None
    return sock


class NetworkClaim:
    """The liveliness token and the watch on the others'; ``conflict`` says whether this
    daemon must stop (it is the younger of two)."""

    def __init__(self, session: Any, platoon_id: int, vehicle_id: int) -> None:
        self.prefix = f"platoon/{platoon_id}/daemon/{vehicle_id}"
        self.me = f"{time.time_ns()}-{socket.gethostname()}-{os.getpid()}"
        self.vehicle_id = vehicle_id
        self._lock = threading.Lock()
        self._conflict: str | None = None
        self._seen: set[str] = set()
        self._reported: set[str] = set()
        self._token = session.liveliness().declare_token(f"{self.prefix}/{self.me}")
        # the callback runs on zenoh's thread: it only records what it saw
        self._watch = session.liveliness().declare_subscriber(f"{self.prefix}/*", self._on,
                                                              history=True)

    def _on(self, sample: Any) -> None:
        import zenoh

        other = str(sample.key_expr).rsplit("/", 1)[-1]
        if other == self.me or sample.kind != zenoh.SampleKind.PUT:
            return
        with self._lock:
            if other in self._seen:
                return
            self._seen.add(other)
            if other < self.me:  # it started first (start time leads the key)
                self._conflict = other

    def check(self) -> None:
        """From the loop: stop if an older daemon of this vehicle is on the network; say so
        once if a younger one appeared (it stops itself)."""
        with self._lock:
            conflict = self._conflict
            new = sorted(s for s in self._seen if s not in self._reported and s > self.me)
            self._reported.update(new)
        for other in new:
            log.warning("another daemon of vehicle %d appeared on the network (%s); it "
                        "started later and stops", self.vehicle_id, _describe(other))
        if conflict is not None:
            raise AlreadyRunning(f"another daemon of vehicle {self.vehicle_id} runs on the "
                                 f"zenoh network ({_describe(conflict)}), started before this "
                                 "one")

    def close(self) -> None:
        try:
            self._watch.undeclare()
        finally:
            self._token.undeclare()


def _describe(key: str) -> str:
    start, _, rest = key.partition("-")
    host, _, pid = rest.rpartition("-")
    try:
        when = time.strftime("%H:%M:%S", time.localtime(int(start) / 1e9))
    except ValueError:
        when = "?"
    return f"host {host}, pid {pid}, started {when}"
