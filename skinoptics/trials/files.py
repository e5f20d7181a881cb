"""Atomic folder writes for the trial layer: a folder is built under a temporary name beside its destination and
renamed into place only when complete, so a crash never leaves a half-written manifest or report."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["staged_folder"]


@contextmanager
def staged_folder(dst, *, prefix: str = ".staged-"):
    """Yield a fresh temporary folder beside ``dst``; on normal exit it replaces ``dst`` (an existing ``dst`` is
    removed first), on any exception it is deleted and ``dst`` is left as it was."""
    dst = Path(dst)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=dst.parent))
    try:
        yield tmp
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
