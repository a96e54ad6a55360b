"""Another process holding a folder's lock (`mjpbench.work_lock`), for as long as a test wants."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

HOLDER = (
    "import sys\n"
    "from mjpbench.work_lock import exclusive\n"
    "with exclusive(sys.argv[1]):\n"
    "    print('held', flush=True)\n"
    "    sys.stdin.read()\n"  # until the test closes our stdin
)


class HeldElsewhere:
    """A child process that takes `folder`'s lock and keeps it until `release()` (or `kill()`)."""

    def __init__(self, folder: Path) -> None:
        self.process = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, text=True)
        assert self.process.stdout.readline().strip() == "held"
        self.holder = f"pid {self.process.pid} on {socket.gethostname()}"

    def release(self) -> None:
        if self.process.poll() is None:
            self.process.stdin.close()
            self.process.wait(timeout=30)

    def kill(self) -> None:
        self.process.kill()
        self.process.wait(timeout=30)

    def __enter__(self) -> HeldElsewhere:
        return self

    def __exit__(self, *_exc) -> None:
        self.release()
