"""An event set when a signal that ends the process arrives, by a thread of its own.

Python runs a signal handler only between two bytecodes of the main thread: a call into rclpy or
the DDS layer that never returned would leave the process deaf. Here the signals reach a thread
through the interpreter's wakeup fd instead. The handlers in the main thread do nothing: they only
take the place of the default action (KeyboardInterrupt for SIGINT, death for SIGTERM and SIGHUP).
A handler that set the event itself took the event's lock in the main thread, where the next
signal could interrupt it holding that lock: it then waited on itself, and with signal after signal
went on re-entering until the stack overflowed.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Collection

ENDING = (signal.SIGINT, signal.SIGTERM)


def stop_on_signals(
    signums: Collection[int] = ENDING, then: Callable[[], None] | None = None
) -> threading.Event:
    """An event set at the first of `signums`; `then` runs once after it, in the watching thread.

    Only one of these per process (the interpreter has one wakeup fd), from the main thread."""
    stop = threading.Event()
    for signum in signums:
        signal.signal(signum, lambda *_: None)
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)
    signal.set_wakeup_fd(write_end, warn_on_full_buffer=False)

    def watch() -> None:
        while os.read(read_end, 1)[0] not in signums:
            pass
        stop.set()
        if then is not None:
            then()

    threading.Thread(target=watch, name="stop_signals", daemon=True).start()
    return stop
