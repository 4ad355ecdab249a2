"""tests/shm_zombies.py: the segments of gone processes are removed, a live one's are kept."""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from shm_zombies import remove_zombies


def segment(directory: Path, name: str, age: float) -> Path:
    for path in (directory / name, directory / f"{name}_el"):
        path.write_bytes(b"\0" * 16)
        os.utime(path, (time.time() - age, time.time() - age))
    return directory / f"{name}_el"


def test_only_the_settled_segments_whose_lock_no_process_holds_are_removed(tmp_path: Path) -> None:
    segment(tmp_path, "fastrtps_0123456789abcdef", age=60.0)  # its process is gone
    segment(tmp_path, "fastrtps_port7411", age=60.0)
    live = segment(tmp_path, "fastrtps_fedcba9876543210", age=60.0)
    segment(tmp_path, "fastrtps_00000000aaaaaaaa", age=1.0)  # just made: maybe not locked yet
    (tmp_path / "sem.fastrtps_port7411_mutex").write_bytes(b"")
    held = os.open(live, os.O_RDONLY)
    try:
        fcntl.flock(held, fcntl.LOCK_EX)  # as the live participant holds it
        assert remove_zombies(tmp_path) == 2
    finally:
        os.close(held)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "fastrtps_00000000aaaaaaaa",
        "fastrtps_00000000aaaaaaaa_el",
        "fastrtps_fedcba9876543210",
        "fastrtps_fedcba9876543210_el",
        "sem.fastrtps_port7411_mutex",
    ]
