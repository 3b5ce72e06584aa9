"""The processes a `tandem run` starts die with it, even when it is SIGKILLed (no chance to stop them).

The run passes its pid to each child in `TANDEM_PARENT_PID`; the child asks Linux to send it SIGTERM when that
process dies (`prctl(PR_SET_PDEATHSIG)`), which it handles like any SIGTERM: the daemon stops its base. Off
Linux, a thread polls the parent instead. A process started by hand (no variable) is left alone.

A shutdown that hangs would still outlive the run (a clean-clone test run once saw a sim cell linger past 30 s
after its run was SIGKILLed). So a thread also watches the parent: once it is gone, the process has
`ORPHAN_GRACE_S` to end on its own, the time its SIGTERM handling takes even on a loaded machine (up to ~15 s
measured). After that, it writes every thread's stack to stderr (where the shutdown hung) and exits at once.
"""

from __future__ import annotations

import ctypes
import faulthandler
import logging
import os
import signal
import sys
import threading
import time

from tandem.compute.process_settings import parent_death_signal

PARENT_ENV = "TANDEM_PARENT_PID"
_POLL_S = 0.5
ORPHAN_GRACE_S = 20.0

_log = logging.getLogger(__name__)


def child_environment() -> dict[str, str]:
    """This process's environment plus its pid as the children's parent."""
    return {**os.environ, PARENT_ENV: str(os.getpid())}


def die_with_parent(grace_s: float = ORPHAN_GRACE_S) -> None:
    """When started by a run: receive SIGTERM as soon as that run is gone (call after installing the handler),
    and exit at the latest `grace_s` later."""
    text = os.environ.get(PARENT_ENV)
    if not text:
        return
    try:
        parent = int(text)
    except ValueError:
        _log.warning("ignoring %s=%r: not a process id", PARENT_ENV, text)
        return
    signalled = parent_death_signal(signal.SIGTERM)
    if sys.platform.startswith("linux"):
        if not signalled:
            _log.warning("prctl(PR_SET_PDEATHSIG) failed (errno %d): watching the parent instead", ctypes.get_errno())
        elif os.getppid() != parent:
            # The run died before the request: then no signal will ever come.
            os.kill(os.getpid(), signal.SIGTERM)
    args = (parent, not signalled, grace_s)
    threading.Thread(target=_watch, args=args, name="parent-watch", daemon=True).start()


def _watch(parent: int, send_sigterm: bool, grace_s: float) -> None:
    while os.getppid() == parent:
        time.sleep(_POLL_S)
    if send_sigterm:
        os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(grace_s)
    _log.error(
        "the run that started this process (pid %d) is gone and it did not end in %.0f s: exiting", parent, grace_s
    )
    faulthandler.dump_traceback(all_threads=True)
    os._exit(1)
