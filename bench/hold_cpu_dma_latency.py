"""Run a command while the CPUs are asked not to enter idle states slower than 0 us to leave.

Linux's PM QoS interface: while /dev/cpu_dma_latency is held open with 0 written to it, the
cpuidle governor keeps every CPU in its shallowest state (on this KVM guest, `haltpoll`'s
polling instead of halting), as real-time setups do. For measuring what idle wake-ups cost a
round trip; it needs root, and it burns the CPUs' idle time while it runs.

    sudo python bench/hold_cpu_dma_latency.py python bench/controller_latency.py --seconds 5
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys

PM_QOS = "/dev/cpu_dma_latency"


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    qos = os.open(PM_QOS, os.O_WRONLY)
    try:
        os.write(qos, struct.pack("i", 0))
        return subprocess.call(argv)
    finally:
        os.close(qos)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
