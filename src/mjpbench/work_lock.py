"""Which process works on a folder (a run's, an anchor's): an advisory lock on a file in it.

Two processes given overlapping grids (two lanes on one machine, a `sweep` beside a
`compare-methods`, two machines on one network disk) would otherwise train the same run into the
same folder at once, each overwriting the other's checkpoints. With the lock the second skips a run
the first holds (`Held`) or, for a shared anchor, waits for it and then loads it.

The lock is `flock` on `<folder>/.lock`: the kernel drops it when its holder ends however it
ends, so a killed lane leaves nothing to clean up (a stale lock file is just a file). The file
holds the holder's pid and host, for the message. Where the platform has no `flock` (Windows),
nothing is locked and processes must be given disjoint grids as before.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

LOCK_NAME = ".lock"


class Held(Exception):
    """Another process holds the folder's lock."""

    def __init__(self, folder: Path, holder: str) -> None:
        super().__init__(f"{folder}: held by another process ({holder})")
        self.folder = folder
        self.holder = holder


def holder_of(folder: Path) -> str:
    """Who last took the folder's lock ("pid 123 on host"), or "unknown"; says nothing of whether
    it still holds it (`is_held`)."""
    try:
        pid, _, host = (Path(folder) / LOCK_NAME).read_text().strip().partition(" ")
    except OSError:
        return "unknown"
    return f"pid {pid} on {host}" if pid else "unknown"


def is_held(folder: Path) -> bool:
    """Whether a process holds the folder's lock now, this one included (`flock` locks an open file,
    not a process); False where nothing can lock."""
    path = Path(folder) / LOCK_NAME
    if fcntl is None or not path.exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # closing drops the shared lock just taken
    return False


def require_free(folder: Path) -> None:
    """Raise `Held` where another process holds `folder` (a run or an anchor that a caller needs
    finished before it can go on)."""
    if is_held(folder):
        raise Held(Path(folder), holder_of(folder))


@contextmanager
def exclusive(folder: Path, on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold `folder`'s lock for the block (the folder is made if missing).

    Where another process holds it: raise `Held`, or, given `on_wait`, call it with the holder and
    wait until the lock is free. Within one process a second `exclusive` on the same folder waits
    for (or is refused by) the first, as another process's would be: take each folder once."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if fcntl is None:  # pragma: no cover - Windows
        yield
        return
    fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if on_wait is None:
                raise Held(folder, holder_of(folder)) from None
            on_wait(holder_of(folder))
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # drops the lock
