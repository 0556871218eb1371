"""The one writer of the package's files: atomic, through a temporary file no one can predict.

:func:`write_atomically` writes into ``.<name>.<pid>.<random>.tmp`` beside the target, created
exclusively by ``tempfile.mkstemp`` (mode 0600, never through a symlink), then moves it over the
target with ``os.replace``: a crash leaves the old file or the new one, never half of one, and a
link planted in the folder is never followed. A temporary file left by a writer killed with -9
(one of this naming, a regular file of this user, older than this process, whose process is
gone) is removed the first time this process writes into that folder.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ["write_atomically"]

#: When this process started writing files (the module's import); older temporary files of a
#: dead writer are stale.
_START = time.time()
#: ``.<name>.<pid>.<8 random characters of mkstemp>.tmp``
_TEMP = re.compile(r"^\..+\.(?P<pid>[0-9]+)\.[A-Za-z0-9_]{8}\.tmp$")
_swept: set[str] = set()


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files that a killed writer left in ``folder``; returns them.

    A file is removed only if its name is of :func:`write_atomically`'s pattern, it is a regular
    file (not a link) owned by this user, it was last written before this process started, and
    the process its name records is not running. Anything that cannot be read is left alone.
    On systems other than POSIX nothing is removed.
    """
    removed: list[Path] = []
    if os.name != "posix":  # no owner to compare, and os.kill(pid, 0) would end the process
        return removed
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        match = _TEMP.match(entry.name)
        if match is None or int(match["pid"]) == os.getpid():
            continue
        try:
            info = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if (
            not stat.S_ISREG(info.st_mode)
            or info.st_uid != os.getuid()
            or info.st_mtime >= _START
            or _running(int(match["pid"]))
        ):
            continue
        try:
            os.unlink(entry.path)
        except OSError:
            continue
        removed.append(Path(entry.path))
    return removed


def write_atomically(target: str | os.PathLike[str], write: Callable[[IO[bytes]], Any]) -> Path:
    """Write a file through ``write(fh)`` into a temporary file, then move it into place.

    A crash leaves the old file or the new one, never half of one; the new file gets the mode of
    a normally created one (``mkstemp`` makes it 0600). The first write of this process into a
    folder removes the stale temporary files of killed writers there
    (:func:`remove_stale_temporaries`).

    Returns:
        The path written.

    Raises:
        OSError: the file cannot be written (disk full, no permission); the target is then left
            as it was and the temporary file removed.
    """
    target = Path(target)
    folder = target.parent if str(target.parent) else Path(".")
    key = os.path.abspath(folder)
    if key not in _swept:
        remove_stale_temporaries(folder)
        _swept.add(key)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target
