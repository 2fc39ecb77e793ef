"""One process per run folder: an exclusive ``fcntl.flock`` on ``DIR/run.lock``.

``bt-lab run --out DIR`` and ``bt-lab resume DIR`` take the lock before they write anything into the
folder and hold it until the run's last line (``safe_state``) and ``summary.json`` are written. A second
process finds the lock taken and stops at once (exit 2), naming the pid that holds it, and writes nothing
into the folder.

The kernel releases a ``flock`` when its holder dies, however it dies (kill -9 included), so a lock file
left by a dead process is simply taken over: the file's content (the holder's pid, for the message) is
only a hint, never the lock itself. The file descriptor is not inherited by child processes (Python
opens it non-inheritable), so a helper a run starts cannot keep the folder locked after the run died.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from bt_lab.config.located import ConfigError, Problem

__all__ = ["RunFolderLock", "LOCK_NAME"]

LOCK_NAME = "run.lock"


class RunFolderLock:
    """The exclusive lock of a run folder. ``acquire()`` raises ``ConfigError`` (exit 2) when another
    live process holds it; ``release()`` (or the process's end) frees it."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> RunFolderLock:
        if self._fd is not None:
            return self
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise ConfigError([Problem(str(self.path), 1, 1,
                                       f"cannot open the run folder's lock: {exc.strerror or exc}")]) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_pid(fd)
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                who = f"process {holder}" if holder else "another process"
                raise ConfigError([Problem(str(self.folder), 1, 1,
                                           f"this run folder is in use by {who} (bt-lab run or resume); "
                                           "wait for it to end, or give --out another folder")]) from None
            raise ConfigError([Problem(str(self.path), 1, 1,
                                       f"cannot lock the run folder: {exc.strerror or exc}")]) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


def _read_pid(fd: int) -> int | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 32).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None
