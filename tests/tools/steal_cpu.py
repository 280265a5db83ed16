"""A shared host's CPU steal, on demand: takes one of the CPUs away from
everything else for BURST ms at random, every EVERY ms on average (a
SCHED_FIFO busy loop, pinned, alternating between CPUs 0 and 1), for SECONDS.

It is the load the README's "Shared hosts" figures were measured under
(25 ms every 300 ms: a preempted peer thread is not migrated and stalls for
the burst, as on a CI VM whose vCPU is taken away). Needs root (SCHED_FIFO).

    python3 tests/tools/steal_cpu.py 25 300 1500 &
    cargo test --release -p dtp-system-tests --test net_faults
"""

import os
import random
import sys
import time


def main(argv):
    if len(argv) != 3:
        sys.stderr.write("usage: steal_cpu.py BURST_MS EVERY_MS SECONDS\n")
        return 2
    burst, every, seconds = (float(a) for a in argv)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(90))
    end = time.monotonic() + seconds
    cpu = 0
    while time.monotonic() < end:
        os.sched_setaffinity(0, {cpu})
        cpu = (cpu + 1) % min(2, os.cpu_count() or 1)
        until = time.monotonic() + burst / 1e3
        while time.monotonic() < until:
            pass
        time.sleep(random.expovariate(1e3 / every))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
