"""One writer at a time for an output file: an exclusive `fcntl.flock` on a sibling lock file.

Two runs writing one file (two ``pdjax run --resume F.h5``, or ``-o F.h5`` twice) would interleave
their frames and resume states.  So a run holds ``F.h5.lock`` (next to the real file, symbolic links
followed) from before it reads or writes ``F.h5`` until it ends; a second one is refused at once
with `OutputBusy`.  The operating system drops the lock of a process that dies, ``kill -9``
included, so a killed run never leaves its file locked; the lock file it leaves (holding
``pdjax-lock PID``) is taken over by the next run, and removed by every run that ends.  A file of that
name that pdjax did not write (other content, a symbolic link, not a regular file) is refused, never
overwritten.

Within one process the lock is re-entrant: the command line takes it before reading the resume
state, and `pdjax.simulation.run` takes it again around the run itself.
"""

from __future__ import annotations

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from pdjax.paths import PathError


class OutputBusy(PathError):
    """The output file is being written by another process (its pid in the message)."""


_HELD: dict[str, list] = {}  # lock file -> [open file descriptor, how many holders in this process]


def lock_path(path: str | Path) -> str:
    return os.path.realpath(path) + ".lock"


MARK = "pdjax-lock"  # a lock file holds "pdjax-lock PID": any other file of that name is not pdjax's to touch


def _holder(lock: str) -> str:
    try:
        with open(lock) as fh:
            words = fh.read(64).split()
    except OSError:
        return ""
    return f" (pid {words[1]})" if len(words) == 2 and words[0] == MARK and words[1].isdigit() else ""


def _foreign(fd: int) -> bool:
    """The open lock file is not one pdjax made: not a regular file, or it holds something else than
    the mark (an empty one is a run killed between creating and writing it)."""
    import stat

    if not stat.S_ISREG(os.fstat(fd).st_mode):
        return True
    head = os.pread(fd, 64, 0).decode("utf-8", "replace")
    return bool(head) and not head.startswith(MARK + " ")


def _open_locked(lock: str, path: str | Path, what: str) -> int:
    """An open descriptor of ``lock``, exclusively locked; OutputBusy when another process holds it."""
    for _ in range(10):  # the lock file can be removed by its last holder between open and flock: retry
        try:  # never through a symbolic link: the lock file would write wherever it points
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as e:
            raise PathError(f"{what}: {str(path)!r} cannot be written (its lock file {lock}: {e.strerror}"
                            f"{'; it is a symbolic link' if os.path.islink(lock) else ''}); remove it or choose "
                            "another place") from None
        if _foreign(fd):
            os.close(fd)
            raise PathError(f"{what}: {lock} exists and is not a pdjax lock file, and pdjax keeps the lock of "
                            f"{str(path)!r} there; move that file away or choose another output name")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise OutputBusy(f"{path} is being written by another pdjax process{_holder(lock)}; wait for it to "
                             f"finish{'' if what == '--resume' else ' or choose another -o'}") from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.write(fd, f"{MARK} {os.getpid()}\n".encode())
            return fd
        os.close(fd)
    raise OutputBusy(f"{path}: its lock file {lock} keeps being replaced by other processes; try again")


@contextmanager
def writing(path: str | Path | None, what: str = "output") -> Iterator[None]:
    """Hold the lock of output ``path`` (None: nothing to lock) for the block."""
    if path is None:
        yield
        return
    lock = lock_path(path)
    if lock in _HELD:
        _HELD[lock][1] += 1
    else:
        _HELD[lock] = [_open_locked(lock, path, what), 1]
    try:
        yield
    finally:
        held = _HELD[lock]
        held[1] -= 1
        if held[1] == 0:
            del _HELD[lock]
            try:
                os.unlink(lock)  # while still holding it: a process waiting on this file retries (above)
            except OSError:
                pass
            os.close(held[0])
