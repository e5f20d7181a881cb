"""Output folders that skinoptics writes, and the only rule by which it ever deletes one.

Every folder that a command builds whole (a trial run folder, a trial report, the sweep report) is built under a
temporary name beside its destination and renamed into place only when complete, so a crash never leaves a
half-written folder. Each such folder carries a marker file, :data:`MARKER`, written last. A folder is replaced
(``--force``, or a report written again) only when it is empty or holds that marker: skinoptics never deletes a
folder it did not create, whatever the flags (``skinoptics trial plan --run . --force`` in a folder of your own
files is refused, not obeyed).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .errors import SkinOpticsError

__all__ = ["MARKER", "is_owned", "check_replaceable", "staged_folder", "follow_umask"]

#: The marker file in every folder that skinoptics created whole (JSON: tool, kind).
MARKER = ".skinoptics-output"


def is_owned(folder) -> bool:
    """True when ``folder`` holds a valid skinoptics marker (:data:`MARKER`), i.e. skinoptics created it."""
    p = Path(folder) / MARKER
    if not p.is_file() or p.is_symlink():
        return False
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("tool") == "skinoptics"


def check_replaceable(dst, *, what: str = "output folder") -> None:
    """Raise unless ``dst`` may be replaced: it does not exist, is an empty folder, or holds the skinoptics marker.

    Parameters
    ----------
    dst : path
        The folder that would be replaced.
    what : str
        What the folder is, for the message (e.g. ``"trial run folder"``).

    Raises
    ------
    SkinOpticsError
        ``dst`` is a file or a link, or a non-empty folder without the marker (skinoptics did not create it, so it is
        never deleted).
    """
    dst = Path(dst)
    if not dst.exists() and not dst.is_symlink():
        return
    if dst.is_symlink() or not dst.is_dir():
        raise SkinOpticsError(f"{dst}: exists and is not a folder; choose another {what} path")
    if not any(dst.iterdir()) or is_owned(dst):
        return
    raise SkinOpticsError(
        f"{dst}: exists, is not empty and holds no {MARKER} marker, so skinoptics did not create it and will not "
        f"delete it (with or without --force); choose a new or empty {what}, or remove this one yourself"
    )


def _write_marker(folder: Path, kind: str) -> None:
    (folder / MARKER).write_text(json.dumps(dict(tool="skinoptics", kind=kind), sort_keys=True) + "\n")


@contextmanager
def staged_folder(dst, *, prefix: str = ".staged-", kind: str = "output"):
    """Yield a fresh temporary folder beside ``dst``; on normal exit it gets the marker and replaces ``dst``.

    ``dst`` is checked with :func:`check_replaceable` before anything is built and again just before the swap, so a
    folder that skinoptics did not create is never removed. The old ``dst`` is first renamed aside, then the new
    folder renamed into place, then the old one deleted, so ``dst`` is never missing its content for longer than two
    renames. On any exception the temporary folder is deleted and ``dst`` is left as it was.

    Parameters
    ----------
    dst : path
        Destination folder.
    prefix : str
        Name prefix of the temporary folder (created in ``dst``'s parent).
    kind : str
        What the folder is (stored in the marker, e.g. ``"trial-run"``).
    """
    dst = Path(dst)
    check_replaceable(dst, what=kind.replace("-", " ") + " folder")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=dst.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; a finished folder follows the umask like mkdir
    try:
        yield tmp
        _write_marker(tmp, kind)
        old = None
        if dst.exists():
            check_replaceable(dst, what=kind.replace("-", " ") + " folder")
            old = Path(tempfile.mkdtemp(prefix=prefix + "old-", dir=dst.parent))
            os.replace(dst, old / "d")
        try:
            os.replace(tmp, dst)
        except BaseException:
            if old is not None:  # put the old folder back before reporting the failure
                os.replace(old / "d", dst)
                old.rmdir()
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def follow_umask(path, mode: int = 0o666) -> None:
    """Give ``path`` the permissions a plain ``open``/``mkdir`` would under the current umask (``mode`` & ~umask):
    ``tempfile.mkstemp`` files are 0600 and ``mkdtemp`` folders 0700, whatever the umask."""
    os.chmod(path, mode & ~_umask())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
