"""Real-time settings for the control loop's thread: SCHED_FIFO priority, CPU affinity,
locked memory (Linux).

``apply(priority, cpus, lock_memory)`` sets what is asked for the calling thread (the loop
runs in it; the MCAP writer thread keeps the normal policy, so it never preempts the loop)
and returns a function that puts everything back. What a user may not do (no CAP_SYS_NICE
or ``rtprio`` limit, a CPU that is not there, a memlock limit too small) is a one-line
``JointlabError`` that says what to change, before the joint is armed.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import sys
from collections.abc import Callable, Sequence

from jointlab.errors import JointlabError

#: mlockall flags (Linux): pages mapped now and those mapped later
_MCL_CURRENT, _MCL_FUTURE = 1, 2


def _libc():
    name = ctypes.util.find_library("c")
    if name is None:
        raise JointlabError("lock_memory: no C library found to call mlockall")
    return ctypes.CDLL(name, use_errno=True)


def state() -> dict:
    """The calling thread's policy (name), priority, allowed CPUs."""
    if not sys.platform.startswith("linux"):
        return {"policy": "unknown", "priority": 0, "cpus": []}
    pol = os.sched_getscheduler(0)
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO",
             os.SCHED_RR: "SCHED_RR"}
    return {"policy": names.get(pol, str(pol)), "priority": os.sched_getparam(0).sched_priority,
            "cpus": sorted(os.sched_getaffinity(0))}


def check(priority: int, cpus: Sequence[int]) -> None:
    """Range checks of priority (0 = leave the policy, 1..99 = SCHED_FIFO) and cpus."""
    if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
        raise JointlabError(f"rt_priority={priority!r} out of range: an integer in [1, 99] "
                            "(SCHED_FIFO), or 0 for the normal policy")
    n = os.cpu_count() or 1
    for c in cpus:
        if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < n:
            raise JointlabError(f"cpu={c!r} out of range: CPU numbers in [0, {n - 1}]")


def apply(priority: int = 0, cpus: Sequence[int] = (), lock_memory: bool = False
          ) -> Callable[[], None]:
    """Give the calling thread SCHED_FIFO ``priority`` (1..99; 0: unchanged), pin it to
    ``cpus`` (empty: unchanged) and lock the process's memory; returns the undo function.
    Raises JointlabError (and undoes what it already did) when the OS refuses."""
    check(priority, cpus)
    if not (priority or cpus or lock_memory):
        return lambda: None
    if not sys.platform.startswith("linux"):
        raise JointlabError("rt_priority / cpu / lock_memory: Linux only")
    undo: list[Callable[[], None]] = []

    def restore() -> None:
        for f in reversed(undo):
            try:
                f()
            except OSError:
                pass
        undo.clear()

    try:
        if cpus:
            old_cpus = os.sched_getaffinity(0)
            try:
                os.sched_setaffinity(0, set(cpus))
            except OSError as e:
                raise JointlabError(f"cpu={','.join(map(str, cpus))}: cannot pin the loop "
                                    f"there ({e.strerror}); allowed: "
                                    f"{','.join(map(str, sorted(old_cpus)))}") from None
            undo.append(lambda: os.sched_setaffinity(0, old_cpus))
        if priority:
            old_pol, old_prio = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except PermissionError:
                raise JointlabError(
                    f"rt_priority={priority}: SCHED_FIFO not permitted for this user; give "
                    "it CAP_SYS_NICE or an rtprio limit (ulimit -r, /etc/security/limits.conf "
                    "'rtprio'), or leave --rt-priority out") from None
            undo.append(lambda: os.sched_setscheduler(0, old_pol, os.sched_param(old_prio)))
        if lock_memory:
            libc = _libc()
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
                err = ctypes.get_errno()
                hint = ("raise the memlock limit (ulimit -l) or give CAP_IPC_LOCK"
                        if err in (errno.ENOMEM, errno.EPERM) else os.strerror(err))
                raise JointlabError(f"lock_memory: mlockall failed "
                                    f"({errno.errorcode.get(err, err)}); {hint}")
            undo.append(lambda: libc.munlockall())
    except BaseException:
        restore()
        raise
    return restore
