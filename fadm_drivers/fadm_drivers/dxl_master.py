"""The dxl_driver's bus side: X-series servos through the official `dynamixel_sdk`, in the bus process.

`DxlMaster` owns one port and the two servos of each of its cells. `identify` pings every
servo (a servo of another model is refused) and sets it up: torque off, Operating Mode (the
steering mode, velocity for the wheels), Velocity Limit (what the shared limits need through
the gears), Return Delay Time, Bus Watchdog, torque on. Each `cycle` then sends two sync
writes (Goal Position of the steering servos, Goal Velocity of the wheels) and one fast sync
read of Present Velocity and Present Position of every servo whose link is up; when that
packet does not come whole, the servos are read one by one to tell which one is silent.

Commands are made safe as BusMaster makes them: NaN is "wheel stopped, steering held", wheel
rates are clamped to the limits, a command older than `command_timeout` stops the wheels.
The e-stop is latched here (the servos have none): wheels commanded to rest and commands
ignored until `clear`, which also reboots the servos with a hardware error and sets them up
again. `relax` turns every servo's torque off (deactivate with `deactivate: torque_off`).

The SDK busy-waits for replies and is not thread-safe: one master, in the bus process alone.
Angles per cell in rad (steering wrapped to (-pi, pi], wheel accumulated), rates in rad/s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from dynamixel_sdk import (
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from dynamixel_sdk.port_handler import LATENCY_TIMER
from numpy.typing import ArrayLike, NDArray

from fadm_core.se2 import wrap_angle
from fadm_drivers.bus_master import CONFIRM_WITHIN_S, IDENTIFY_PATIENCE_S, BoardVersionError, ask_again
from fadm_drivers.dxl_config import DxlDriverConfig, profile_units, velocity_units
from fadm_drivers.dxl_protocol import ALERT, BROADCAST_ID
from fadm_drivers.dxl_servo import (
    FIELDS,
    POSITION_MODE_CENTRE,
    RAD_PER_TICK,
    RAD_S2_PER_ACCEL_UNIT,
    RAD_S_PER_VELOCITY_UNIT,
    TICKS_PER_REV,
    WATCHDOG_TRIPPED,
    WATCHDOG_UNIT_S,
    Mode,
)

PRESENT_ADDRESS = FIELDS["present_velocity"].address
WATCHDOG_ADDRESS = FIELDS["bus_watchdog"].address
PRESENT_BYTES = 8  # Present Velocity and Present Position, adjacent
LINK_DOWN_AFTER = 3  # consecutive cycles without a reply
PROBE_INTERVAL_S = 1.0  # between pings of a servo whose link is down
REQUESTS = ("relax",)


@dataclass
class ServoStats:
    """What the master knows of one servo. Counters only grow."""

    model: int | None = None  # Model Number from its last ping
    refused: str | None = None  # why it is not driven
    link_up: bool = False
    replies_ok: int = 0
    timeouts: int = 0  # cycles in which it did not answer
    errors: int = 0  # status packets with an error (not the Alert bit)
    hardware_error: int = 0  # its Hardware Error Status, read when it raised the Alert bit
    watchdog_trips: int = 0  # times it was found stopped by its Bus Watchdog
    torque: bool = False  # as the master last set it
    fail_streak: int = 0


@dataclass(frozen=True)
class DxlCycle:
    """One bus cycle. Arrays over the cells; NaN where a servo did not answer."""

    steer: NDArray[np.float64]  # rad, wrapped
    steer_rate: NDArray[np.float64]  # rad/s
    wheel_angle: NDArray[np.float64]  # rad, accumulated
    wheel_rate: NDArray[np.float64]  # rad/s
    port_open: bool
    duration: float  # s
    answered: tuple[int, ...] = field(default=())  # servo ids read in this cycle


def _le32(values: NDArray[np.int64]) -> NDArray[np.uint8]:
    """(n, 4) little-endian bytes of int32 values."""
    return values.astype("<i4").view(np.uint8).reshape(-1, 4)


class DxlMaster:
    """Drives the servos of `config` through the SDK; `clock` (s) times the commands' staleness."""

    requests = REQUESTS

    def __init__(
        self,
        config: DxlDriverConfig,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        servos = config.servos
        self.steer_ids = tuple(servos.steer_ids)
        self.wheel_ids = tuple(servos.wheel_ids)
        self.ids = (*self.steer_ids, *self.wheel_ids)
        self._index = {servo_id: k for k, servo_id in enumerate(self.ids)}
        self.cell_count = len(self.steer_ids)
        self.port = PortHandler(config.port)
        self.handler = PacketHandler(2.0)
        self.clock = clock
        self.stats: dict[int, ServoStats] = {i: ServoStats() for i in self.ids}
        self.stale_replies = 0  # BusMaster's interface; the SDK discards what came late
        self.estopped = False
        self.relaxed = False  # torque off by `relax`, until the next command
        limits = config.shared.limits
        self._wheel_units_max = velocity_units(limits.wheel_rate_max, servos.wheel_gear)
        self._steer_units_max = velocity_units(limits.steer_rate_max, servos.steer_gear)
        # The servos' own motion profiles hold the shared limits too: a wheel servo's Profile
        # Acceleration, a steering servo's Profile Velocity (0, their default, is no limit).
        self._profiles = {
            True: (
                "profile_velocity",
                profile_units(limits.steer_rate_max, servos.steer_gear, RAD_S_PER_VELOCITY_UNIT),
            ),
            False: (
                "profile_acceleration",
                profile_units(limits.wheel_accel_max, servos.wheel_gear, RAD_S2_PER_ACCEL_UNIT),
            ),
        }
        nan = np.full(self.cell_count, math.nan)
        self._command: tuple[NDArray[np.float64], NDArray[np.float64], float] = (nan, nan, -math.inf)
        self._present = np.zeros((len(self.ids), 2), dtype=np.int64)  # velocity, position: raw
        self._wheel_turns = np.zeros(self.cell_count, dtype=np.int64)  # wheel ticks since set-up
        self._held_steer = np.full(self.cell_count, math.nan)  # goal ticks last sent
        self._next_probe = -math.inf
        self._probe_turn = 0
        self._open = False

    # ---------------------------------------------------------------- BusMaster's interface

    def identify(self) -> dict[int, int]:
        """Open the port, ping and set up every servo; the model number of each that answered.

        OSError when the port cannot be opened; BoardVersionError when a servo is of another
        model than configured (the others are set up all the same). Servos not set up (no answer
        to the ping, or to one of the set-up's writes and reads) are set up again, in turn, for
        IDENTIFY_PATIENCE_S of ping timeouts, then left to the cycles' probes.
        """
        if not self._open:
            try:
                opened = self.port.openPort() and self.port.setBaudRate(self.config.baudrate)
            except Exception as exc:  # pyserial's SerialException is an OSError; the SDK lets others by
                raise OSError(f"cannot open {self.config.port}: {exc}") from exc
            if not opened:
                raise OSError(f"cannot open {self.config.port} at {self.config.baudrate} bit/s")
            self._open = True
        for servo_id in self.ids:
            self._setup(servo_id)
        ask_again(self._setup, self._not_set_up, math.ceil(IDENTIFY_PATIENCE_S / self._ping_timeout()))
        self._arm_watchdogs([i for i in self.ids if self.stats[i].link_up])
        self._next_probe = self.clock() + PROBE_INTERVAL_S
        refused = [s.refused for s in self.stats.values() if s.refused is not None]
        if refused:
            raise BoardVersionError("; ".join(refused))
        return {i: s.model for i, s in self.stats.items() if s.model is not None}

    def command(self, steer: ArrayLike, wheel_rate: ArrayLike) -> None:
        """The commands of the next cycles, per cell: steering rad, wheel rad/s (NaN: stop, hold)."""
        steer_array = np.array(steer, dtype=float).reshape(-1)
        wheel_array = np.array(wheel_rate, dtype=float).reshape(-1)
        if steer_array.shape != (self.cell_count,) or wheel_array.shape != steer_array.shape:
            raise ValueError(f"expected {self.cell_count} steer and wheel_rate values")
        self._command = (steer_array, wheel_array, self.clock())
        self.relaxed = False

    def stop_wheels(self) -> None:
        nan = np.full(self.cell_count, math.nan)
        self.command(nan, np.zeros(self.cell_count))

    def estop(self, within: float = CONFIRM_WITHIN_S) -> bool:
        """Latch the e-stop: wheels commanded to rest now and until `clear`; True when every
        servo whose link is up has taken it. The stop goes out again, every cycle, to the
        servos that have not answered a cycle after it, for up to `within` s."""
        self.estopped = True
        self.stop_wheels()
        unconfirmed = {i for i in self.ids if self.stats[i].link_up}
        deadline = self.clock() + within
        while True:
            unconfirmed -= set(self.cycle().answered)
            if not unconfirmed or self.clock() >= deadline:
                return not unconfirmed

    def clear(self) -> bool:
        """Unlatch the e-stop; reboot and set up again the servos with a hardware error."""
        self.estopped = False
        for servo_id, stats in self.stats.items():
            if stats.hardware_error:
                self.handler.reboot(self.port, servo_id)
                time.sleep(0.05)  # the servo boots before it answers again
                stats.hardware_error = 0
                self._setup(servo_id)
        return all(s.hardware_error == 0 for s in self.stats.values() if s.link_up)

    def relax(self) -> bool:
        """Torque off on every servo (wheels free, steering limp) until the next command."""
        self.stop_wheels()
        self.relaxed = True
        ok = True
        for servo_id in self.ids:
            result, error = self._write(servo_id, "torque_enable", 0)
            self.stats[servo_id].torque = not (result == COMM_SUCCESS and not error & ~ALERT)
            ok = ok and not self.stats[servo_id].torque
        return ok

    def close(self) -> None:
        if self._open:
            self.port.closePort()
            self._open = False

    # ---------------------------------------------------------------- the cycle

    def cycle(self) -> DxlCycle:
        start = self.clock()
        self._probe(start)
        if not self.relaxed:
            self._write_goals(start)
        answered = self._read_present()
        return self._report(answered, self.clock() - start)

    def _write_goals(self, now: float) -> None:
        steer, wheel, stamp = self._command
        if self.estopped or now - stamp > self.config.command_timeout:
            steer, wheel = np.full(self.cell_count, math.nan), np.zeros(self.cell_count)
        for servo_id in self.ids:
            if self.stats[servo_id].link_up and not self.stats[servo_id].torque:
                self._torque_on(servo_id)
        gear = self.config.servos.wheel_gear
        units = np.nan_to_num(wheel * gear / RAD_S_PER_VELOCITY_UNIT, nan=0.0)
        velocity = np.clip(np.round(units), -self._wheel_units_max, self._wheel_units_max).astype(np.int64)
        position = self._steer_goals(steer)
        self._sync_write("goal_velocity", self.wheel_ids, velocity)
        self._sync_write("goal_position", self.steer_ids, position)

    def _steer_goals(self, steer: NDArray[np.float64]) -> NDArray[np.int64]:
        """Goal Position per steering servo: the target the shorter way from where it is (mode 4),
        or the target's tick in one turn (mode 3); NaN holds the last goal (or where it is)."""
        gear = self.config.servos.steer_gear
        present = self._present[: self.cell_count, 1].astype(float)
        if self.config.steering_mode == Mode.POSITION:
            goal = POSITION_MODE_CENTRE + wrap_angle(steer) / RAD_PER_TICK
            goal = np.clip(goal, 0, TICKS_PER_REV - 1)
        else:
            angle = present * RAD_PER_TICK / gear
            goal = present + wrap_angle(steer - angle) * gear / RAD_PER_TICK
        held = np.where(np.isnan(self._held_steer), present, self._held_steer)
        goal = np.where(np.isnan(steer), held, np.round(goal))
        self._held_steer = goal
        return goal.astype(np.int64)

    def _sync_write(self, name: str, ids: Sequence[int], values: NDArray[np.int64]) -> None:
        item = FIELDS[name]
        writer = GroupSyncWrite(self.port, self.handler, item.address, item.size)
        raw = _le32(values)
        for k, servo_id in enumerate(ids):
            if self.stats[servo_id].link_up:
                writer.addParam(servo_id, raw[k, : item.size].tolist())
        if writer.data_dict:
            writer.txPacket()

    def _read_present(self) -> set[int]:
        """Present Velocity and Position of every servo whose link is up; the ids that answered."""
        up = [i for i in self.ids if self.stats[i].link_up]
        if not up:
            return set()
        parts = self._fast_sync_read(up, PRESENT_ADDRESS, PRESENT_BYTES)
        if parts is None:
            return self._read_one_by_one(up)
        self._absorb(up, parts[:, 0], parts[:, 2 : 2 + PRESENT_BYTES])
        return set(up)

    def _fast_sync_read(self, ids: list[int], address: int, size: int) -> NDArray[np.uint8] | None:
        """One Fast Sync Read of `size` bytes at `address` from `ids`: per servo (rows, in `ids`'
        order) its error, id, the data and the CRC; None unless every one answered. The reply is
        parsed here: the SDK's own parser indexes past the end of a reply short of a servo (one
        that did not answer in time) and raises IndexError."""
        reader = GroupSyncRead(self.port, self.handler, address, size)
        for servo_id in ids:
            reader.addParam(servo_id)
        chunk = size + 4  # error, id, data, CRC
        if reader.fastSyncReadTxPacket() != COMM_SUCCESS:
            return None
        raw, result, _ = self.handler.fastSyncReadRx(self.port, BROADCAST_ID, chunk * len(ids))
        if result != COMM_SUCCESS or len(raw) != chunk * len(ids):
            return None
        parts = np.frombuffer(bytes(raw), dtype=np.uint8).reshape(len(ids), chunk)
        return parts if list(parts[:, 1]) == ids else None

    def _read_one_by_one(self, up: list[int]) -> set[int]:
        """After a fast read that did not come whole: each servo read on its own, so that a silent
        one costs one timeout and no other servo's reply (the SDK's sync read drops the replies
        that come before the one it waits for)."""
        answered: list[int] = []
        errors: list[int] = []
        data: list[bytes] = []
        for servo_id in up:
            values, result, error = self.handler.readTxRx(self.port, servo_id, PRESENT_ADDRESS, PRESENT_BYTES)
            if result == COMM_SUCCESS and len(values) == PRESENT_BYTES:
                answered.append(servo_id)
                errors.append(error)
                data.append(bytes(values))
        if answered:
            payload = np.frombuffer(b"".join(data), dtype=np.uint8).reshape(len(answered), PRESENT_BYTES)
            self._absorb(answered, np.array(errors, dtype=np.uint8), payload)
        return set(answered)

    def _absorb(self, ids: Sequence[int], errors: NDArray[np.uint8], payload: NDArray[np.uint8]) -> None:
        values = np.ascontiguousarray(payload).view("<i4").reshape(len(ids), 2).astype(np.int64)
        index = np.array([self._index[i] for i in ids])
        wheel = index >= self.cell_count
        cells = index[wheel] - self.cell_count
        # Present Position is an int32 count: unwrapped across its wrap.
        turned = (values[wheel, 1] - self._present[index[wheel], 1] + (1 << 31)) % (1 << 32) - (1 << 31)
        self._wheel_turns[cells] += turned
        self._present[index] = values
        for servo_id, error in zip(ids, errors.tolist(), strict=True):
            stats = self.stats[servo_id]
            stats.replies_ok += 1
            stats.fail_streak = 0
            if error & ~ALERT:
                stats.errors += 1
            if error & ALERT and not stats.hardware_error:
                status, result, _ = self.handler.read1ByteTxRx(
                    self.port, servo_id, FIELDS["hardware_error_status"].address
                )
                stats.hardware_error = status if result == COMM_SUCCESS else 0xFF
                stats.torque = False  # the servo turned it off; no goal turns it on before a clear

    def _report(self, answered: set[int], duration: float) -> DxlCycle:
        for servo_id in self.ids:
            stats = self.stats[servo_id]
            if stats.link_up and servo_id not in answered:
                stats.timeouts += 1
                stats.fail_streak += 1
                if stats.fail_streak >= LINK_DOWN_AFTER:
                    stats.link_up = False
        steer_ok = np.array([i in answered for i in self.steer_ids])
        wheel_ok = np.array([i in answered for i in self.wheel_ids])
        servos = self.config.servos
        steer_raw = self._present[: self.cell_count].astype(float)
        wheel_raw = self._present[self.cell_count :].astype(float)
        centre = POSITION_MODE_CENTRE if self.config.steering_mode == Mode.POSITION else 0
        steer = wrap_angle((steer_raw[:, 1] - centre) * RAD_PER_TICK / servos.steer_gear)
        nan = math.nan
        return DxlCycle(
            steer=np.where(steer_ok, steer, nan),
            steer_rate=np.where(steer_ok, steer_raw[:, 0] * RAD_S_PER_VELOCITY_UNIT / servos.steer_gear, nan),
            wheel_angle=np.where(wheel_ok, self._wheel_turns * RAD_PER_TICK / servos.wheel_gear, nan),
            wheel_rate=np.where(wheel_ok, wheel_raw[:, 0] * RAD_S_PER_VELOCITY_UNIT / servos.wheel_gear, nan),
            port_open=self._open,
            duration=duration,
            answered=tuple(sorted(answered)),
        )

    # ---------------------------------------------------------------- set-up

    def _probe(self, now: float) -> None:
        """Every PROBE_INTERVAL_S: set up one servo whose link is down (in turn) if it answers, and
        re-arm the Bus Watchdog of the servos it stopped (a host that stood still too long)."""
        if now < self._next_probe:
            return
        self._next_probe = now + PROBE_INTERVAL_S
        down = self._not_set_up()
        if down:
            self._probe_turn = (self._probe_turn + 1) % len(down)
            servo_id = down[self._probe_turn]
            self._setup(servo_id)
            if self.stats[servo_id].link_up:
                self._arm_watchdogs([servo_id])
        up = [i for i in self.ids if self.stats[i].link_up]
        parts = self._fast_sync_read(up, WATCHDOG_ADDRESS, 1) if up else None
        if parts is not None:
            tripped = [
                i for i, value in zip(up, parts[:, 2].tolist(), strict=True) if value == WATCHDOG_TRIPPED
            ]
            for servo_id in tripped:
                self.stats[servo_id].watchdog_trips += 1
                self._write(servo_id, "bus_watchdog", 0)
                self._write(servo_id, *self._profiles[servo_id in self.steer_ids])  # the trip cleared it
            self._arm_watchdogs(tripped)

    def _arm_watchdogs(self, ids: Sequence[int]) -> None:
        """Bus Watchdog set (`watchdog_ms`) in `ids` at once: armed one by one during a set-up
        that takes longer than it, the first would trip before the first cycle."""
        if ids:
            units = round(self.config.watchdog_ms / 1000.0 / WATCHDOG_UNIT_S)
            self._sync_write("bus_watchdog", ids, np.full(len(ids), units, dtype=np.int64))

    def _write(self, servo_id: int, name: str, value: int) -> tuple[int, int]:
        item = FIELDS[name]
        data = list((value % (1 << (8 * item.size))).to_bytes(item.size, "little"))
        result, error = self.handler.writeTxRx(self.port, servo_id, item.address, item.size, data)
        return int(result), int(error)

    def _not_set_up(self) -> list[int]:
        return [i for i, s in self.stats.items() if not s.link_up and s.refused is None]

    def _ping_timeout(self) -> float:
        """About how long (s) the SDK waits for a ping's status packet (PortHandler.setPacketTimeout)."""
        status_packet_bytes = 14
        return (self.port.tx_time_per_byte * status_packet_bytes + LATENCY_TIMER * 2.0 + 2.0) / 1000.0

    def _setup(self, servo_id: int) -> None:
        stats = self.stats[servo_id]
        model, result, _ = self.handler.ping(self.port, servo_id)
        if result != COMM_SUCCESS:
            stats.link_up = False
            return
        stats.model = int(model)
        expected = self.config.model
        if model != expected.number:
            stats.refused = f"servo {servo_id} is model {model}, not {expected.name} ({expected.number})"
            return
        steering = servo_id in self.steer_ids
        tripped, result, _ = self.handler.read1ByteTxRx(self.port, servo_id, WATCHDOG_ADDRESS)
        if result == COMM_SUCCESS and tripped == WATCHDOG_TRIPPED:
            stats.watchdog_trips += 1
        writes = (
            ("torque_enable", 0),
            ("bus_watchdog", 0),
            ("operating_mode", self.config.steering_mode if steering else Mode.VELOCITY),
            ("velocity_limit", max(self._steer_units_max if steering else self._wheel_units_max, 1)),
            self._profiles[steering],  # after the mode, whose change clears it
            ("return_delay_time", self.config.return_delay_us // 2),
            ("goal_velocity", 0),
        )
        for name, value in writes:
            result, error = self._write(servo_id, name, value)
            if result != COMM_SUCCESS:
                stats.link_up = False
                return
            if error & ALERT:
                status, _, _ = self.handler.read1ByteTxRx(
                    self.port, servo_id, FIELDS["hardware_error_status"].address
                )
                stats.hardware_error = status
        data, result, _ = self.handler.readTxRx(self.port, servo_id, PRESENT_ADDRESS, PRESENT_BYTES)
        if result != COMM_SUCCESS or len(data) != PRESENT_BYTES:
            stats.link_up = False
            return
        index = self._index[servo_id]
        # Where it is now is where it holds, and where its wheel's turns count from.
        self._present[index] = np.frombuffer(bytes(data), dtype="<i4")
        if steering:
            self._held_steer[index] = math.nan
        stats.torque = False
        stats.link_up = True
        stats.fail_streak = 0

    def _torque_on(self, servo_id: int) -> None:
        stats = self.stats[servo_id]
        if stats.hardware_error:
            return
        result, error = self._write(servo_id, "torque_enable", 1)
        stats.torque = result == COMM_SUCCESS and not error & ~ALERT


def open_dxl_master(config: DxlDriverConfig) -> DxlMaster:
    """The dxl_driver's master, for `bus_process.BusProcess`."""
    return DxlMaster(config)
