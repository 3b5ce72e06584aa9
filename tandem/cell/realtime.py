"""Real-time scheduling for the on-robot daemon: SCHED_FIFO and locked memory (Linux).

On a robot's own computer the control loop shares the CPUs with cameras, ROS nodes and whatever else runs
there; under the default scheduler any of them can delay a tick by a time slice. SCHED_FIFO at a moderate
priority puts the daemon ahead of them (the kernel's real-time throttling still keeps 5 % for the rest), and
locking memory keeps page faults out of the loop. Threads inherit the policy when they are created: it is set on
every thread that exists (imports start some) before the bus, the driver and the watchdog start theirs.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys

from tandem.errors import UsageError

_log = logging.getLogger(__name__)
MCL_CURRENT = 1
MCL_FUTURE = 2
_HOW_TO = (
    "run the daemon as root, give it CAP_SYS_NICE and CAP_IPC_LOCK (setcap), or allow rtprio and memlock for its "
    "user in /etc/security/limits.conf"
)


class RealtimeError(UsageError, RuntimeError):
    """Real-time scheduling was asked for and could not be had."""


def make_realtime(priority: int) -> None:
    """SCHED_FIFO at `priority` for this thread and every thread it starts later; all memory locked.

    Raises:
        RealtimeError: not Linux, a priority outside the system's range, or not permitted (the message says how).
    """
    if not sys.platform.startswith("linux"):
        msg = f"real-time scheduling is supported on Linux only, not {sys.platform}"
        raise RealtimeError(msg)
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not low <= priority <= high:
        msg = f"real-time priority must be within [{low}, {high}], got {priority}"
        raise RealtimeError(msg)
    try:
        threads = _set_all(os.SCHED_FIFO, priority)
    except PermissionError as err:
        msg = f"SCHED_FIFO at priority {priority} not permitted ({err.strerror}): {_HOW_TO}"
        raise RealtimeError(msg) from err
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err_no = ctypes.get_errno()
        _set_all(os.SCHED_OTHER, 0)  # all or nothing
        msg = f"cannot lock the daemon's memory ({os.strerror(err_no)}): {_HOW_TO}"
        raise RealtimeError(msg)
    _log.info("real-time: SCHED_FIFO priority %d for %d threads, memory locked", priority, threads)


def _set_all(policy: int, priority: int) -> int:
    """Set every thread of this process (imports start some, e.g. numpy's BLAS pool); returns how many."""
    tids = [int(t) for t in os.listdir("/proc/self/task")]
    for tid in tids:
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
        except ProcessLookupError:  # ended meanwhile
            continue
    return len(tids)
