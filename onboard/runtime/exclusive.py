"""One daemon per vehicle. Two daemons writing GUARD_MODE for the same vehicle interleave
their counters and nothing downstream can tell which one to obey, so:

* on one machine, a daemon holds an abstract Unix socket named after its platoon and
  vehicle (Linux; released by the kernel when the process ends, however it ends): a second
  one cannot bind it and refuses to start, naming the holder's pid and command line;
* across the zenoh network, each daemon declares a liveliness token
  ``platoon/<p>/daemon/<vehicle>/<start ns>-<host>-<pid>[-<tag>]`` and watches that prefix:
  when it sees another, the one that started later (start times compared as numbers, then
  host and pid) stops (exit status 2) naming the other, and the older one logs that it saw
  it. Anyone on the network can declare a token, so a token is only believed where it
  shows it is the vehicle's: the daemon signs its token over the platoon, vehicle, start,
  host and pid (``tag``: with certificates, the HashedId8 of its certificate and its ECDSA
  signature, r || s, in hex; with beacon keys an HMAC-SHA256 under its vehicle's key,
  truncated to 16 bytes) and believes only tokens whose tag verifies as its own vehicle's;
  a token it cannot parse, or whose tag is missing or wrong, is ignored, counted by reason
  and logged. Without either a token is believed as it stands (a router's access control
  on the daemon key expression is then what keeps others from declaring one).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import re
import socket
import threading
import time
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

if TYPE_CHECKING:
    from onboard.runtime.pki import Signer, TrustStore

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


class Claim(NamedTuple):
    """One daemon's token: it orders by start time (as a number), then host and pid."""

    start_ns: int
    host: str
    pid: int
    tag: str = ""  # hex, where signed

    @property
    def order(self) -> tuple[int, str, int]:
        """Earlier is older: start time, then host and pid (the tag does not order)."""
        return self.start_ns, self.host, self.pid


class ClaimError(ValueError):
    pass


TAG_HEX = 32  # 16 bytes (HMAC)
SIGNED_TAG_HEX = 2 * (8 + 64)  # a certificate's HashedId8 and an ECDSA signature
_HOST = re.compile(r"[A-Za-z0-9._-]{1,253}")


def claim_body(platoon_id: int, vehicle_id: int, claim: Claim) -> bytes:
    return (f"platoon-guard daemon claim/{platoon_id}/{vehicle_id}/{claim.start_ns}/"
            f"{claim.host}/{claim.pid}").encode()


def claim_tag(key: bytes, platoon_id: int, vehicle_id: int, claim: Claim) -> str:
    body = claim_body(platoon_id, vehicle_id, claim)
    return hmac.new(key, body, hashlib.sha256).hexdigest()[:TAG_HEX]


class ClaimAuth(Protocol):
    """How a token's tag is made and checked for one vehicle."""

    def tag(self, body: bytes) -> str: ...

    def verify(self, body: bytes, tag: str) -> bool: ...


class HmacClaims:
    def __init__(self, key: bytes) -> None:
        self._key = key

    def tag(self, body: bytes) -> str:
        return hmac.new(self._key, body, hashlib.sha256).hexdigest()[:TAG_HEX]

    def verify(self, body: bytes, tag: str) -> bool:
        return hmac.compare_digest(tag, self.tag(body))


class SignedClaims:
    """Signed with the vehicle's key, believed under the vehicle's certificates."""

    def __init__(self, signer: Signer, trust: TrustStore) -> None:
        self._signer = signer
        self.trust = trust  # swapped whole when the revocation list changes

    def tag(self, body: bytes) -> str:
        return (self._signer.hashed_id + self._signer.sign(body)).hex()

    def verify(self, body: bytes, tag: str) -> bool:
        if len(tag) != SIGNED_TAG_HEX:
            return False
        raw = bytes.fromhex(tag)
        import time as _time

        return self.trust.verify(self._signer.vehicle_id, raw[:8], body, raw[8:],
                                  _time.time()) is None


def claim_name(claim: Claim) -> str:
    """The token's last chunk: ``<start ns>-<host>-<pid>[-<tag>]``."""
    return f"{claim.start_ns}-{claim.host}-{claim.pid}" + (f"-{claim.tag}" if claim.tag else "")


def parse_claim(name: str) -> Claim:
    """A token's last chunk as a claim; ClaimError naming what is wrong."""
    head, tag = name, ""
    first, _, last = name.rpartition("-")
    if len(last) in (TAG_HEX, SIGNED_TAG_HEX) and all(c in "0123456789abcdef" for c in last):
        head, tag = first, last
    start, _, rest = head.partition("-")
    host, _, pid = rest.rpartition("-")
    if not (start.isdigit() and pid.isdigit() and _HOST.fullmatch(host)):
        raise ClaimError(f"{name!r} is not <start ns>-<host>-<pid>[-<tag>]")
    if len(start) > 20 or len(pid) > 10:
        raise ClaimError(f"{name!r}: start time or pid out of range")
    return Claim(int(start), host, int(pid), tag)


def _host_name() -> str:
    host = socket.gethostname()
    return host if _HOST.fullmatch(host) else hashlib.sha1(host.encode()).hexdigest()[:12]


class NetworkClaim:
    """The liveliness token and the watch on the others'; ``check`` says whether this
    daemon must stop (it is the younger of two). ``auth``: how its vehicle signs (its
    certificate's key, or its beacon key), to sign its token and believe only tokens signed
    as its vehicle's; ``ignored``: the tokens not believed, by reason."""

    def __init__(self, session: Any, platoon_id: int, vehicle_id: int,
                 auth: ClaimAuth | bytes | None = None) -> None:
        self.prefix = f"platoon/{platoon_id}/daemon/{vehicle_id}"
        if isinstance(auth, bytes):
            auth = HmacClaims(auth)
        self.platoon_id, self.vehicle_id, self._auth = platoon_id, vehicle_id, auth
        mine = Claim(time.time_ns(), _host_name(), os.getpid())
        if auth is not None:
            mine = mine._replace(tag=auth.tag(claim_body(platoon_id, vehicle_id, mine)))
        self.mine = mine
        self.me = claim_name(mine)
        self._lock = threading.Lock()
        self._conflict: Claim | None = None
        self._seen: dict[str, Claim] = {}
        self._reported: set[str] = set()
        self.ignored: dict[str, int] = {}
        self._to_say: list[str] = []
        self._token = session.liveliness().declare_token(f"{self.prefix}/{self.me}")
        # the callback runs on zenoh's thread: it only records what it saw, and raises
        # nothing whatever a token says
        self._watch = session.liveliness().declare_subscriber(f"{self.prefix}/*", self._on,
                                                              history=True)

    def _on(self, sample: Any) -> None:
        import zenoh

        try:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            if name == self.me or sample.kind != zenoh.SampleKind.PUT:
                return
            self.judge(name)
        except Exception as err:  # a callback must not die: counted, said from the loop
            self._ignore("error", f"{err!r}")

    def judge(self, name: str) -> None:
        """Take in another daemon's token (its last chunk)."""
        with self._lock:
            if name in self._seen:
                return
        try:
            other = parse_claim(name)
        except ClaimError as err:
            self._ignore("unparseable", str(err))
            return
        if self._auth is not None:
            if not other.tag:
                self._ignore("unsigned", f"{name!r} carries no tag")
                return
            if not self._auth.verify(claim_body(self.platoon_id, self.vehicle_id, other),
                                     other.tag):
                self._ignore("bad tag", f"{name!r}: the tag does not verify")
                return
        with self._lock:
            self._seen[name] = other
            if other.order < self.mine.order:  # it started first
                self._conflict = other

    def _ignore(self, reason: str, detail: str) -> None:
        with self._lock:
            self.ignored[reason] = self.ignored.get(reason, 0) + 1
            if len(self._to_say) < 16:
                self._to_say.append(f"{reason}: {detail}")

    def check(self) -> None:
        """From the loop: stop if an older daemon of this vehicle is on the network; say so
        once if a younger one appeared (it stops itself), and say what was ignored."""
        with self._lock:
            conflict = self._conflict
            new = sorted(n for n, c in self._seen.items()
                         if n not in self._reported and c.order > self.mine.order)
            self._reported.update(new)
            said, self._to_say = self._to_say, []
        for line in said:
            log.warning("daemon claim of vehicle %d ignored (%s)", self.vehicle_id, line)
        for other in new:
            log.warning("another daemon of vehicle %d appeared on the network (%s); it "
                        "started later and stops", self.vehicle_id,
                        _describe(self._seen[other]))
        if conflict is not None:
            raise AlreadyRunning(f"another daemon of vehicle {self.vehicle_id} runs on the "
                                 f"zenoh network ({_describe(conflict)}), started before this "
                                 "one")

    def close(self) -> None:
        try:
            self._watch.undeclare()
        finally:
            self._token.undeclare()


def _describe(claim: Claim) -> str:
    try:
        when = time.strftime("%H:%M:%S", time.localtime(claim.start_ns / 1e9))
    except (ValueError, OverflowError, OSError):
        when = "?"
    return f"host {claim.host}, pid {claim.pid}, started {when}"
