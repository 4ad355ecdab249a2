"""The conveyor runner's `--graph` mode: the same scenario as the real nodes over DDS.

`conveyor_controller` (traffic and the multi-object controller) and `conveyor_sim` (the table)
run as separate processes in a ROS domain of their own; this process is the plant's feeder and
scorer: it brings arrivals to the in-feeds, announces each parcel to the controller
(`objects/add`, with its out-feed destination) and then puts it on the table (`sim/add_object`),
takes off every parcel the controller reports ARRIVED (`sim/remove_object`, `objects/remove`),
recording its true placement error, and reads collisions, the least gap and the controller's
time from the nodes' `/diagnostics`. Time is the sim's (its messages' stamps).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray

from fadm_control.conveyor_control import feed_slots, placement_error
from fadm_control.traffic import Pose, slot_grid
from fadm_core.conveyor_setup import ConveyorSetup
from fadm_core.graph import Graph, GraphError, NodeSpec, isolated_environment
from fadm_core.messages import stamp_to_seconds
from fadm_core.object_messages import poses_from_msg
from fadm_core.probe import Probe
from fadm_msgs.msg import ObjectPoses, ObjectState, ObjectStates
from fadm_msgs.srv import AddObject, RemoveObject

SERVICE_TIMEOUT = 10.0  # s for a node to answer a call
START_TIMEOUT = 60.0  # s for the nodes to come up
FEED_PERIOD = 0.02  # s of wall time between two looks at the in-feeds and the states


def _diagnostic(inbox_last: DiagnosticArray | None, name: str) -> dict[str, str]:
    if inbox_last is None:
        return {}
    for status in inbox_last.status:
        if status.name == name:
            return {kv.key: kv.value for kv in status.values}
    return {}


class GraphRun:
    """One `--graph` run: start it with a setup, then `run()` (every process ends when it returns)."""

    def __init__(
        self,
        setup: ConveyorSetup,
        echo: TextIO | None = None,
        log_path: Path | None = None,
        physics_processes: int = 1,
    ) -> None:
        """`physics_processes`: conveyor_sim's parameter of that name."""
        self.setup = s = setup
        self.physics_processes = physics_processes
        self.rng = np.random.default_rng(s.seed + 1_000_003)  # arrivals: not the nodes' stream
        self.grid = slot_grid(s.layout, s.pitch, s.object_side, s.margin)
        self.in_slots, self.out_slots = feed_slots(self.grid, s.in_feeds, s.out_feeds)
        self.echo, self.log_path = echo, log_path
        self.figures: dict[str, Any] = {
            "arrived": 0,
            "waiting_at_in_feeds": 0,
            "delivered": 0,
            "delivered_after_warmup": 0,
            "refused": 0,
            "objects_max_simultaneous": 0,
            "placement_mm": [],
            "placement_deg": [],
            "transit_s": [],
            "refusals": [],
            "frames": [],
            "busiest": [],
        }
        self._entered: dict[int, float] = {}  # id -> sim time it was put on the table

    def run(self) -> dict[str, Any]:
        s = self.setup
        env = isolated_environment()
        params = s.parameters()
        begin = time.monotonic()
        with Graph(env, echo=self.echo, log_path=self.log_path) as graph:
            probe = Probe(int(env["ROS_DOMAIN_ID"]), name="conveyor_feeder")
            try:
                self._run(graph, probe, params)
            finally:
                probe.close()
        self.figures["wall_s"] = time.monotonic() - begin
        return self.figures

    def _run(self, graph: Graph, probe: Probe, params: dict[str, Any]) -> None:
        s, figures = self.setup, self.figures
        truth = probe.subscribe(ObjectPoses, "ground_truth/objects/poses", 10)
        states = probe.subscribe(ObjectStates, "objects/states", 10)
        diagnostics: dict[str, DiagnosticArray] = {}

        def on_diagnostics(msg: DiagnosticArray) -> None:
            for status in msg.status:
                diagnostics[status.name] = msg

        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        graph.start(NodeSpec("fadm_control", "conveyor_controller", params))
        sim_params = params | {"physics_processes": self.physics_processes}
        graph.start(NodeSpec("fadm_sim", "conveyor_sim", sim_params))
        graph.wait(lambda: truth.last() is not None, START_TIMEOUT, "the sim's first poses")
        graph.wait(lambda: states.last() is not None, START_TIMEOUT, "the controller's first states")

        def call(name: str, request: Any) -> Any:
            # Every call here may be re-sent: the nodes accept the same add again, and a second
            # remove only finds the object gone.
            service = RemoveObject if isinstance(request, RemoveObject.Request) else AddObject
            return probe.call(service, name, request, graph.wait, idempotent=True, timeout=SERVICE_TIMEOUT)

        feed_rate = s.rate_per_hour / 3600.0 / max(len(self.in_slots), 1)
        arrivals = [self._next(0.0, feed_rate) for _ in self.in_slots]
        queues = [0] * len(self.in_slots)
        next_ident = 1
        removing: set[int] = set()
        next_frame = 0.0
        while True:
            latest = truth.last()
            now = stamp_to_seconds(latest.header.stamp)
            if now >= s.seconds:
                break
            on_table = poses_from_msg(latest)
            snapshot = [(i, *pose) for i, pose in on_table.items()]
            if len(on_table) > figures["objects_max_simultaneous"]:
                figures["objects_max_simultaneous"] = len(on_table)
                figures["busiest"] = snapshot
            if s.frame_every > 0 and now >= next_frame:
                figures["frames"].append(snapshot)
                next_frame += s.frame_every
            state = states.last()
            for item in state.objects:
                if (
                    item.status == ObjectState.ARRIVED
                    and item.id in self._entered
                    and item.id not in removing
                ):
                    removing.add(item.id)
                    destination = (item.destination_x, item.destination_y, item.destination_yaw)
                    self._take_off(now, item.id, destination, on_table, call)
            removing &= set(self._entered)
            for k, slot in enumerate(self.in_slots):
                while arrivals[k] <= now:
                    queues[k] += 1
                    figures["arrived"] += 1
                    arrivals[k] = self._next(arrivals[k], feed_rate)
                if not queues[k] or self._occupied(slot, on_table):
                    continue
                queues[k] -= 1
                x, y = self.grid.centre(slot)
                out = self.out_slots[int(self.rng.integers(len(self.out_slots)))]
                destination = (*self.grid.centre(out), 0.0)
                request = AddObject.Request(
                    id=next_ident,
                    x=x,
                    y=y,
                    yaw=0.0,
                    destination_x=destination[0],
                    destination_y=destination[1],
                    destination_yaw=destination[2],
                )
                next_ident += 1
                answer = call("objects/add", request)
                if not answer.accepted:
                    figures["refused"] += 1
                    figures["refusals"].append(answer.reason)
                    continue
                placed = call("sim/add_object", request)
                if not placed.accepted:
                    call("objects/remove", RemoveObject.Request(id=request.id))
                    figures["refused"] += 1
                    figures["refusals"].append(placed.reason)
                    continue
                self._entered[request.id] = now
            time.sleep(FEED_PERIOD)
        figures["waiting_at_in_feeds"] = sum(queues)
        sim = _diagnostic(diagnostics.get("conveyor_sim"), "conveyor_sim")
        controller = _diagnostic(diagnostics.get("conveyor_controller"), "conveyor_controller")
        figures["sim"], figures["controller"] = sim, controller
        if graph.dead():
            raise GraphError(f"a node died during the run\n{graph.output()}")

    def _next(self, now: float, rate: float) -> float:
        return now + float(self.rng.exponential(1.0 / rate)) if rate > 0.0 else math.inf

    def _occupied(self, slot: tuple[int, int], on_table: dict[int, Pose]) -> bool:
        """Whether a parcel is still within one slot of the in-feed slot's centre."""
        cx, cy = self.grid.centre(slot)
        return any(max(abs(x - cx), abs(y - cy)) < self.grid.size for x, y, _ in on_table.values())

    def _take_off(
        self,
        now: float,
        ident: int,
        destination: Pose,
        on_table: dict[int, Pose],
        call: Callable[[str, Any], Any],
    ) -> None:
        s, figures = self.setup, self.figures
        entered = self._entered.pop(ident)
        true = on_table.get(ident)
        if true is not None:
            mm, degrees = placement_error(true, destination)
            figures["placement_mm"].append(mm)
            figures["placement_deg"].append(degrees)
        figures["transit_s"].append(now - entered)
        figures["delivered"] += 1
        figures["delivered_after_warmup"] += int(now >= s.warmup)
        call("sim/remove_object", RemoveObject.Request(id=ident))
        call("objects/remove", RemoveObject.Request(id=ident))
