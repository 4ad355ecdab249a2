"""Fast DDS shared-memory segments left in /dev/shm by processes that are gone.

Every participant maps a segment (`fastrtps_<id>`, config/fastdds.xml's size) and a port per
reader (`fastrtps_port<n>`), each beside a lock file (`..._el`) it holds with flock while it lives.
A process that exits cleanly removes its own; one killed (the tests SIGKILL what outlives its
SIGINT, and nodes killed on purpose) leaves them, and they stay in memory until removed. This is
what Fast DDS's `fastdds shm clean` does, which the PyPI wheels do not install.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from pathlib import Path

SHM = Path("/dev/shm")
SETTLED = 10.0  # s: a lock file younger than this may be one a process has not locked yet


def remove_zombies(directory: Path = SHM, settled: float = SETTLED) -> int:
    """Remove the segments whose lock file no live process holds; how many were removed."""
    removed = 0
    now = time.time()
    for lock in directory.glob("fastrtps_*_el"):
        try:
            if now - lock.stat().st_mtime < settled:
                continue
            fd = os.open(lock, os.O_RDONLY)
        except OSError:
            continue  # gone meanwhile
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue  # held: its process lives
        finally:
            os.close(fd)
        segment = lock.with_name(lock.name.removesuffix("_el"))
        for path in (segment, lock):
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        removed += 1
    return removed
