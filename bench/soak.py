"""Soak: goal tours for an hour of sim time at the production rates, memory and CPU sampled.

The graph is the sim-in-the-loop one a user runs: `sim` with config/fadm.yaml (lockstep, as
fast as possible, camera 50 Hz, physics 100 Hz) and `controller` with config/fadm.yaml and
`use_sim_time: true`. The sim starts paused, as in fadm_control.experiment, until this script's
probe hears it, so that every camera frame is counted. The probe then drives a repeating tour
of goals (TOUR, within 0.15 m of the table's centre, varied yaw) with the `fadm tour` tool's
GoalSender, holding each reached goal for `--dwell` s of sim time, until `--sim-seconds` s of
sim time have passed (the goal under way then is finished first).

Every `--sample-period` s of wall time it samples each node's resident memory (VmRSS of
/proc/<pid>/status) and CPU time (user + system). It reports, and prints PASS or FAIL for:
- memory: per node, the RSS growth from the end of the warm-up (the first `--warmup` of the
  sim time) to its largest sample after it, below 10 MB (10^6 bytes);
- missed cycles: camera frames (distinct `object_pose` stamps: the sim's lockstep re-sends
  repeat the stamp of the frame they re-send) that no `cell_commands` message carries the
  stamp of (a command carries the stamp of the pose it answers), below 0.1 % of the frames;
- leftover processes: none of the graph's processes, nor anything in their sessions, running
  once the graph is stopped;
- goals: every goal of the tour reached within `--goal-timeout` s of wall time.
Also the CPU seconds and share of one core of each node, and the sim's `lockstep_timeouts`
from its last `/diagnostics` (0 when its status has no such counter: it lists counters once
they are counted).

The exit status is 0 whatever the verdicts (it is a benchmark), 1 when the graph fails (a
node dies, the controller goes away).

    python bench/soak.py [--sim-seconds 3600] [--sample-period 2] [--json PATH] [--log PATH]
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import itertools
import json
import math
import statistics
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from fadm_control.experiment import RECORD_QOS, Pose
from fadm_control.tools import ToolError
from fadm_control.tools.goals import DEFAULT_TIMEOUT, Goal, GoalSender
from fadm_core.config import SharedConfig, node_defaults
from fadm_core.graph import Graph, GraphError, NodeSpec, RunningNode, isolated_environment, release_domain
from fadm_core.law import pose_error
from fadm_core.probe import Probe
from fadm_core.wire import header_stamp_ns
from fadm_sim.contact import ContactModel
from fadm_sim.sim_config import SimConfig

GROWTH_LIMIT_BYTES = 10_000_000
MISSED_LIMIT = 0.001  # share of the frames
WARMUP_FRACTION = 0.1
DWELL = 2.0  # s of sim time at each reached goal
SAMPLE_PERIOD = 2.0  # s of wall time
PROGRESS_PERIOD = 30.0  # s of wall time between progress lines
# s of wall time for the answer to the last frame, and for a sim diagnostics after it (1 Hz).
END_TIMEOUT = 10.0
STOP_TIMEOUT = 5.0  # s of wall time each node gets to end after SIGINT
PATH_POINTS = 50  # poses checked along each leg of the tour

# (name, x m, y m, yaw rad): the centre stays within 0.15 m of the table's centre, so that for
# any yaw the centre cell and the two or three cells nearest the object's centre carry it
# (check_tour proves it along the way); yaw changes of up to 3 rad.
TOUR: tuple[tuple[str, float, float, float], ...] = (
    ("centre", 0.0, 0.0, 0.0),
    ("east", 0.15, 0.0, 1.5),
    ("north", 0.0, 0.15, -1.5),
    ("west", -0.15, 0.0, 3.0),
    ("south", 0.0, -0.15, -2.0),
    ("north-east", 0.1, 0.1, 0.8),
    ("south-west", -0.1, -0.1, -0.8),
    ("north-west", -0.1, 0.1, 2.2),
    ("south-east", 0.1, -0.1, -2.8),
)


def tour_goals(timeout: float) -> list[Goal]:
    """TOUR as the tool's goals, each to be reached within `timeout` s of wall time."""
    return [Goal(x, y, yaw, timeout, name) for name, x, y, yaw in TOUR]


def check_tour(start: Pose, goals: Sequence[Goal], shared: SharedConfig) -> None:
    """ValueError unless the object is on the table and supported all along the tour.

    Checked at PATH_POINTS poses of each leg, from `start` to the first goal and round the
    tour back to it: the straight line in (x, y, yaw) that the object_centred law follows
    with equal gains (config/fadm.yaml's), yaw the shorter way round.
    """
    model = ContactModel(shared.layout, shared.object)
    poses = [start, *((goal.x, goal.y, goal.yaw) for goal in goals), (goals[0].x, goals[0].y, goals[0].yaw)]
    for origin, target in itertools.pairwise(poses):
        error = np.array(pose_error(origin, target))
        for fraction in np.linspace(0.0, 1.0, PATH_POINTS):
            pose = np.array(target) + fraction * error
            support = model.support(pose)
            if not shared.layout.contains(pose[0], pose[1]) or not support.supported:
                where = tuple(round(float(v), 3) for v in pose)
                raise ValueError(
                    f"the tour leg {origin} -> {target} passes {where}, where the object is off the "
                    f"table or unsupported: {support.reason or 'outside the cells'}"
                )


def rss_bytes(pid: int) -> int | None:
    """Resident memory (bytes) of process `pid` from /proc; None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024  # the kernel's "kB" are KiB
    return None  # a zombie has no memory left to report


def session_processes(session: int) -> list[str]:
    """`pid command` of every running process of session `session` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            command = (entry / "cmdline").read_bytes().replace(b"\x00", b" ").decode(errors="replace")
        except OSError:
            continue  # ended while being looked at
        if int(fields[3]) == session:
            found.append(f"{entry.name} {command.strip()}")
    return found


class CycleRecorder:
    """What the probe hears of the control cycle: frame and command stamps, the nodes' diagnostics.

    Frames and commands are taken undecoded and only their stamps read, so that the probe
    keeps up with the sim (it reads reliable: a writer holds only its last few messages for a
    reader that falls behind).
    """

    def __init__(self, probe: Probe) -> None:
        self.lock = threading.Lock()
        self.frames: set[int] = set()  # ns: exposure stamps of the camera frames
        self.resent: Counter[int] = Counter()  # frame stamp (ns) -> messages repeating it
        self.answered: set[int] = set()  # ns: stamps the commands carried
        self.latest_frame = 0  # ns
        self.latest_answer = 0  # ns
        self.diagnostics: dict[str, dict[str, str]] = {}  # status name -> its last values
        node = probe.node
        node.create_subscription(PoseStamped, "object_pose", self._on_frame, RECORD_QOS, raw=True)
        node.create_subscription(JointState, "cell_commands", self._on_command, RECORD_QOS, raw=True)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, RECORD_QOS)
        self._node = node

    def _on_frame(self, raw: bytes) -> None:
        stamp = header_stamp_ns(raw)
        with self.lock:
            if stamp in self.frames:
                self.resent[stamp] += 1
            self.frames.add(stamp)
            self.latest_frame = max(self.latest_frame, stamp)

    def _on_command(self, raw: bytes) -> None:
        stamp = header_stamp_ns(raw)
        with self.lock:
            self.answered.add(stamp)
            self.latest_answer = max(self.latest_answer, stamp)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name] = {value.key: value.value for value in status.values}

    def sim_time(self) -> float:
        """s: the exposure time of the latest frame, the sim time as far as the probe knows."""
        return self.latest_frame * 1e-9

    def passed(self, sim_s: float) -> bool:
        """Whether the sim time has reached `sim_s` (s)."""
        return self.sim_time() >= sim_s

    def connected(self) -> bool:
        """Whether the probe hears both streams' publishers."""
        return all(self._node.count_publishers(topic) > 0 for topic in ("object_pose", "cell_commands"))

    def sim_diagnostics_time(self) -> float:
        """s: the sim time of the sim's last `/diagnostics` status, -inf before any."""
        with self.lock:
            return float(self.diagnostics.get("sim", {}).get("sim_time_s", -math.inf))

    def cycles(self, end: int, pose_rate_hz: float) -> dict[str, Any]:
        """The frames up to stamp `end` (ns) and how many of them no command answered."""
        with self.lock:
            frames = {stamp for stamp in self.frames if stamp <= end}
            missed = len(frames - self.answered)
            resent = {stamp: count for stamp, count in self.resent.items() if stamp <= end}
            sim_status = self.diagnostics.get("sim")
        # Exposures are 1 / pose_rate_hz apart: a gap in the stamps is a frame the probe did not hear.
        expected = round((max(frames) - min(frames)) * 1e-9 * pose_rate_hz) + 1 if frames else 0
        return {
            "frames": len(frames),
            "missed": missed,
            "missed_share": missed / len(frames) if frames else math.nan,
            "frames_unheard_by_probe": expected - len(frames),
            "frames_resent": len(resent),
            "resend_messages": sum(resent.values()),
            "lockstep_timeouts": None if sim_status is None else int(sim_status.get("lockstep_timeouts", 0)),
        }


@dataclass
class Sample:
    """One look at the nodes: wall and sim time (s since the sim started), RSS (bytes), CPU (s)."""

    wall_s: float
    sim_s: float
    rss_bytes: dict[str, int | None]
    cpu_s: dict[str, float | None]


@dataclass
class Sampler:
    """Samples every node of `graph` every `period` s of wall time, in a thread of its own."""

    graph: Graph
    recorder: CycleRecorder
    period: float
    started: float = field(default_factory=time.monotonic)
    samples: list[Sample] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def sample(self) -> Sample:
        nodes = list(self.graph.nodes.values())
        taken = Sample(
            time.monotonic() - self.started,
            self.recorder.sim_time(),
            {node.name: rss_bytes(node.process.pid) for node in nodes},
            {node.name: node.cpu_seconds() for node in nodes},
        )
        self.samples.append(taken)
        return taken

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self.sample()

    def __enter__(self) -> Sampler:
        self.started = time.monotonic()
        self.sample()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()


@dataclass
class GoalRecord:
    """One goal of the tour as it went."""

    name: str
    started_s: float  # sim time when it was sent
    ended_s: float  # sim time when it was reached or given up
    reached: bool
    failure: str = ""


def run_tour(
    sender: GoalSender,
    recorder: CycleRecorder,
    graph: Graph,
    goals: Sequence[Goal],
    sim_seconds: float,
    dwell: float,
    chatter: TextIO,
) -> list[GoalRecord]:
    """Send the tour's goals over and over until `sim_seconds` of sim time; each goal's outcome.

    The tool's own lines (acceptance, progress, "reached in") go to `chatter`.
    """
    records: list[GoalRecord] = []
    next_progress = time.monotonic() + PROGRESS_PERIOD
    for goal in itertools.cycle(goals):
        if recorder.sim_time() >= sim_seconds:
            break
        # The sender keeps every tracking error it hears (50 a second of sim time); only the
        # count since the goal was sent matters to it, and an hour of them is a lot of memory.
        sender.errors.clear()
        started = recorder.sim_time()
        try:
            with contextlib.redirect_stdout(chatter):
                sender.wait_reached(goal, sender.send(goal))
        except ToolError as exc:
            records.append(GoalRecord(goal.name, started, recorder.sim_time(), False, str(exc)))
        else:
            reached = recorder.sim_time()
            records.append(GoalRecord(goal.name, started, reached, True))
            graph.wait(
                functools.partial(recorder.passed, reached + dwell),
                DEFAULT_TIMEOUT,
                f"{dwell:g} s of sim time at goal {goal.name}",
            )
        dead = graph.dead()
        if dead:
            names = ", ".join(f"{node.name} (exit {node.process.returncode})" for node in dead)
            raise GraphError(f"{names} died during the tour\n{graph.output()}")
        if time.monotonic() >= next_progress:
            reached_count = sum(record.reached for record in records)
            print(
                f"sim {recorder.sim_time():7.1f} s of {sim_seconds:g}: {reached_count} goals reached, "
                f"{len(records) - reached_count} not",
                flush=True,
            )
            next_progress = time.monotonic() + PROGRESS_PERIOD
    return records


def memory_report(samples: Sequence[Sample], names: Sequence[str], warmup_s: float) -> dict[str, Any]:
    """Per node: RSS at the end of the warm-up and at the end, and the largest growth since (bytes)."""
    after = [sample for sample in samples if sample.sim_s >= warmup_s]
    report: dict[str, Any] = {}
    for name in names:
        values = [rss for sample in after if (rss := sample.rss_bytes.get(name)) is not None]
        if len(values) < 2:
            report[name] = {"start": None, "end": None, "max_growth": None, "samples": len(values)}
            continue
        start = values[0]
        report[name] = {
            "start": start,
            "end": values[-1],
            "max_growth": max(values) - start,
            "samples": len(values),
        }
    return report


def cpu_report(first: Sample, last: Sample) -> dict[str, Any]:
    """Per node: CPU seconds between two samples and their share of one core over that wall time."""
    wall = last.wall_s - first.wall_s
    report: dict[str, dict[str, float | None]] = {}
    for name, end in last.cpu_s.items():
        begin = first.cpu_s.get(name)
        if end is None or begin is None:
            report[name] = {"seconds": None, "share": None}
        else:
            report[name] = {"seconds": end - begin, "share": (end - begin) / wall if wall > 0 else None}
    return report


def stop_graph(graph: Graph) -> tuple[dict[str, int], list[str]]:
    """Stop every node; their exit statuses and whatever of the graph is still running after."""
    sessions = {node.name: node.process.pid for node in graph.nodes.values()}
    statuses = graph.stop(STOP_TIMEOUT)
    # Each node was started in a session of its own (its pid is the session id): whatever it
    # started is found there too.
    leftover = [
        f"{name}: {process}" for name, session in sessions.items() for process in session_processes(session)
    ]
    return statuses, leftover


def soak(
    sim_seconds: float,
    sample_period: float,
    dwell: float,
    goal_timeout: float,
    warmup: float,
    log_path: Path,
) -> dict[str, Any]:
    """Run the soak; the report (see the module docstring) as a JSON-ready mapping."""
    sim_config = SimConfig.from_params(node_defaults("sim"))
    goals = tour_goals(goal_timeout)
    check_tour(sim_config.initial_pose, goals, sim_config.shared)
    env = isolated_environment()
    domain_id = int(env["ROS_DOMAIN_ID"])
    log_path.parent.mkdir(parents=True, exist_ok=True)
    graph = Graph(env, log_path=log_path)
    nodes: list[RunningNode] = []
    try:
        probe = Probe(domain_id, name="soak")
        try:
            recorder = CycleRecorder(probe)
            sender = GoalSender(probe)
            nodes.append(graph.start(NodeSpec("fadm_control", "controller", {"use_sim_time": True})))
            graph.wait(sender.controller_present, 60.0, "the controller")
            sender.find_controller()
            sim = NodeSpec("fadm_sim", "sim", {"start_paused": True, "real_time_factor": 0.0})
            nodes.append(graph.start(sim))
            graph.wait(recorder.connected, 60.0, "object_pose and cell_commands publishers")
            pause = probe.node.create_client(SetBool, "sim/pause")
            graph.wait(lambda: pause.wait_for_service(timeout_sec=0.1), 60.0, "the sim's pause service")
            with log_path.open("a") as chatter, Sampler(graph, recorder, sample_period) as sampler:
                started = pause.call_async(SetBool.Request(data=False))
                graph.wait(started.done, 30.0, "the sim to start")
                records = run_tour(sender, recorder, graph, goals, sim_seconds, dwell, chatter)
                end = recorder.latest_frame
                graph.wait(lambda: recorder.latest_answer >= end, END_TIMEOUT, "the answer to the last frame")
                with contextlib.suppress(GraphError):  # then its lockstep_timeouts are one second old
                    graph.wait(
                        lambda: recorder.sim_diagnostics_time() >= end * 1e-9,
                        END_TIMEOUT,
                        "the sim's diagnostics after the last frame",
                    )
            cycles = recorder.cycles(end, sim_config.pose_rate_hz)
        finally:
            probe.close()
    finally:
        statuses, leftover = stop_graph(graph)
        release_domain(domain_id)
    names = [node.name for node in nodes]
    reached = [record for record in records if record.reached]
    durations = [record.ended_s - record.started_s for record in reached]
    first, last = sampler.samples[0], sampler.samples[-1]
    return {
        "sim_seconds": end * 1e-9,
        "wall_seconds": last.wall_s,
        "real_time_factor": end * 1e-9 / last.wall_s if last.wall_s > 0 else None,
        "settings": {
            "sim_seconds": sim_seconds,
            "sample_period_s": sample_period,
            "dwell_s": dwell,
            "goal_timeout_s": goal_timeout,
            "warmup_fraction": warmup,
            "pose_rate_hz": sim_config.pose_rate_hz,
            "physics_rate_hz": sim_config.physics_rate_hz,
            "log": str(log_path),
        },
        "goals": {
            "reached": len(reached),
            "not_reached": len(records) - len(reached),
            "sim_seconds_to_reach_median": statistics.median(durations) if durations else None,
            "sim_seconds_to_reach_max": max(durations) if durations else None,
            "tour": [asdict(record) for record in records],
        },
        "memory_bytes": memory_report(sampler.samples, names, warmup * sim_seconds),
        "cpu": cpu_report(first, last),
        "cycles": cycles,
        "pids": {node.name: node.process.pid for node in nodes},
        "exit_statuses": statuses,
        "leftover_processes": leftover,
        "samples": [asdict(sample) for sample in sampler.samples],
    }


def verdicts(report: dict[str, Any]) -> dict[str, bool]:
    """criterion -> met, for the criteria of the module docstring."""
    growths = [entry["max_growth"] for entry in report["memory_bytes"].values()]
    cycles = report["cycles"]
    return {
        "memory": bool(growths) and all(g is not None and g < GROWTH_LIMIT_BYTES for g in growths),
        "missed_cycles": cycles["frames"] > 0 and cycles["missed_share"] < MISSED_LIMIT,
        "leftover_processes": not report["leftover_processes"],
        "goals": report["goals"]["reached"] > 0 and report["goals"]["not_reached"] == 0,
    }


def _megabytes(value: int | None) -> str:
    return "n/a" if value is None else f"{value / 1e6:.1f}"


def text_report(report: dict[str, Any]) -> str:
    lines = [
        "| node | RSS after warm-up (MB) | RSS at end (MB) | max growth (MB) | CPU (s) | CPU (cores) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, memory in report["memory_bytes"].items():
        cpu = report["cpu"].get(name, {})
        seconds = "n/a" if cpu.get("seconds") is None else f"{cpu['seconds']:.1f}"
        share = "n/a" if cpu.get("share") is None else f"{cpu['share']:.2f}"
        lines.append(
            f"| {name} | {_megabytes(memory['start'])} | {_megabytes(memory['end'])} | "
            f"{_megabytes(memory['max_growth'])} | {seconds} | {share} |"
        )
    goals, cycles = report["goals"], report["cycles"]
    to_reach = (
        f" (sim s to reach: median {goals['sim_seconds_to_reach_median']:.1f}, "
        f"max {goals['sim_seconds_to_reach_max']:.1f})"
        if goals["reached"]
        else ""
    )
    lines += [
        "",
        f"sim {report['sim_seconds']:.1f} s in {report['wall_seconds']:.1f} s of wall time "
        f"(real-time factor {report['real_time_factor']:.1f})",
        f"goals: {goals['reached']} reached, {goals['not_reached']} not{to_reach}",
        f"cycles: {cycles['frames']} frames, {cycles['missed']} without an answer "
        f"({100 * cycles['missed_share']:.3f} %); {cycles['frames_resent']} frames re-sent by the "
        f"lockstep ({cycles['resend_messages']} re-sends); "
        f"{cycles['frames_unheard_by_probe']} frames the probe did not hear",
        f"lockstep timeouts (sim /diagnostics): {cycles['lockstep_timeouts']}",
        f"exit statuses: {report['exit_statuses']}",
        f"leftover processes: {', '.join(report['leftover_processes']) or 'none'}",
        "",
    ]
    limits = {
        "memory": f"RSS growth after warm-up < {GROWTH_LIMIT_BYTES / 1e6:g} MB per node",
        "missed_cycles": f"missed cycles < {100 * MISSED_LIMIT:g} %",
        "leftover_processes": "no process left running",
        "goals": "every goal reached",
    }
    lines += [f"{'PASS' if met else 'FAIL'}  {limits[name]}" for name, met in verdicts(report).items()]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=3600.0, help="sim time to run, s (default 3600)")
    parser.add_argument(
        "--sample-period", type=float, default=SAMPLE_PERIOD, help="s of wall time between samples"
    )
    parser.add_argument("--dwell", type=float, default=DWELL, help="s of sim time held at each reached goal")
    parser.add_argument(
        "--goal-timeout", type=float, default=DEFAULT_TIMEOUT, help="s of wall time to reach each goal"
    )
    parser.add_argument(
        "--warmup", type=float, default=WARMUP_FRACTION, help="share of the sim time before the RSS baseline"
    )
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument(
        "--log",
        type=Path,
        default=Path("runs") / f"soak-{datetime.now():%Y%m%d-%H%M%S}.log",
        help="the nodes' and the goal tool's output (default runs/soak-<time>.log)",
    )
    args = parser.parse_args(argv)
    print(f"soak: {args.sim_seconds:g} s of sim time, nodes' output in {args.log}", flush=True)
    try:
        report = soak(
            args.sim_seconds, args.sample_period, args.dwell, args.goal_timeout, args.warmup, args.log
        )
    except GraphError as exc:
        print(f"soak: the graph failed: {exc}", file=sys.stderr)
        return 1
    report["verdicts"] = verdicts(report)
    print(text_report(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
