"""Files of a run folder: atomic folder writes and the run lock.

:func:`staged_folder` is :func:`skinoptics.outputs.staged_folder` (a folder is built under a temporary name beside
its destination, marked as skinoptics's, and renamed into place only when complete; a folder skinoptics did not
create is never replaced) with SIGTERM turned into :class:`SystemExit` while it is staged, so a terminated ``plan``
or ``report`` removes its temporary folder as an exception does.

One ``trial run`` at a time per run folder: :func:`run_lock` holds an exclusive ``flock`` on ``RUN/run.lock``, which
the kernel releases when the holder exits, however it dies (a stale lock never blocks).
"""

from __future__ import annotations

import json
import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path

from ..errors import SkinOpticsError
from ..outputs import staged_folder as _staged_folder
from .lifeline import sigterm_raises

__all__ = ["staged_folder", "run_lock", "RunLockedError", "LOCK"]

LOCK = "run.lock"


@contextmanager
def staged_folder(dst, **kwargs):
    """:func:`skinoptics.outputs.staged_folder` (same arguments) under :func:`~.lifeline.sigterm_raises`."""
    with sigterm_raises(), _staged_folder(dst, **kwargs) as tmp:
        yield tmp


class RunLockedError(SkinOpticsError):
    """Another process holds the run folder's lock."""


@contextmanager
def run_lock(run: Path):
    """Hold the exclusive lock of the run folder ``run`` for the block; refuse when another process holds it.

    Raises
    ------
    RunLockedError
        Naming the folder and the holder (pid, host, start time) as it recorded itself in the lock file.
    """
    import fcntl

    path = Path(run) / LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise SkinOpticsError(f"{path}: cannot create the run lock ({exc})") from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = json.loads(os.pread(fd, 4096, 0) or b"{}")
            except ValueError:
                holder = {}
            who = ", ".join(f"{k} {holder[k]}" for k in ("pid", "host", "since") if k in holder) or "unknown"
            raise RunLockedError(
                f"{run}: another `skinoptics trial run` is running on this folder ({who}); wait for it to finish "
                "(its cases are not computed twice), or stop it and run again to resume"
            ) from None
        info = dict(
            pid=os.getpid(), host=socket.gethostname(), since=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        )
        try:  # who holds it, for the refusal message of another driver (best effort: a full disk has no room)
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(info).encode(), 0)
        except OSError:
            pass
        yield
    finally:
        os.close(fd)  # releases the lock
