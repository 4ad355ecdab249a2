"""ROS domains for isolated graphs: leased per process, never shared with another process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from fadm_core import graph
from fadm_core.graph import DDS_PROFILE_ENV, GraphError, isolated_environment, lease_domain, release_domain

ROOT = Path(__file__).resolve().parents[2]


def test_leases_in_one_process_are_distinct_until_released() -> None:
    first, second = lease_domain(), lease_domain()
    try:
        assert first != second
        assert 1 <= first <= 100 and 1 <= second <= 100
    finally:
        release_domain(first)
        release_domain(second)


def test_a_domain_held_by_another_process_is_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(
                """
                import sys
                from fadm_core.graph import lease_domain
                print(lease_domain(), flush=True)
                sys.stdin.read()
                """
            ),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None
        held = int(holder.stdout.readline())
        # The held domain the only one to choose from: it is skipped, and none is left. (Leasing
        # every free domain instead would starve the graph tests running beside this one.)
        monkeypatch.setattr(graph, "DOMAIN_IDS", range(held, held + 1))
        with pytest.raises(GraphError, match=f"every ROS domain {held}..{held} is leased"):
            lease_domain()
    finally:
        holder.communicate("")


def test_the_environment_keeps_discovery_on_this_machine() -> None:
    env = isolated_environment(domain_id=42)
    assert env["ROS_DOMAIN_ID"] == "42"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "ROS_STATIC_PEERS" not in env


def test_isolated_graphs_and_this_process_read_the_fast_dds_profile_unless_another_is_named(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(DDS_PROFILE_ENV, raising=False)
    env = isolated_environment(domain_id=42)
    assert Path(env[DDS_PROFILE_ENV]).resolve() == (ROOT / "config" / "fastdds.xml").resolve()
    # This process's own participants too (a Probe): Fast DDS reads the profile from its environment.
    assert os.environ[DDS_PROFILE_ENV] == env[DDS_PROFILE_ENV]
    monkeypatch.setenv(DDS_PROFILE_ENV, "/elsewhere/profile.xml")
    assert isolated_environment(domain_id=42)[DDS_PROFILE_ENV] == "/elsewhere/profile.xml"
    assert DDS_PROFILE_ENV not in isolated_environment(domain_id=42, dds_profile=False)


def test_the_profile_has_participants_announce_themselves_within_half_a_second() -> None:
    # With discovery by unicast (LOCALHOST), a participant that joins late waits for the others'
    # next announcement: Fast DDS's default period is 3 s (bench/discovery.py).
    ns = {"dds": "http://www.eprosima.com"}
    path = ".//dds:participant/dds:rtps/dds:builtin/dds:discovery_config/dds:leaseAnnouncement"
    announcement = ET.parse(ROOT / "config" / "fastdds.xml").find(path, ns)
    assert announcement is not None, "config/fastdds.xml sets no leaseAnnouncement"
    seconds = (
        int(announcement.findtext("dds:sec", "0", ns))
        + int(announcement.findtext("dds:nanosec", "0", ns)) * 1e-9
    )
    assert 0.0 < seconds <= 0.5


@pytest.mark.graph
@pytest.mark.unpaced
def test_a_node_is_as_nice_as_its_starter_plus_its_spec_s_nice() -> None:
    ours = os.getpriority(os.PRIO_PROCESS, 0)

    def group_nice(pid: int) -> int | None:
        """The niceness of the scheduling group of the node's session, where there is one."""
        group = Path(f"/proc/{pid}/autogroup")
        fields = group.read_text().split() if group.exists() and os.access(group, os.W_OK) else []
        return int(fields[2]) if len(fields) == 3 else None

    with graph.Graph() as nodes:
        batch = nodes.start(graph.NodeSpec("fadm_control", "controller", nice=7))
        assert os.getpriority(os.PRIO_PROCESS, batch.process.pid) == min(ours + 7, 19)
        assert group_nice(batch.process.pid) in (None, min(ours + 7, 19))
    with graph.Graph() as nodes:
        plain = nodes.start(graph.NodeSpec("fadm_control", "controller"))
        assert os.getpriority(os.PRIO_PROCESS, plain.process.pid) == ours
        assert group_nice(plain.process.pid) in (None, ours)
    # Stopped while still starting, by the SIGINT (tests/conftest.py), not the SIGKILL after it.
    assert -signal.SIGKILL not in (batch.process.returncode, plain.process.returncode)
