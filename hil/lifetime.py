"""A testbed child process lives no longer than the launcher that started it.

`hil run` puts its pid in the environment of every child (`PARENT_PID_ENV`); the child calls
`die_with_parent()` first thing. On Linux the kernel sends the child SIGTERM the moment the parent
dies (prctl PR_SET_PDEATHSIG), whatever killed it, SIGKILL included; elsewhere a daemon thread polls
os.getppid() every POLL_S. SIGTERM is every child's orderly stop (the results files are written), so a
dead launcher leaves no orphans running for their peer timeouts.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

PARENT_PID_ENV = "HIL_PARENT_PID"
POLL_S = 0.5
_PR_SET_PDEATHSIG = 1


def _parent_gone(parent: int) -> bool:
    return os.getppid() != parent


def die_with_parent(parent: int | None = None) -> bool:
    """Arrange SIGTERM to this process when `parent` (default: $HIL_PARENT_PID) dies; False if no
    parent was named. A parent already gone (it died before we got here) gets SIGTERM at once."""
    if parent is None:
        text = os.environ.get(PARENT_PID_ENV, "")
        if not text.isdigit():
            return False
        parent = int(text)
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if not armed:
        def watch() -> None:
            while not _parent_gone(parent):
                threading.Event().wait(POLL_S)
            os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    if _parent_gone(parent):  # died between fork and prctl: the kernel will not tell us any more
        os.kill(os.getpid(), signal.SIGTERM)
    return True


def signal_behind(exc: BaseException, kinds: tuple) -> BaseException | None:
    """The exception of `kinds` (KeyboardInterrupt, hil.launcher.Terminated) that a signal handler raised
    behind `exc`, if any. A compiled kernel calls back into Python (numba unpickles a returned array's
    dtype there); a signal handled in that callback reaches the caller as a SystemError caused by the
    handler's exception, and a stop by signal must not be reported as a crash."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, kinds):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None
