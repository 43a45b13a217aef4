"""What a real-time host gives a loop, asked for and reported: SCHED_FIFO, pinning (the
loop to one CPU, the process's other threads to the rest), and mlockall. Each is optional;
what cannot be had is a note in words, and the loop runs on without it."""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from typing import Any

MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4


@dataclass(frozen=True, slots=True)
class Realtime:
    """What the loop got of what ``[realtime]`` asked for."""

    sched_fifo: bool = False
    loop_cpu: int | None = None  # the CPU the loop is pinned to
    helper_cpus: tuple[int, ...] = ()  # where the process's other threads were moved
    memory_locked: bool = False
    notes: tuple[str, ...] = ()  # what could not be done, in words

    def to_dict(self) -> dict[str, Any]:
        return {"sched_fifo": self.sched_fifo, "loop_cpu": self.loop_cpu,
                "helper_cpus": list(self.helper_cpus), "memory_locked": self.memory_locked,
                "notes": list(self.notes)}


def _pin(cpu: int, notes: list[str]) -> tuple[int | None, tuple[int, ...]]:
    """The calling thread (the loop) to ``cpu``; every other thread of the process (the zenoh
    runtime's, started with the sessions) to the other CPUs it may use, so none of them
    preempts the loop on its core. Threads they start later inherit that."""
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        notes.append(f"cannot pin to CPU {cpu}: this process may use CPUs {sorted(allowed)}")
        return None, ()
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as err:
        notes.append(f"cannot pin to CPU {cpu}: {err}")
        return None, ()
    helpers = allowed - {cpu}
    if not helpers:
        notes.append(f"CPU {cpu} is the only one this process may use: the zenoh runtime's "
                     "threads share it with the loop")
        return cpu, ()
    loop_tid = threading.get_native_id()
    for tid in os.listdir("/proc/self/task"):
        if int(tid) == loop_tid:
            continue
        try:
            os.sched_setaffinity(int(tid), helpers)
        except OSError:  # a thread that has ended since the listing
            continue
    return cpu, tuple(sorted(helpers))


def lock_memory() -> str | None:
    """mlockall: pages already in and every page faulted in later stay in RAM (no paging
    in the loop); MCL_ONFAULT, so thread stacks are not populated whole. None when done."""
    import ctypes
    import errno

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) == 0:
        return None
    code = ctypes.get_errno()
    if code in (errno.EPERM, errno.ENOMEM):
        return ("cannot lock memory: not permitted or over RLIMIT_MEMLOCK (ulimit -l); run "
                "as root, grant CAP_IPC_LOCK, or raise memlock in limits.conf; running "
                "unlocked")
    return f"cannot lock memory: {os.strerror(code)}; running unlocked"


def apply_realtime(priority: int, cpu: int, lock: bool = False) -> Realtime:
    """Memory locking, pinning and SCHED_FIFO as configured, for the calling thread (the
    loop); what could not be done is in ``notes`` and the loop runs on regardless."""
    notes: list[str] = []
    locked = False
    if lock:
        note = lock_memory()
        locked = note is None
        if note is not None:
            notes.append(note)
    loop_cpu, helpers = _pin(cpu, notes) if cpu >= 0 else (None, ())
    fifo = False
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = True
        except PermissionError:
            notes.append(f"SCHED_FIFO priority {priority} not permitted: run as root or grant "
                         "CAP_SYS_NICE (setcap cap_sys_nice+ep on the interpreter); "
                         "running with the normal scheduler")
        except OSError as err:
            notes.append(f"SCHED_FIFO priority {priority} refused: {err}")
    return Realtime(fifo, loop_cpu, helpers, locked, tuple(notes))
