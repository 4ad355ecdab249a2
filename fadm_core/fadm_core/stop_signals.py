"""The signals that end a process, turned into an event its loops can wait on (no rclpy here)."""

from __future__ import annotations

import signal
import threading
from collections.abc import Sequence


class SignalSafeEvent(threading.Event):
    """A `threading.Event` that a signal handler can set whatever its own thread was doing.

    Python runs a handler in the main thread, between two bytecodes of whatever it was running,
    which may be this event's own `set` or `wait` holding the event's lock: Event's lock is not
    re-entrant, so the handler would wait for ever for a lock its own thread holds. Two signals
    close together (a Ctrl-C reaches the whole group, then `ros2 launch` forwards it) do exactly
    that. Here the lock is re-entrant.
    """

    def __init__(self) -> None:
        super().__init__()
        self._cond = threading.Condition(threading.RLock())


def stop_on_signals(signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> SignalSafeEvent:
    """An event that each of `signals` sets, in place of its default action."""
    stop = SignalSafeEvent()
    for signum in signals:
        signal.signal(signum, lambda *_: stop.set())
    return stop
