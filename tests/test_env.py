"""env.sh, the environment that every make target and the README's commands run in: the defaults it
sets, and that a value the user has set already is kept."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# What a process started in the environment reports: the variable, and the threads it runs once
# numpy (and with it OpenBLAS) is loaded.
PROBE = 'import os, numpy; print(os.environ["OPENBLAS_NUM_THREADS"], len(os.listdir("/proc/self/task")))'


def in_env_sh(**user: str) -> tuple[str, int]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"} | user
    out = subprocess.run(
        ["bash", "-c", f". ./env.sh && python -c '{PROBE}'"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.split()
    return out[0], int(out[1])


def test_a_process_in_the_environment_runs_numpy_on_one_thread() -> None:
    assert in_env_sh() == ("1", 1)


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS starts at most a thread per core")
def test_the_users_own_thread_count_is_kept() -> None:
    assert in_env_sh(OPENBLAS_NUM_THREADS="2") == ("2", 2)
