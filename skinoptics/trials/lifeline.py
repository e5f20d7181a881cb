"""Worker processes die with their driver: a killed ``trial run`` (even ``kill -9``) leaves no orphan behind.

The process pool's workers fork from a forkserver that the driver starts. Two links tie them to the driver:

- the forkserver imports this module first (it is in the pool's preload list); when the environment names its
  parent as the driver (``SKINOPTICS_DRIVER_PID``, set by the driver while it starts the server) it asks Linux to
  SIGKILL it when that parent dies (``prctl(PR_SET_PDEATHSIG)``);
- each worker calls :func:`die_with_parent` in its initializer: the same request for its own parent (the
  forkserver), plus a watchdog thread that ends the worker within ``interval`` seconds of its parent or the driver
  going away (this also covers systems without ``prctl``).

A driver that is sent SIGTERM (``kill PID``, a batch system's time limit) runs its clean-up as on Ctrl-C:
:func:`sigterm_raises` turns the signal into :class:`SystemExit` (exit status 143), so the pool's workers are killed
and a half-written plan or report folder is removed.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from contextlib import contextmanager

__all__ = ["die_with_parent", "sigterm_raises", "DRIVER_ENV"]

DRIVER_ENV = "SKINOPTICS_DRIVER_PID"
_PR_SET_PDEATHSIG = 1


def _kill_me_when_parent_dies() -> bool:
    """``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux; False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def die_with_parent(driver_pid: int | None = None, *, interval: float = 0.5) -> None:
    """End this process when its parent (or ``driver_pid``) dies: ``PR_SET_PDEATHSIG`` plus a watchdog thread.

    Parameters
    ----------
    driver_pid : int, optional
        The trial driver's process id (the parent's parent for a forkserver worker).
    interval : float
        Watchdog polling period [s].
    """
    parent = os.getppid()
    _kill_me_when_parent_dies()

    def watch():
        while True:
            if os.getppid() != parent or (driver_pid is not None and _gone(driver_pid)):
                os._exit(70)  # no clean-up: the driver is gone and its next run redoes this shard
            time.sleep(interval)

    threading.Thread(target=watch, name="skinoptics-lifeline", daemon=True).start()


def _raise_exit(signum, frame):
    raise SystemExit(128 + signum)


@contextmanager
def sigterm_raises():
    """Within the block, SIGTERM raises :class:`SystemExit` (status 143) so ``finally`` clauses and context managers
    run; the previous handler is restored afterwards. A no-op outside the main thread (where Python cannot set
    signal handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# In the forkserver: die with the driver that started it (before it forks any worker).
if os.environ.get(DRIVER_ENV) == str(os.getppid()):
    _kill_me_when_parent_dies()
    if os.getppid() == 1 or _gone(int(os.environ[DRIVER_ENV])):  # the driver died before the request took effect
        os._exit(70)
